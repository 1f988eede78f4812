"""Drift compensation as a SIL test through the real runner (sim.sil): minutes of a drifting gyro, logged to MCAP."""

from __future__ import annotations

import math
from pathlib import Path

from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from sim.scenario import default_scenario, parse_scenario
from sim.sil import SilHal, run_scenario
from sim.world import CommandSchedule, World

# Documented bounds (docs/firmware.md, "Drift compensation"): pitch estimate minus true pitch in the default scenario.
DRIVE_MAX_ERR_DEG = 1.0
DRIVE_TAIL_MEAN_DEG = 0.5
LONG_TAIL_MEAN_DEG = 0.15

DRIFT = """
name = "fw-drift-{tag}"
duration_s = 240.0
seed = 61

[gyro]
offset_counts = 612.0
drift_counts_per_s = -0.06

[firmware]
{firmware}

[criteria]
upright = true
max_abs_psi_deg = 5.0
distance_m = [-0.3, 0.3]
"""


def _run(tmp_path: Path, tag: str, firmware: str):
    scenario = parse_scenario(DRIFT.format(tag=tag, firmware=firmware), f"{tag}.toml")
    return run_scenario(scenario, tmp_path / f"{tag}.mcap")


def test_drift_tracking_keeps_it_up_for_four_minutes(tmp_path):
    """14 counts of downward drift over 4 minutes: upright, within 5 deg and 0.3 m, calibration converged, no saturation."""
    r = _run(tmp_path, "on", "")
    assert r.passed, r.criteria
    assert not r.summary["fell"]
    assert r.calibration["converged"] and r.calibration["windows_completed"] == 1
    assert abs(r.calibration["tracked_offset_counts"] - (612.0 - 0.06 * 240.0)) < 1.0
    assert abs(r.calibration["tracked_drift_ucounts_per_s"] - (-60_000)) < 6_000  # the learned drift rate, within 10 %
    assert r.firmware_saturations == {}
    assert Path(r.log).stat().st_size > 0


def test_same_run_without_tracking_falls(tmp_path):
    """The same scenario with the tracking off: the pitch estimate runs away and the robot goes down."""
    r = _run(tmp_path, "off", "drift_tau_s = 0.0\ndrift_psi_tau_s = 0.0")
    assert not r.passed
    assert r.summary["fell"]


def _pitch_error(duration_s: float, config: FirmwareConfig | None = None) -> tuple[float, float]:
    """The built-in default scenario (drive, turn, stop; drifting gyro) through World + SilHal + Firmware:
    max |estimated - true pitch| after release and its mean over the last 5 s, in degrees."""
    scenario = default_scenario().with_run_overrides(duration_s=duration_s)
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    firmware = Firmware(config or scenario.firmware)
    worst = tail_sum = 0.0
    tail_n = 0
    tail_start = scenario.ticks - 1250
    released = False
    for tick in range(scenario.ticks):
        truth = world.truth()
        rec = firmware.tick(hal)
        assert not truth.fallen
        if truth.held:
            assert not released, "held again after release"
            continue
        released = True
        err = rec.state.psi_q24 / 2**24 - truth.psi_rad
        worst = max(worst, abs(err))
        if tick >= tail_start:
            tail_sum += err
            tail_n += 1
    assert released and tail_n == 1250
    return math.degrees(worst), math.degrees(tail_sum / tail_n)


def test_pitch_estimate_follows_the_truth_while_driving():
    """Drive forward, turn, stop (default scenario): the pitch estimate stays within 1 deg of the truth all along after
    release, and its mean error over the last 5 s is below 0.5 deg (measured 0.38 and +0.33; firmware 1.0.0: 3.21 and +1.61)."""
    worst_deg, tail_deg = _pitch_error(20.0)
    assert worst_deg <= DRIVE_MAX_ERR_DEG, worst_deg
    assert abs(tail_deg) <= DRIVE_TAIL_MEAN_DEG, tail_deg


def test_no_pitch_estimate_bias_after_two_minutes():
    """The same scenario run for 120 s: the estimate has no lasting bias (measured +0.01 deg over the last 5 s;
    firmware 1.0.0: +0.45 deg, the D T^2 bias of its second-order tracker plus what was left of the driving error)."""
    worst_deg, tail_deg = _pitch_error(120.0)
    assert worst_deg <= DRIVE_MAX_ERR_DEG, worst_deg
    assert abs(tail_deg) <= LONG_TAIL_MEAN_DEG, tail_deg


def test_clipping_the_raw_rate_biases_the_estimate_while_driving():
    """The counter-experiment: the rate term clipped without its low-pass (as in firmware 1.0.0) rectifies the chatter
    of driving into an offset error, and the estimate leaves the 1 deg bound."""
    scenario = default_scenario()
    config = scenario.firmware.with_overrides({"drift_rate_filter_s": 0.0})
    worst_deg, _ = _pitch_error(20.0, config)
    assert worst_deg > 2.0, worst_deg


def test_holding_the_tracker_while_accelerating_halves_the_error():
    """The hold while the speed reference is still far from the command (drift_hold_rdot_rad_s) is what keeps the
    accelerating and braking leans out of the offset: without it the default scenario's error is about twice as large."""
    scenario = default_scenario()
    worst_on, _ = _pitch_error(20.0)
    worst_off, _ = _pitch_error(20.0, scenario.firmware.with_overrides({"drift_hold_rdot_rad_s": 0.0}))
    assert worst_on <= 0.6 * worst_off, (worst_on, worst_off)
