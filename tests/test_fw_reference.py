"""Fixed point vs the float reference on the same recorded sensor sequences (issue 3).

Each sequence is recorded by closing the loop between the fixed-point
firmware and plant.sim.Plant (seeded), then fed open-loop to a fresh
fixed-point Firmware and to the float reference FloatFirmware.
"""

from __future__ import annotations

import pytest
from test_fw_support import ReplayHal, closed_loop, schedule

from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.reference_float import FloatFirmware
from plant.sim import BatteryConfig, GyroConfig

pytestmark = pytest.mark.twins

# Documented error bounds (docs/firmware.md, "Fixed point vs float"), physical units.
PSI_BOUND_RAD = 2e-5
THETA_REF_BOUND_RAD = 1e-5
THETA_BOUND_RAD = 2e-5
THETA_DOT_BOUND_RAD_S = 5e-3
E_BOUND_RAD_S = 5e-4
OFFSET_BOUND_COUNTS = 2e-4
U_BOUND_PCT = 0.1
# |u error| <= 0.1 % moves the truncation boundary on at most about that fraction of steps, per wheel.
ONE_COUNT_FRACTION = 0.02


def _push(t_s: float, duration_s: float, force_n: float):
    start, end = int(t_s / 0.004), int((t_s + duration_s) / 0.004)

    def events(tick, plant):
        if tick == start:
            plant.set_external(force_n=force_n)
        elif tick == end:
            plant.set_external(force_n=0.0)

    return events


SEQUENCES = {
    "balancing": dict(ticks=5000, seed=21),
    "driving": dict(ticks=5000, seed=22, commands=schedule((2.0, 60, 0), (9.0, -40, 0), (15.0, 0, 0))),
    "turning": dict(ticks=4000, seed=23, commands=schedule((2.0, 0, 50), (6.0, 30, -70), (12.0, 0, 0))),
    "pushes": dict(ticks=4000, seed=24, events=_push(4.0, 0.1, 2.5)),
    "low_battery": dict(ticks=4000, seed=25, battery=BatteryConfig(initial_mv=6900.0), commands=schedule((3.0, 50, 20), (9.0, 0, 0))),
    "drifting_gyro": dict(ticks=25000, seed=26, gyro=GyroConfig(offset_counts=590.0, drift_counts_per_s=0.08, noise_counts=0.7)),
}


def _compare(name: str):
    run, _, _ = closed_loop(**SEQUENCES[name])
    fixed = Firmware()
    ref = FloatFirmware()
    hal = ReplayHal(run.samples, run.commands)
    n = len(run.samples)
    worst = {"psi": 0.0, "theta_ref": 0.0, "e": 0.0, "offset": 0.0, "u": 0.0, "theta": 0.0, "theta_dot": 0.0}
    off_by_one = 0
    beyond_one = 0
    max_diff = 0
    for i in range(n):
        rec = fixed.tick(hal)
        pl, pr = ref.step(run.samples[i], run.commands[i])
        d = max(abs(rec.actuator.pwm_l - pl), abs(rec.actuator.pwm_r - pr))
        max_diff = max(max_diff, d)
        off_by_one += d >= 1
        beyond_one += d > 1
        assert rec.actuator.mode == ref.mode, f"{name}: modes differ at tick {i}"
        st = rec.state
        c = ref.core
        worst["psi"] = max(worst["psi"], abs(st.psi_q24 / 2**24 - c.psi))
        worst["theta_ref"] = max(worst["theta_ref"], abs(st.theta_ref_q32 / 2**32 - c.theta_ref))
        worst["e"] = max(worst["e"], abs(st.e_q32 / 2**32 - c.e))
        worst["offset"] = max(worst["offset"], abs(st.gyro_offset_q20 / 2**20 - ref.offset))
        if rec.actuator.mode == 1:
            worst["u"] = max(worst["u"], abs(st.u_q16 / 2**16 - c.u))
            worst["theta"] = max(worst["theta"], abs(st.theta_q16 / 2**16 - c.theta))
            worst["theta_dot"] = max(worst["theta_dot"], abs(st.theta_dot_q16 / 2**16 - c.theta_dot))
    return n, max_diff, off_by_one, beyond_one, worst, run


@pytest.mark.parametrize("name", sorted(SEQUENCES))
def test_fixed_matches_float_reference(name):
    n, max_diff, differing, beyond_one, worst, run = _compare(name)
    assert run.modes.count(1) > n // 2, "the sequence must be mostly balancing"
    assert max_diff <= 2, f"{name}: PWM differs by {max_diff} counts"
    assert beyond_one <= n // 1000, f"{name}: PWM differs by more than 1 count on {beyond_one} of {n} steps (> 0.1 %)"
    assert differing <= ONE_COUNT_FRACTION * n, f"{name}: PWM differs by 1 count on {differing} of {n} steps"
    assert worst["psi"] <= PSI_BOUND_RAD, worst
    assert worst["theta_ref"] <= THETA_REF_BOUND_RAD, worst
    assert worst["e"] <= E_BOUND_RAD_S, worst
    assert worst["offset"] <= OFFSET_BOUND_COUNTS, worst
    assert worst["u"] <= U_BOUND_PCT, worst
    assert worst["theta"] <= THETA_BOUND_RAD, worst
    assert worst["theta_dot"] <= THETA_DOT_BOUND_RAD_S, worst


def test_sequences_exercise_what_they_claim():
    """The driving, turning, low-battery and push sequences really saturate or move, not just stand still."""
    run, _, plant = closed_loop(**SEQUENCES["driving"])
    assert abs(plant.truth().x_m) > 0.2
    run, _, plant = closed_loop(**SEQUENCES["turning"])
    assert abs(plant.truth().phi_rad) > 1.0
    run, _, _ = closed_loop(**SEQUENCES["pushes"])
    assert max(abs(p) for p in run.truth_psi) > 0.1
    run, _, _ = closed_loop(**SEQUENCES["low_battery"])
    assert min(s.battery_mv for s in run.samples) < 6900


def test_fixed_matches_float_with_alternative_gains():
    """Loaded gains (e.g. from `nxtway gains`) go through the same conversion and still match the reference."""
    cfg = FirmwareConfig(k_f=(-1.2, -40.0, -1.5, -3.3), k_i=-0.6)
    run, _, _ = closed_loop(3000, seed=27, config=cfg, commands=schedule((2.0, 40, 10)))
    fixed, ref = Firmware(cfg), FloatFirmware(cfg)
    hal = ReplayHal(run.samples, run.commands)
    diffs = []
    for i in range(len(run.samples)):
        rec = fixed.tick(hal)
        pl, pr = ref.step(run.samples[i], run.commands[i])
        diffs.append(max(abs(rec.actuator.pwm_l - pl), abs(rec.actuator.pwm_r - pr)))
    assert max(diffs) <= 2 and sum(d > 1 for d in diffs) <= len(diffs) // 1000
    assert sum(d >= 1 for d in diffs) <= ONE_COUNT_FRACTION * len(diffs)
