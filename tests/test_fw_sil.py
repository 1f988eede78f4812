"""Drift compensation as a SIL test through the real runner (nxtway.sil): minutes of a drifting gyro, logged to MCAP."""

from __future__ import annotations

from pathlib import Path

from nxtway.scenario import parse_scenario
from nxtway.sil import run_scenario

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
    assert r.firmware_saturations == {}
    assert Path(r.log).stat().st_size > 0


def test_same_run_without_tracking_falls(tmp_path):
    """The same scenario with the tracking off: the pitch estimate runs away and the robot goes down."""
    r = _run(tmp_path, "off", "drift_tau_s = 0.0\ndrift_psi_tau_s = 0.0")
    assert not r.passed
    assert r.summary["fell"]
