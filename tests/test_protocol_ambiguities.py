"""The answers docs/protocol.md gives to the questions a device written from it alone had to guess, each checked against
the device session over a real pty (or, for the real-time counting, on the emulator's own bookkeeping)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import serial

from core.records import ActuatorCommand, SensorSample
from hil import serial_protocol as sp
from hil.device import _missed_period
from hil.link import HOST_SILENT_TICKS, PROTOCOL_VERSION, DeviceInfo, FaultCode, LinkError, StopRequested, TimingMode
from hil.serial_link import SerialDeviceLink
from hil.session import Hello, check_hello
from hil_testing.raw_end import RawEnd, raw_pty_pair

pytestmark = pytest.mark.e2e

SAMPLE = SensorSample(0, 600, 1, -1, 8000, 0)
CMD = ActuatorCommand(10, -10, 1)
CAPS = int(sp.Capability.LOCKSTEP | sp.Capability.REALTIME | sp.Capability.FAULT_REPORTS | sp.Capability.LOCKSTEP_RESEND)
INFO = DeviceInfo(PROTOCOL_VERSION, "test-dev", CAPS, TimingMode.LOCKSTEP)


@pytest.fixture
def device():
    """A device session on a pty's master, and the test playing the host on its slave."""
    with raw_pty_pair() as (master, slave):
        link, raw = SerialDeviceLink(serial.serial_for_url(f"fd://{master}"), "test"), RawEnd(slave)
        yield link, raw
        link.close()


def faults(frames) -> list[int]:
    return [f.code for f in frames if isinstance(f, sp.FaultFrame)]


def test_a_hello_with_a_bad_version_and_a_bad_mode_is_refused_with_fault_2(device):
    """The version is checked first: both wrong is UNSUPPORTED_VERSION, and the device keeps waiting."""
    assert check_hello(Hello(PROTOCOL_VERSION + 1, 7), INFO).code == FaultCode.UNSUPPORTED_VERSION
    link, raw = device
    raw.send(sp.Hello(PROTOCOL_VERSION + 1, 7))
    with pytest.raises(LinkError, match="no host said HELLO"):
        link.wait_handshake(INFO, 1.0)
    assert faults(raw.expect(1) + raw.frames()) == [FaultCode.UNSUPPORTED_VERSION]


@pytest.mark.parametrize("acted", [False, True], ids=["before-any-answer", "after-an-answer"])
def test_a_bad_hello_during_a_running_session_ends_it_and_is_refused(device, acted):
    """A HELLO that is not the identical repeat of the opening one ends the session (motors off) and is then answered
    like any HELLO in WAIT_HELLO: here refused with FAULT 2, the device waiting for a good one. Before any answer a HELLO
    of the same mode but another version used to be taken for a repeat and answered with the old HELLO_ACK."""
    link, raw = device
    raw.send(sp.Hello(PROTOCOL_VERSION, int(TimingMode.LOCKSTEP)))
    assert link.wait_handshake(INFO, 1.0) is TimingMode.LOCKSTEP
    link.send_sensor(0, SAMPLE)
    if acted:
        raw.send(sp.ActuatorFrame(0, CMD))
        assert link.recv_actuator(5.0) == (0, CMD)
        link.send_sensor(1, SAMPLE)
    raw.send(sp.Hello(PROTOCOL_VERSION + 1, int(TimingMode.LOCKSTEP)))
    with pytest.raises(StopRequested, match="new session"):
        link.recv_actuator(5.0)
    with pytest.raises(LinkError, match="no host said HELLO"):
        link.wait_handshake(INFO, 0.5)
    got = raw.expect(1, match=lambda f: isinstance(f, sp.FaultFrame)) + raw.frames()
    assert faults(got) == [FaultCode.UNSUPPORTED_VERSION]
    assert [type(f) for f in got].count(sp.HelloAck) == 1  # only the first session's: the bad HELLO was not answered


