"""The shipped DBC describes exactly the frames the codec makes: cantools and hil.can_protocol agree both ways."""

from __future__ import annotations

import threading
import time

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.records import ActuatorCommand, SensorSample
from hil import can_protocol as cp
from hil.can_dbc import DBC_PATH, dbc_text
from hil.can_e2e import frame_crc
from hil.can_link import CanDeviceLink, CanHostLink
from hil.link import PROTOCOL_VERSION, DeviceInfo, Fault, StopRequested, TimingMode

DB = cantools.database.load_file(str(DBC_PATH))


def test_shipped_dbc_is_the_generated_one():
    assert DBC_PATH.read_text() == dbc_text(), "run `python -m hil.can_dbc` and commit hil/nxtway.dbc"


def test_dbc_lists_every_message_with_its_id_sender_and_signals():
    assert sorted(m.frame_id for m in DB.messages) == sorted(m.can_id for m in cp.MESSAGES)
    for msg in cp.MESSAGES:
        dbm = DB.get_message_by_frame_id(msg.can_id)
        assert dbm.name == msg.name and dbm.length == 8 and not dbm.is_extended_frame
        assert dbm.senders == [msg.sender]
        assert [s.name for s in dbm.signals] == ["crc", "counter", *msg.names]
        for sig in msg.signals:
            dsig = dbm.get_signal_by_name(sig.name)
            assert (dsig.minimum, dsig.maximum, dsig.is_signed, dsig.length) == (sig.lo, sig.hi, sig.signed, sig.bits)
            assert (dsig.unit or "") == sig.unit


@st.composite
def message_values(draw):
    msg = draw(st.sampled_from(cp.MESSAGES))
    values = draw(st.tuples(*(st.integers(s.lo, s.hi) for s in msg.signals)))
    return msg, draw(st.integers(0, 255)), values


@settings(max_examples=300, deadline=None)
@given(mv=message_values())
def test_codec_to_cantools(mv):
    msg, counter, values = mv
    data = cp.encode(msg, counter, values)
    decoded = DB.decode_message(msg.can_id, data, decode_choices=False)
    assert decoded == {"crc": data[0], "counter": counter, **dict(zip(msg.names, values))}


@settings(max_examples=300, deadline=None)
@given(mv=message_values())
def test_cantools_to_codec(mv):
    msg, counter, values = mv
    signals = {"crc": 0, "counter": counter, **dict(zip(msg.names, values))}
    raw = bytearray(DB.encode_message(msg.can_id, signals, strict=True))
    raw[0] = frame_crc(msg.data_id, raw)  # cantools knows where the CRC goes, not how to compute it
    assert cp.decode(msg.can_id, bytes(raw)) == (msg, counter, values)


@pytest.mark.parametrize("device_late_s", [0.0, 0.25], ids=["prompt", "late"])
def test_cantools_decodes_real_link_traffic_like_the_links_do(device_late_s):
    """Sniff a host/device session on the virtual bus and decode every frame with cantools from the DBC. A device that
    answers late (or a loaded machine) has HELLO repeated every 100 ms: each HELLO it reads is answered, identity and all."""
    sniffer = can.Bus(interface="virtual", channel=f"dbc-sniff-{device_late_s}")
    host = CanHostLink(f"virtual:dbc-sniff-{device_late_s}")
    device = CanDeviceLink(f"virtual:dbc-sniff-{device_late_s}")
    got: list[tuple[int, ActuatorCommand]] = []

    def run_device():
        time.sleep(device_late_s)
        device.wait_handshake(DeviceInfo(PROTOCOL_VERSION, "nxtway-emu", 3, TimingMode.LOCKSTEP), 2.0)
        for seq in range(20):
            device.send_sensor(seq, SensorSample(seq * 4000, 600 + seq, -seq * 7, seq * 5, 8100 - seq, seq % 3))
            got.append(device.recv_actuator(2.0))
        device.send_fault(Fault.report(1, "host silent: motors off"))
        try:
            device.recv_actuator(2.0)
        except StopRequested:
            pass

    t = threading.Thread(target=run_device)
    t.start()
    try:
        info = host.handshake(TimingMode.LOCKSTEP, 2.0)
        host_samples = []
        for _ in range(20):
            seq, sample = host.recv_sensor(2.0)
            host_samples.append((seq, sample))
            host.send_actuator(seq, ActuatorCommand(seq - 10, 10 - seq, 1))
        while not (faults := host.poll_faults()):
            assert host.recv_sensor(0.2) is None
        host.send_stop()
        t.join(5)
        retransmits = host.stats()["retransmits"]
        frames = []
        while (m := sniffer.recv(0)) is not None:
            frames.append(m)
    finally:
        host.close(), device.close(), sniffer.shutdown()

    by_name: dict[str, list[dict]] = {}
    for m in frames:
        d = DB.decode_message(m.arbitration_id, m.data, decode_choices=False)
        assert d == {"crc": m.data[0], "counter": m.data[1], **dict(zip(cp.BY_ID[m.arbitration_id].names,
                                                                         cp.decode(m.arbitration_id, m.data)[2]))}
        by_name.setdefault(DB.get_message_by_frame_id(m.arbitration_id).name, []).append(d)
    # the sensor samples cantools sees are the ones the host link delivered
    sensor = [{**a, **b, **c} for a, b, c in zip(by_name["SENSOR_A"], by_name["SENSOR_B"], by_name["SENSOR_C"])]
    assert [((s["seq_hi"] << 8) | s["counter"], SensorSample.from_dict(s)) for s in sensor] == host_samples
    # the host re-sends its latest answer, byte for byte, after a 100 ms wait with no new sample from a device that does not
    # re-send (capabilities 3: bit 3 clear), as a loaded machine can make it wait here: each repeat taken once
    on_bus = by_name["ACTUATOR"]
    answers = [a for i, a in enumerate(on_bus) if i == 0 or a["seq"] != on_bus[i - 1]["seq"]]
    assert all(a == on_bus[i - 1] for i, a in enumerate(on_bus) if i and a["seq"] == on_bus[i - 1]["seq"])
    assert len(on_bus) - len(answers) == retransmits
    assert [(a["seq"], ActuatorCommand.from_dict(a)) for a in answers] == got
    idents: list[bytes] = []  # one identity (segments 0, 1, ...) after each ANSWER on the bus
    for seg in by_name["DEVICE_ID"]:
        if seg["segment"] == 0:
            idents.append(b"")
        idents[-1] += bytes(seg[f"text{i}"] for i in range(5))
    assert [i.rstrip(b"\x00").decode() for i in idents] == [info.device_id] * len(by_name["ANSWER"])
    assert info.device_id == "nxtway-emu" and 1 <= len(by_name["ANSWER"]) <= len(by_name["HELLO"])
    if device_late_s:
        assert len(by_name["HELLO"]) >= 2  # the host repeated HELLO while the device was not yet listening
    text = bytes(b for seg in by_name["FAULT_TEXT"] for b in (seg[f"text{i}"] for i in range(5)))
    assert [(f.code, f.detail) for f in faults] == [(by_name["FAULT"][0]["code"], text.rstrip(b"\x00").decode())]
    assert len(by_name["STOP"]) == 3 and by_name["HELLO"][0]["timing_mode"] == 1  # STOP goes out three times
