"""The session rules docs/protocol.md states in 'Session rules in detail', one by one, over a real pty (and CAN for HELLO ranges)."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
import serial

from core.records import ActuatorCommand, SensorSample
from hil import can_protocol as cp
from hil import serial_protocol as sp
from hil.can_link import CanDeviceLink
from hil.link import PROTOCOL_VERSION, DeviceInfo, FaultCode, LinkError, StopRequested, TimingMode
from hil.serial_link import SerialDeviceLink, open_host_link
from hil.session import Hello, check_hello
from hil_testing.harness import NXTWAY
from hil_testing.raw_end import RawEnd, raw_pty_pair

SAMPLE = SensorSample(0, 600, 1, -1, 8000, 0)
CMD = ActuatorCommand(10, -10, 1)
CAPS = int(sp.Capability.LOCKSTEP | sp.Capability.REALTIME | sp.Capability.FAULT_REPORTS | sp.Capability.LOCKSTEP_RESEND)
INFO = DeviceInfo(PROTOCOL_VERSION, "test-dev", CAPS, TimingMode.LOCKSTEP)


def is_ack(frame: sp.Frame) -> bool:
    return isinstance(frame, sp.HelloAck)


def is_answer(frame: sp.Frame) -> bool:
    return isinstance(frame, sp.ActuatorFrame)


@pytest.fixture
def pty_pair():
    with raw_pty_pair() as pair:
        yield pair


def test_every_hello_mode_but_0_and_1_is_refused_with_fault_3_and_every_other_version_with_fault_2():
    for mode in (2, 3, 255):
        refusal = check_hello(Hello(PROTOCOL_VERSION, mode), INFO)
        assert refusal.code == FaultCode.UNSUPPORTED_MODE
    for version in (0, 1, PROTOCOL_VERSION + 1, 255):
        assert check_hello(Hello(version, 1), INFO).code == FaultCode.UNSUPPORTED_VERSION


def test_a_can_hello_with_mode_2_or_version_0_is_well_formed_and_refused_like_on_serial():
    for version, mode in ((PROTOCOL_VERSION, 2), (0, 1)):
        frame = cp.encode(cp.HELLO, 0, (version, mode, 7))
        msg, _, values = cp.decode(cp.HELLO.can_id, frame)
        assert msg is cp.HELLO
        event = CanDeviceLink._decode(object.__new__(CanDeviceLink), (msg, 0, values))
        assert isinstance(event, Hello) and check_hello(event, INFO).code in REFUSALS


REFUSALS = (FaultCode.UNSUPPORTED_VERSION, FaultCode.UNSUPPORTED_MODE)


def test_a_repeated_hello_asking_for_another_mode_opens_a_new_session_in_that_mode(pty_pair):
    master, slave = pty_pair
    link, raw = SerialDeviceLink(serial.serial_for_url(f"fd://{master}"), "test"), RawEnd(slave)
    try:
        raw.send(sp.Hello(PROTOCOL_VERSION, int(TimingMode.LOCKSTEP)))
        assert link.wait_handshake(INFO, 1.0) is TimingMode.LOCKSTEP
        link.send_sensor(0, SAMPLE)
        raw.send(sp.Hello(PROTOCOL_VERSION, int(TimingMode.REALTIME)))  # before any ACTUATOR, but another mode
        with pytest.raises(StopRequested, match="new session"):
            link.recv_actuator(1.0)
        assert link.wait_handshake(INFO, 1.0) is TimingMode.REALTIME
        acks = [f for f in raw.expect(2, match=is_ack) + raw.frames() if is_ack(f)]
        assert [a.mode for a in acks] == [int(TimingMode.LOCKSTEP), int(TimingMode.REALTIME)]
    finally:
        link.close()


def test_a_repeated_hello_ack_is_not_followed_by_sensor_0_again(pty_pair):
    master, slave = pty_pair
    link, raw = SerialDeviceLink(serial.serial_for_url(f"fd://{master}"), "test"), RawEnd(slave)
    try:
        raw.send(sp.Hello(PROTOCOL_VERSION, 1))
        link.wait_handshake(INFO, 1.0)
        link.send_sensor(0, SAMPLE)
        raw.send(sp.Hello(PROTOCOL_VERSION, 1), sp.ActuatorFrame(0, CMD))  # the answer after it: the HELLO has been read
        assert link.recv_actuator(5.0) == (0, CMD)
        got = raw.expect(3) + raw.frames()
        assert [type(f) for f in got] == [sp.HelloAck, sp.SensorFrame, sp.HelloAck]  # the re-send timer sends it
    finally:
        link.close()


def test_the_host_ends_the_attempt_on_a_refusal_or_a_wrong_ack_and_counts_frames_before_the_ack(pty_pair):
    master, slave = pty_pair
    link, raw = open_host_link(os.ttyname(slave), 460800), RawEnd(master)
    try:
        raw.send(sp.SensorFrame(0, SAMPLE), sp.ActuatorFrame(0, CMD), sp.FaultFrame(FaultCode.UNSUPPORTED_VERSION, "no"))
        with pytest.raises(LinkError, match="UNSUPPORTED_VERSION"):
            link.handshake(TimingMode.LOCKSTEP, 2.0)
        assert link.stats()["unexpected"] == 2
        raw.send(sp.HelloAck(PROTOCOL_VERSION, int(TimingMode.REALTIME), CAPS, "x"))
        with pytest.raises(LinkError, match="expected version"):
            link.handshake(TimingMode.LOCKSTEP, 2.0)
        raw.send(sp.HelloAck(PROTOCOL_VERSION + 1, int(TimingMode.LOCKSTEP), CAPS, "x"))
        with pytest.raises(LinkError, match="expected version"):
            link.handshake(TimingMode.LOCKSTEP, 2.0)
    finally:
        link.close()


def test_a_resent_sensor_the_host_answered_counts_as_duplicate_and_retransmits_and_a_second_ack_as_unexpected(pty_pair):
    master, slave = pty_pair
    link, raw = open_host_link(os.ttyname(slave), 460800), RawEnd(master)
    try:
        raw.send(sp.HelloAck(PROTOCOL_VERSION, 1, CAPS, "x"))
        link.handshake(TimingMode.LOCKSTEP, 2.0)
        raw.send(sp.SensorFrame(0, SAMPLE))
        assert link.recv_sensor(1.0) == (0, SAMPLE)
        link.send_actuator(0, CMD)
        # sample 1 after them: once the host takes it, it has read the two before
        raw.send(sp.SensorFrame(0, SAMPLE), sp.HelloAck(PROTOCOL_VERSION, 1, CAPS, "x"), sp.SensorFrame(1, SAMPLE))
        assert link.recv_sensor(5.0) == (1, SAMPLE)
        s = link.stats()
        assert (s["duplicate"], s["retransmits"], s["unexpected"]) == (1, 1, 1)
        got = raw.expect(2, match=is_answer) + raw.frames()
        assert [f for f in got if is_answer(f)] == [sp.ActuatorFrame(0, CMD)] * 2
    finally:
        link.close()


def test_hil_json_prints_one_object_with_the_error_when_the_handshake_fails(tmp_path, pty_pair):
    master, slave = pty_pair
    log = tmp_path / "hil.mcap"
    proc = subprocess.run([*NXTWAY, "hil", "--serial", os.ttyname(slave), "--json", "--handshake-timeout", "0.3",
                           "--out", str(log)], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert proc.returncode != 0 and len(lines) == 1, (proc.stdout, proc.stderr)
    result = json.loads(lines[0])
    assert result["passed"] is False and "no answer from a device within 0.3 s" in result["error"]
    assert result["ended"].startswith("no session: ") and result["log"] == str(log) and result["ticks"] == 0
    assert result["exit_code"] == proc.returncode