def test_the_identical_hello_before_any_answer_is_a_repeat(device):
    link, raw = device
    raw.send(sp.Hello(PROTOCOL_VERSION, int(TimingMode.LOCKSTEP)))
    link.wait_handshake(INFO, 1.0)
    link.send_sensor(0, SAMPLE)
    raw.send(sp.Hello(PROTOCOL_VERSION, int(TimingMode.LOCKSTEP)), sp.ActuatorFrame(0, CMD))
    assert link.recv_actuator(5.0) == (0, CMD)  # the same session goes on
    got = raw.expect(2, match=lambda f: isinstance(f, sp.HelloAck)) + raw.frames()
    assert faults(got) == []


def test_a_lockstep_device_counts_a_second_answer_late_once_it_sent_the_next_sample_else_duplicate(device):
    """Taking the answer to k makes a lockstep device send k+1 at once, so a second copy of that answer (the host's
    re-send of it) answers an older sample: `late`. Only a copy arriving before the next sample was sent is `duplicate`."""
    link, raw = device
    raw.send(sp.Hello(PROTOCOL_VERSION, int(TimingMode.LOCKSTEP)))
    link.wait_handshake(INFO, 1.0)
    link.send_sensor(0, SAMPLE)
    raw.send(sp.ActuatorFrame(0, CMD))
    assert link.recv_actuator(5.0) == (0, CMD)
    link.send_sensor(1, SAMPLE)
    raw.send(sp.ActuatorFrame(0, CMD), sp.ActuatorFrame(1, CMD))  # the answer to 1 after it: once taken, 0's copy was read
    assert link.recv_actuator(5.0) == (1, CMD)
    assert (link.stats()["late"], link.stats()["duplicate"]) == (1, 0)
    raw.send(sp.ActuatorFrame(1, CMD))  # a second copy while 1 is still the latest sample
    assert link.recv_actuator(0.5) is None
    assert (link.stats()["late"], link.stats()["duplicate"]) == (1, 1)


def test_every_real_time_period_without_an_answer_is_a_deadline_miss_the_host_silent_one_and_after_included():
    sent = []
    s = SimpleNamespace(missing=0, deadline_misses=0, motors_disabled=False, host_silent_events=0, last_valid=float("inf"),
                        send_fault=lambda code, detail: sent.append(code))
    for _ in range(HOST_SILENT_TICKS + 2):
        assert _missed_period(None, s) is None
    assert s.deadline_misses == HOST_SILENT_TICKS + 2 and s.host_silent_events == 1 and sent == [FaultCode.HOST_SILENT]
    assert s.motors_disabled


def test_on_can_a_hello_with_the_sessions_nonce_but_another_mode_is_a_new_session(monkeypatch):
    """The repeat is the identical HELLO on CAN too: the nonce alone used to make it one, and the device answered the
    realtime HELLO with its lockstep ANSWER again."""
    import itertools
    import threading

    from hil import can_link
    from hil.can_link import CanDeviceLink, CanHostLink
    from hil_testing.can_relay import CanRelay

    nonces = itertools.repeat(0x1234_5678)
    monkeypatch.setattr(can_link.secrets, "randbits", lambda bits: next(nonces))
    relay = CanRelay.virtual("ambiguity-nonce")
    host, dev = CanHostLink("virtual:ambiguity-nonce-host"), CanDeviceLink("virtual:ambiguity-nonce-dev")
    try:
        t = threading.Thread(target=dev.wait_handshake, args=(INFO, 2.0))
        t.start()
        assert host.handshake(TimingMode.LOCKSTEP, 2.0).timing_mode is TimingMode.LOCKSTEP
        t.join()
        dev.send_sensor(0, SAMPLE)
        result = {}
        t = threading.Thread(target=lambda: result.setdefault("info", host.handshake(TimingMode.REALTIME, 2.0)))
        t.start()
        with pytest.raises(StopRequested, match="new session"):
            dev.recv_actuator(2.0)
        assert dev.wait_handshake(INFO, 2.0) is TimingMode.REALTIME
        t.join()
        assert result["info"].timing_mode is TimingMode.REALTIME
    finally:
        host.close(), dev.close(), relay.close()
