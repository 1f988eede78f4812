"""The host honours the capabilities a device announces (docs/protocol.md, 'Capabilities'), over a real pty.

A device plays its end as raw frames (hil_testing/raw_end.py): a HELLO_ACK for
a mode its capabilities lack ends the attempt; in lockstep with a device that
does not re-send (bit 3 clear) the host re-sends its latest answer after each
wait that brought no sample (so a lost ACTUATOR is recovered), and a run whose
SENSOR frame was lost ends with a link-lost error that says why; a device
that re-sends is never sent an answer twice unasked.
"""

from __future__ import annotations

import os
import threading
import time

import pytest

from core.records import ActuatorCommand, SensorSample
from hil import serial_protocol as sp
from hil.bridge import run_bridge
from hil.link import PROTOCOL_VERSION, STOP_REPEATS, Capability, LinkError, TimingMode
from hil.serial_link import open_host_link
from hil_testing.raw_end import RawEnd, raw_pty_pair
from sim.scenario import default_scenario

SAMPLE = SensorSample(0, 600, 1, -1, 8000, 0)
CMD = ActuatorCommand(10, -10, 1)
NO_RESEND = int(Capability.LOCKSTEP | Capability.REALTIME | Capability.FAULT_REPORTS)
RESEND = NO_RESEND | int(Capability.LOCKSTEP_RESEND)


@pytest.fixture
def host_and_device():
    with raw_pty_pair() as (master, slave):
        link = open_host_link(os.ttyname(slave), 460800)
        yield link, RawEnd(master)
        link.close()


def open_session(link, raw: RawEnd, caps: int, mode: TimingMode = TimingMode.LOCKSTEP) -> None:
    raw.send(sp.HelloAck(PROTOCOL_VERSION, int(mode), caps, "raw"))
    assert link.handshake(mode, 2.0).capabilities == caps
    raw.send(sp.SensorFrame(0, SAMPLE))
    assert link.recv_sensor(1.0) == (0, SAMPLE)
    link.send_actuator(0, CMD)


def is_answer(frame: sp.Frame) -> bool:
    return isinstance(frame, sp.ActuatorFrame)


def answers(raw: RawEnd, n: int) -> list:
    """The next `n` ACTUATOR frames, waited for (the HELLOs before them left out)."""
    return [f for f in raw.expect(n, match=is_answer) if is_answer(f)]


def more_answers(raw: RawEnd) -> list:
    """ACTUATOR frames that come before a short quiet window: only for asserting that there are none."""
    return [f for f in raw.frames() if is_answer(f)]


@pytest.mark.parametrize("mode, caps", [(TimingMode.LOCKSTEP, int(Capability.REALTIME | Capability.LOCKSTEP_RESEND)),
                                        (TimingMode.REALTIME, int(Capability.LOCKSTEP | Capability.LOCKSTEP_RESEND))])
def test_a_hello_ack_for_a_mode_the_device_does_not_announce_ends_the_attempt(host_and_device, mode, caps):
    link, raw = host_and_device
    raw.send(sp.HelloAck(PROTOCOL_VERSION, int(mode), caps, "raw"))
    with pytest.raises(LinkError, match=f"acknowledged {mode.name.lower()} mode but its capabilities 0x{caps:04x} do not include it"):
        link.handshake(mode, 2.0)


def test_lockstep_without_device_resend_the_host_resends_its_answer_after_a_wait_with_no_sample(host_and_device):
    link, raw = host_and_device
    open_session(link, raw, NO_RESEND)
    assert answers(raw, 1) == [sp.ActuatorFrame(0, CMD)]  # as if lost on its way: the device will not ask again
    assert link.recv_sensor(0.1) is None
    assert link.recv_sensor(0.1) is None
    assert answers(raw, 2) == [sp.ActuatorFrame(0, CMD)] * 2  # once per wait, byte for byte
    assert link.stats()["retransmits"] == 2
    assert link.recv_sensor(0.0) is None and more_answers(raw) == []  # a poll (timeout 0) is not a wait
    raw.send(sp.SensorFrame(1, SAMPLE))  # the device got the answer: the session goes on
    assert link.recv_sensor(1.0) == (1, SAMPLE)
    assert link.stats()["duplicate"] == 0


@pytest.mark.parametrize("mode, caps", [(TimingMode.LOCKSTEP, RESEND), (TimingMode.REALTIME, NO_RESEND)])
def test_a_device_that_resends_or_runs_in_real_time_is_never_sent_an_answer_twice_unasked(host_and_device, mode, caps):
    link, raw = host_and_device
    open_session(link, raw, caps, mode)
    assert link.recv_sensor(0.1) is None and link.recv_sensor(0.1) is None
    assert answers(raw, 1) == [sp.ActuatorFrame(0, CMD)] and more_answers(raw) == [] and link.stats()["retransmits"] == 0


def _lockstep_device_without_resend(raw: RawEnd, lose_sample: int, stop: threading.Event, seen: list) -> None:
    """Answer HELLO, then one sample per answer (never re-sent) until sample `lose_sample`, which is lost on its way.

    Each frame is acted on as soon as it is read (no quiet window first), and kept in `seen`."""
    seq, opened = 0, False
    while not stop.is_set():
        for f in raw.read(0.05):
            seen.append(f)
            if isinstance(f, sp.Hello) and not opened:
                opened = True
                raw.send(sp.HelloAck(PROTOCOL_VERSION, f.mode, NO_RESEND, "raw"), sp.SensorFrame(0, SAMPLE))
            elif isinstance(f, sp.ActuatorFrame) and f.seq == seq:
                seq += 1
                if seq != lose_sample:
                    raw.send(sp.SensorFrame(seq, SAMPLE))


def test_a_lost_sensor_frame_of_a_device_without_resend_ends_the_run_saying_why(host_and_device, tmp_path):
    link, raw = host_and_device
    stop, seen = threading.Event(), []
    device = threading.Thread(target=_lockstep_device_without_resend, args=(raw, 50, stop, seen), daemon=True)
    device.start()
    try:
        t0 = time.monotonic()
        result = run_bridge(link, default_scenario(), tmp_path / "hil.mcap", mode=TimingMode.LOCKSTEP, link_lost_s=0.5,
                            handshake_timeout_s=10)
    finally:
        stop.set()
        device.join(10)
    assert not device.is_alive()
    stops_read = sum(isinstance(f, sp.StopFrame) for f in seen)
    seen += raw.expect(STOP_REPEATS - stops_read, match=lambda f: isinstance(f, sp.StopFrame))  # the rest, up to the last STOP
    assert result.ended.startswith("link lost: no valid sensor frame for 0.5 s"), result.ended
    assert "does not re-send in lockstep (capabilities 0x0007, bit 3 clear)" in result.ended
    assert result.ticks > 49 and time.monotonic() - t0 < 60
    # each of samples 0..49 was answered once when fresh; every further ACTUATOR is one of the host's re-sends: of
    # answer 49 on its stale ticks (at least one), and of an earlier answer on any tick that went stale while waiting
    answered = [f.seq for f in seen if isinstance(f, sp.ActuatorFrame)]
    assert sorted(set(answered)) == list(range(50)) and answered.count(49) >= 2
    assert result.stats["retransmits"] == len(answered) - 50
