"""CAN host and device links on python-can's virtual bus, with a fault-injecting relay between them."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.records import ActuatorCommand, SensorSample
from hil import can_protocol as cp
from hil.can_e2e import frame_crc
from hil.can_link import CanDeviceLink, CanHostLink, open_device_link, open_host_link
from hil.link import PROTOCOL_VERSION, DeviceInfo, Fault, LinkError, StopRequested, TimingMode
from hil_testing.can_relay import CanRelay

pytestmark = pytest.mark.e2e

INFO = DeviceInfo(PROTOCOL_VERSION, "nxtway-emu", 0x0F, TimingMode.LOCKSTEP)
WAIT_S = 0.5  # how long a test waits for something that must NOT arrive; arrivals return at once
_names = itertools.count()

def sample(seq: int) -> SensorSample:
    return SensorSample(seq * 4000, 600 + seq % 400, -3 * seq, 2 * seq, 8200 - seq % 100, 0)


def command(seq: int) -> ActuatorCommand:
    return ActuatorCommand(seq % 100, -(seq % 100), 1)


def frame_name(msg: can.Message) -> str:
    return cp.BY_ID[msg.arbitration_id].name if msg.arbitration_id in cp.BY_ID else "?"


class Once:
    """A relay policy that applies `action` to the first frame matching `match`, forwarding everything else."""

    def __init__(self, match: Callable[[can.Message], bool], action: Callable[[can.Message], list[can.Message]]):
        self.match, self.action, self.done = match, action, False

    def __call__(self, msg: can.Message) -> list[can.Message]:
        if not self.done and self.match(msg):
            self.done = True
            return self.action(msg)
        return [msg]


def is_frame(name: str, counter: int | None = None) -> Callable[[can.Message], bool]:
    return lambda m: frame_name(m) == name and (counter is None or m.data[1] == counter)


def drop(msg: can.Message) -> list[can.Message]:
    return []


def twice(msg: can.Message) -> list[can.Message]:
    return [msg, msg]


def flip_bit(bit: int) -> Callable[[can.Message], list[can.Message]]:
    def action(msg: can.Message) -> list[can.Message]:
        data = bytearray(msg.data)
        data[bit // 8] ^= 1 << (bit % 8)
        return [can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False)]
    return action


@pytest.fixture
def pair():
    """A connected (host, device, relay) after a lockstep handshake; policies can be swapped by the test.

    The host may have said HELLO more than once (every 100 ms until answered, if the device thread was slow to
    start): the device then answers the repeats again in the first tick and the host counts those frames as
    unexpected, so a test here must not assume one HELLO in the frame or `unexpected` counts.
    """
    name = f"link{next(_names)}"
    relay = CanRelay.virtual(name)
    host, device = CanHostLink(f"virtual:{name}-host"), CanDeviceLink(f"virtual:{name}-dev")
    mode = {}
    t = threading.Thread(target=lambda: mode.setdefault("m", device.wait_handshake(INFO, 2.0)))
    t.start()
    info = host.handshake(TimingMode.LOCKSTEP, 2.0)
    t.join()
    assert info == INFO and mode["m"] is TimingMode.LOCKSTEP
    yield host, device, relay
    host.close(), device.close(), relay.close()


def tick(host: CanHostLink, device: CanDeviceLink, seq: int) -> tuple[int, ActuatorCommand] | None:
    """One lockstep step: the device sends sample `seq`, the host answers it if it arrives."""
    device.send_sensor(seq, sample(seq))
    got = host.recv_sensor(WAIT_S)
    if got is None:
        return None
    assert got == (seq, sample(seq))
    host.send_actuator(seq, command(seq))
    return device.recv_actuator(WAIT_S)


def counters(link, *names: str) -> dict[str, int]:
    s = link.stats()
    return {n: s[n] for n in names}


ERRORS = ("crc_errors", "malformed", "lost", "duplicate", "out_of_order", "late", "incomplete", "unexpected", "retransmits")


def test_lockstep_session_on_one_virtual_bus():
    sniffer = can.Bus(interface="virtual", channel="direct")  # sees every frame either end sends
    host, device = open_host_link("virtual:direct"), open_device_link("virtual:direct")
    t = threading.Thread(target=device.wait_handshake, args=(INFO, 2.0))
    t.start()
    assert host.handshake(TimingMode.LOCKSTEP, 2.0) == INFO
    t.join()
    for seq in range(300):
        assert tick(host, device, seq) == (seq, command(seq))
    host.send_stop()
    with pytest.raises(StopRequested):
        device.recv_actuator(1.0)
    sent = []
    while (msg := sniffer.recv(0)) is not None:
        sent.append(frame_name(msg))
    sniffer.shutdown()
    # the host says HELLO every 100 ms until the answer comes: once, or more if the device thread was slow to start.
    # The device answers each repeat again (ANSWER, DEVICE_INFO, 2 DEVICE_ID) before the first ACTUATOR, and the
    # host, already in session, counts those 4 frames as unexpected
    hellos = sent.count("HELLO")
    assert hellos >= 1 and sent.count("ANSWER") == hellos
    assert counters(host, *ERRORS) == {**dict.fromkeys(ERRORS, 0), "unexpected": 4 * (hellos - 1)}
    assert counters(device, *ERRORS) == dict.fromkeys(ERRORS, 0)
    assert host.stats()["frames_rx"] == device.stats()["frames_tx"] == 4 * hellos + 300 * 3  # answers to HELLO, samples
    assert host.stats()["frames_tx"] == hellos + 300 + 3  # HELLOs, answers, STOP x 3
    assert device.stats()["frames_rx"] == hellos + 300 + 1  # it acted on the first STOP; the repeats wait unread
    host.close(), host.close(), device.close(), device.close()
    with pytest.raises(LinkError, match="closed"):
        host.send_stop()


def test_sequence_numbers_unwrap_past_16_bits(pair):
    host, device, _ = pair
    for seq in range(65530, 65542):
        assert tick(host, device, seq) == (seq, command(seq))
    assert host.stats()["lost"] == 0


def test_dropped_part_abandons_the_sample_and_the_resend_recovers_it(pair):
    host, device, relay = pair
    for seq in range(5):
        tick(host, device, seq)
    relay.to_host = Once(is_frame("SENSOR_B", 5), drop)
    assert tick(host, device, 5) is None  # A and C arrived, B did not: nothing is delivered
    assert counters(host, "incomplete", "lost") == {"incomplete": 1, "lost": 0}
    assert tick(host, device, 5) == (5, command(5))  # the device's lockstep re-send, byte for byte
    assert tick(host, device, 6) == (6, command(6))
    assert counters(host, "incomplete", "lost", "duplicate") == {"incomplete": 1, "lost": 0, "duplicate": 0}


def test_a_lost_sample_is_counted_and_the_next_is_taken(pair):
    host, device, relay = pair
    tick(host, device, 0)
    relay.to_host = lambda m: [] if m.data[1] == 1 and frame_name(m).startswith("SENSOR") else [m]
    device.send_sensor(1, sample(1))
    assert host.recv_sensor(WAIT_S) is None
    assert tick(host, device, 2) == (2, command(2))
    assert host.stats()["lost"] == 1


def test_lost_answer_makes_the_host_retransmit_it_on_the_resent_sample(pair):
    host, device, relay = pair
    for seq in range(3):
        tick(host, device, seq)
    relay.to_device = Once(is_frame("ACTUATOR"), drop)
    device.send_sensor(3, sample(3))
    assert host.recv_sensor(WAIT_S) == (3, sample(3))
    host.send_actuator(3, command(3))
    assert device.recv_actuator(WAIT_S) is None  # the answer was lost
    device.send_sensor(3, sample(3))  # lockstep re-send
    assert host.recv_sensor(WAIT_S) is None  # a duplicate for the host: not delivered again ...
    assert device.recv_actuator(WAIT_S) == (3, command(3))  # ... but its answer was re-sent unchanged
    assert counters(host, "duplicate", "retransmits") == {"duplicate": 1, "retransmits": 1}
    assert tick(host, device, 4) == (4, command(4))
    assert device.stats()["lost"] == 0  # the retransmit carried the lost frame's counter


def test_repeated_actuator_frame_is_acted_upon_once(pair):
    host, device, relay = pair
    tick(host, device, 0)
    relay.to_device = Once(is_frame("ACTUATOR"), twice)
    assert tick(host, device, 1) == (1, command(1))
    assert device.recv_actuator(WAIT_S) is None
    assert device.stats()["duplicate"] == 1


def test_repeated_sensor_frames_are_dropped(pair):
    host, device, relay = pair
    tick(host, device, 0)
    relay.to_host = Once(is_frame("SENSOR_A"), twice)
    assert tick(host, device, 1) == (1, command(1))
    assert host.stats()["duplicate"] == 1


@pytest.mark.parametrize("name", ["SENSOR_A", "SENSOR_B", "SENSOR_C"])
@pytest.mark.parametrize("bit", [0, 9, 30, 63])
def test_corrupted_sensor_frame_is_never_acted_upon(pair, name, bit):
    host, device, relay = pair
    tick(host, device, 0)
    relay.to_host = Once(is_frame(name), flip_bit(bit))
    assert tick(host, device, 1) is None
    assert host.stats()["crc_errors"] == 1
    assert tick(host, device, 2) == (2, command(2))  # and the link goes on


def test_corrupted_actuator_frame_is_never_acted_upon(pair):
    host, device, relay = pair
    relay.to_device = Once(is_frame("ACTUATOR"), flip_bit(21))
    assert tick(host, device, 0) is None
    assert device.stats()["crc_errors"] == 1


def _recounted(msg: can.Message, counter: int) -> can.Message:
    data = bytearray(msg.data)
    data[1] = counter
    data[0] = frame_crc(cp.BY_ID[msg.arbitration_id].data_id, data)  # a valid CRC: only the counter is wrong
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False)


def test_part_with_a_wrong_counter_breaks_the_sample(pair):
    host, device, relay = pair
    tick(host, device, 0)
    relay.to_host = Once(is_frame("SENSOR_C"), lambda m: [_recounted(m, 9)])
    assert tick(host, device, 1) is None
    assert host.stats()["incomplete"] == 1


def test_replayed_old_sample_is_stale_and_dropped(pair):
    host, device, relay = pair
    captured: list[can.Message] = []
    relay.to_host = lambda m: (captured.append(m) if m.data[1] == 2 else None) or [m]
    for seq in range(5):
        tick(host, device, seq)
    for m in captured:  # the frames of sample 2 again, after sample 4
        relay.host_side.send(m)
    assert host.recv_sensor(WAIT_S) is None
    assert host.stats()["out_of_order"] == 1


def test_answer_to_an_older_sample_is_late(pair):
    host, device, _ = pair
    tick(host, device, 0)
    device.send_sensor(1, sample(1))
    host.recv_sensor(WAIT_S)
    device.send_sensor(2, sample(2))  # the device moved on (real time) before the answer to 1 came
    host.send_actuator(1, command(1))
    assert device.recv_actuator(WAIT_S) is None
    assert device.stats()["late"] == 1


def test_answer_to_a_sample_never_sent_is_out_of_order(pair):
    host, device, _ = pair
    tick(host, device, 0)
    device.send_sensor(1, sample(1))
    host.recv_sensor(WAIT_S)
    host.send_actuator(2, command(2))  # answers a sample the device has not sent yet
    assert device.recv_actuator(WAIT_S) is None
    assert counters(device, "out_of_order", "late") == {"out_of_order": 1, "late": 0}
    host.send_actuator(1, command(1))
    assert device.recv_actuator(WAIT_S) == (1, command(1))


def test_actuator_with_stale_counter_is_dropped(pair):
    host, device, relay = pair
    captured: list[can.Message] = []
    relay.to_device = lambda m: (captured.append(m) if frame_name(m) == "ACTUATOR" else None) or [m]
    for seq in range(3):
        tick(host, device, seq)
    device.send_sensor(3, sample(3))
    host.recv_sensor(WAIT_S)
    relay.device_side.send(captured[0])  # an old ACTUATOR frame replayed where the answer to 3 is expected
    assert device.recv_actuator(WAIT_S) is None
    assert device.stats()["out_of_order"] == 1


def test_stop_and_a_new_session(pair):
    host, device, _ = pair
    tick(host, device, 0)
    host.send_stop()
    with pytest.raises(StopRequested):
        device.recv_actuator(WAIT_S)
    t = threading.Thread(target=device.wait_handshake, args=(INFO, 2.0))
    t.start()
    assert host.handshake(TimingMode.LOCKSTEP, 2.0) == INFO
    t.join()
    assert tick(host, device, 0) == (0, command(0))  # the new session starts at seq 0 again


def test_hello_of_a_new_host_session_ends_the_running_one(pair):
    host, device, _ = pair
    tick(host, device, 0)
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("info", host.handshake(TimingMode.LOCKSTEP, 2.0)))
    t.start()
    with pytest.raises(StopRequested):
        device.recv_actuator(2.0)
    assert device.wait_handshake(INFO, 2.0) is TimingMode.LOCKSTEP  # answers the HELLO that ended the session
    t.join()
    assert result["info"] == INFO


def test_lost_answer_is_repeated_for_the_next_hello():
    name = f"link{next(_names)}"
    relay = CanRelay.virtual(name, to_host=Once(is_frame("ANSWER"), drop))
    host, device = CanHostLink(f"virtual:{name}-host"), CanDeviceLink(f"virtual:{name}-dev")
    try:
        t = threading.Thread(target=lambda: (device.wait_handshake(INFO, 2.0), device.recv_actuator(0.5)))
        t.start()
        assert host.handshake(TimingMode.LOCKSTEP, 2.0) == INFO
        t.join()
        assert host.stats()["incomplete"] == 3  # the DEVICE_INFO and the two id segments of the lost answer
    finally:
        host.close(), device.close(), relay.close()


def test_faults_arrive_whole_and_a_broken_text_is_reported():
    host, device = CanHostLink("virtual:faults"), CanDeviceLink("virtual:faults")
    device.send_fault(Fault.report(1, "no valid ACTUATOR for 3 ticks: motors set to 0"))
    assert host.recv_sensor(WAIT_S) is None
    assert host.poll_faults() == [Fault.report(1, "no valid ACTUATOR for 3 ticks: motors set to 0")]
    assert host.poll_faults() == []
    device.send_fault(Fault.report(4, "x" * 100))
    host.recv_sensor(WAIT_S)
    assert host.poll_faults() == [Fault.report(4, "x" * 64)]
    host.close(), device.close()


def test_unpolled_faults_keep_the_newest_64_and_count_the_rest():
    host, device = CanHostLink("virtual:faultcap"), CanDeviceLink("virtual:faultcap")
    for i in range(66):
        device.send_fault(Fault.report(4, f"f{i}"))
    for _ in range(40):
        if host.stats()["frames_rx"] >= 2 * 66:  # FAULT + one FAULT_TEXT each
            break
        host.recv_sensor(0.05)
    assert [f.detail for f in host.poll_faults()] == [f"f{i}" for i in range(2, 66)]
    assert host.stats()["faults_dropped"] == 2
    host.close(), device.close()


@pytest.mark.parametrize("channel, info", [
    ("refuse", DeviceInfo(PROTOCOL_VERSION, "rt", 0x01, TimingMode.REALTIME)),  # real time only
    ("nomode", DeviceInfo(PROTOCOL_VERSION, "none", 0x0C, TimingMode.LOCKSTEP)),  # announces no timing mode: refuses both, as over serial
], ids=["realtime-only device", "device announcing no timing mode"])
def test_a_lockstep_hello_to_a_device_without_lockstep_is_refused_with_a_fault(channel, info):
    host, device = CanHostLink(f"virtual:{channel}"), CanDeviceLink(f"virtual:{channel}")
    t = threading.Thread(target=lambda: pytest.raises(LinkError, device.wait_handshake, info, 0.5))
    t.start()
    with pytest.raises(LinkError, match="fault 3: timing mode lockstep not supported"):
        host.handshake(TimingMode.LOCKSTEP, 0.4)
    t.join()
    host.close(), device.close()


def test_foreign_and_error_frames_are_counted_and_ignored():
    host, device = CanHostLink("virtual:shared"), CanDeviceLink("virtual:shared")
    other = can.Bus(interface="virtual", channel="shared")
    try:
        other.send(can.Message(arbitration_id=0x555, data=b"\x01\x02", is_extended_id=False))
        other.send(can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=True))
        other.send(can.Message(arbitration_id=0x120, is_remote_frame=True, dlc=8, is_extended_id=False))
        other.send(can.Message(arbitration_id=0x120, data=bytes(5), is_extended_id=False))
        other.send(can.Message(is_error_frame=True, arbitration_id=0x20, data=bytes(8)))
        assert host.recv_sensor(WAIT_S) is None
        assert counters(host, "foreign", "malformed", "error_frames") == {"foreign": 2, "malformed": 2, "error_frames": 1}
        assert device.recv_actuator(WAIT_S) is None
        assert counters(device, "foreign", "error_frames") == {"foreign": 4, "error_frames": 1}  # all ours: SENSOR_A
    finally:
        host.close(), device.close(), other.shutdown()


def test_socketcan_bus_off_error_frame_is_a_link_error():
    # a SocketCAN-style error frame (class bits in the ID) delivered through a virtual bus standing in for can0
    host = CanHostLink("socketcan:can0", bus=can.Bus(interface="virtual", channel="busoff"))
    other = can.Bus(interface="virtual", channel="busoff")
    other.send(can.Message(is_error_frame=True, arbitration_id=0x20, data=bytes(8)))
    assert host.recv_sensor(WAIT_S) is None and "no ACK" in host.last_error
    other.send(can.Message(is_error_frame=True, arbitration_id=0x40, data=bytes(8)))
    with pytest.raises(LinkError, match="bus-off on socketcan:can0"):
        host.recv_sensor(WAIT_S)
    host.close(), other.shutdown()


@pytest.mark.parametrize("spec, message", [
    ("nosuch:can0", "unknown CAN interface 'nosuch'.*python-can supports: .*socketcan.*virtual"),
    ("virtual", "not INTERFACE:CHANNEL"),
    ("slcan:", "not INTERFACE:CHANNEL"),
    ("slcan:/dev/no-such-tty", "cannot open CAN bus 'slcan:/dev/no-such-tty'"),
    ("serial:/dev/no-such-tty", "cannot open CAN bus 'serial:/dev/no-such-tty'"),
    ("slcan:fd://987", "not an open file descriptor"),
    ("vector:0", "'vector' is not usable here .*Windows.*python-can supports: .*socketcan"),  # a driver python-can lacks here
    ("pcan:PCAN_USBBUS1", "cannot open CAN bus 'pcan:PCAN_USBBUS1'"),  # no PCAN-Basic library or no adapter
])
def test_bad_specs_give_one_clear_error(spec, message):
    with pytest.raises(LinkError, match=message):
        open_host_link(spec)


def test_bad_bitrate_is_refused():
    with pytest.raises(LinkError, match="bitrate must be positive"):
        open_device_link("virtual:x", 0)


_FUZZ_OPS = st.lists(st.tuples(st.integers(0, 40), st.integers(0, 2), st.sampled_from(["whole", "ok", "flip", "repeat", "recount"]),
                               st.integers(0, 63)), max_size=80)


@settings(max_examples=60, deadline=None)
@given(ops=_FUZZ_OPS)
def test_random_frame_streams_only_ever_deliver_whole_newer_samples(ops):
    """Parts of samples 0..40 in any order, repeated, corrupted or with wrong counters: never a wrong sample."""
    name = f"fuzz{next(_names)}"
    host, device = CanHostLink(f"virtual:{name}"), CanDeviceLink(f"virtual:{name}")
    injector = can.Bus(interface="virtual", channel=name)
    try:
        t = threading.Thread(target=device.wait_handshake, args=(INFO, 2.0))
        t.start()
        host.handshake(TimingMode.LOCKSTEP, 2.0)
        t.join()
        delivered = []
        for seq, part, action, arg in ops:
            frames = [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in cp.encode_sensor(seq, sample(seq))]
            msgs = frames if action == "whole" else [frames[part]]
            if action == "flip":
                msgs = flip_bit(arg)(msgs[0])
            elif action == "recount":
                msgs = [_recounted(msgs[0], 100 + arg)]  # a valid CRC on a counter no sample here carries
            elif action == "repeat":
                msgs = msgs * 2
            for msg in msgs:
                injector.send(msg)
            while (got := host.recv_sensor(0.0)) is not None:
                delivered.append(got)
        assert all(s == sample(q) for q, s in delivered)  # whole, and each part from the sample its seq names
        assert [q for q, _ in delivered] == sorted({q for q, _ in delivered})  # strictly newer each time
    finally:
        host.close(), device.close(), injector.shutdown()


def test_device_waits_for_a_hello_without_a_time_limit():
    """`nxtway device` waits forever by default: an infinite timeout must not overflow any wait below it."""
    host, device = CanHostLink("virtual:forever"), CanDeviceLink("virtual:forever")
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("mode", device.wait_handshake(INFO, float("inf"))))
    t.start()
    try:
        t.join(1.5)  # longer than the links' longest single wait (MAX_WAIT_S)
        assert t.is_alive()
        assert host.handshake(TimingMode.LOCKSTEP, 2.0) == INFO
        t.join(5)
        assert result["mode"] is TimingMode.LOCKSTEP
    finally:
        host.close(), device.close()
