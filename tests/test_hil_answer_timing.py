"""When a real-time answer takes effect (docs/protocol.md, 'Timing'): the answer to sample k drives the motors from tick k+1.

The emulator samples at each tick before it latches the PWM for the period
that starts there, so sample k+1 never shows the answer to sample k, and
sample k+2 does when the answer came within the period. The robot is held
(CALIBRATING) until the answer to sample K releases it with full PWM, so its
wheels stand still until that answer drives them.
"""

from __future__ import annotations

import pytest

from core.records import ActuatorCommand, Mode
from hil.link import TimingMode
from hil.serial_link import open_host_link
from hil_testing.harness import start_device

pytestmark = pytest.mark.realtime

K = 50
HOLD = ActuatorCommand(0, 0, int(Mode.CALIBRATING))
DRIVE = ActuatorCommand(100, 100, int(Mode.BALANCING))


def _encoders_by_seq(samples_after: int) -> tuple[dict[int, tuple[int, int]], dict]:
    device = start_device("--mode", "realtime")
    link = open_host_link(device.port)
    encoders: dict[int, tuple[int, int]] = {}
    try:
        link.handshake(TimingMode.REALTIME, 5.0)
        while True:
            got = link.recv_sensor(2.0)
            assert got is not None, "the device stopped sending"
            seq, sample = got
            encoders[seq] = (sample.enc_l_deg, sample.enc_r_deg)
            link.send_actuator(seq, DRIVE if seq >= K else HOLD)  # at once: well within the 4 ms period
            if seq >= K + samples_after:
                break
        link.send_stop()
    finally:
        link.close()
    _, result = device.result()
    return encoders, result


def test_the_answer_to_sample_k_is_first_seen_in_sample_k_plus_2():
    encoders, result = _encoders_by_seq(12)
    assert all(encoders[seq] == (0, 0) for seq in encoders if seq <= K + 1)  # the answer to K has not driven the motors yet
    moved = [seq for seq in sorted(encoders) if encoders[seq][0] > 0 and encoders[seq][1] > 0]
    assert moved, "full PWM never turned the wheels"
    # a late answer (a loaded machine) only delays the step: it is dropped and the PWM held; never earlier than K+2
    assert moved[0] >= K + 2
    if result["stats"]["deadline_misses"] == 0 and result["stats"]["stalled_periods"] == 0:
        assert moved[0] == K + 2
