"""The firmware's defaults are nxtOSEK's published NXT parameters (balancer_param.c), the turn gain included,
and the spin scenario still makes one turn with them."""

from __future__ import annotations

import re
from pathlib import Path

from firmware_py.balancer import Balancer
from firmware_py.config import FIRMWARE_VERSION, FirmwareConfig
from firmware_py.gains import FixedGains
from firmware_py.reference_float import FloatBalancer
from sim.scenario import load_scenario
from sim.sil import run_scenario

ROOT = Path(__file__).resolve().parents[1]

# nxtOSEK's balancer_param.c for the NXT (model version 1.893), as shared/reference/nxtway-gs-facts.md section 1 lists it
BALANCER_PARAM_C = {
    "a_d": 0.8,
    "a_r": 0.996,
    "k_f": (-0.870303, -31.9978, -1.1566, -2.78873),
    "k_i": -0.44721,
    "k_phidot": 25.0,
    "k_thetadot": 7.5,
    "battery_gain": 0.001089,
    "battery_offset": 0.625,
}


def test_every_balancer_default_is_the_published_nxt_value():
    c = FirmwareConfig()
    assert {k: getattr(c, k) for k in BALANCER_PARAM_C} == BALANCER_PARAM_C
    assert c.deg2rad == 0.01745329238  # the original's DEG2RAD


def test_the_turn_term_at_turn_40_is_10_counts_not_25():
    """Open loop, everything else at rest: the turn term alone, u +- cmd_turn/100 x K_PHIDOT, truncated."""
    at_rest = (600, 600, 0, 0, 8000)  # gyro = offset, encoders 0, 8 V
    assert Balancer().control(0, 40, *at_rest) == (10, -10)
    assert FloatBalancer().control(0, 40, *at_rest) == (10, -10)
    ev3 = FirmwareConfig(k_phidot=62.5)
    assert Balancer(ev3).control(0, 40, *at_rest) == (25, -25)  # the old default: 15 counts more a wheel
    assert Balancer().control(0, 100, *at_rest) == (25, -25)  # full turn now gives what turn 40 gave
    assert FixedGains.from_config(FirmwareConfig()).turn_per_cmd_q16 == 16384  # 0.25 % per turn % in Q16


def test_the_version_changed_with_the_default_in_both_twins():
    header = (ROOT / "firmware_c/include/nxf_firmware.h").read_text()
    assert re.search(r'#define NXF_VERSION "([^"]+)"', header).group(1) == FIRMWARE_VERSION == "1.4.0"


def test_spin_360_turns_one_full_turn_with_the_published_gain(tmp_path):
    scenario = load_scenario(ROOT / "scenarios/spin_360.toml")
    assert scenario.criteria.heading_deg == (-400.0, -320.0)
    result = run_scenario(scenario, tmp_path / "spin.mcap")
    assert result.passed, result.criteria
    assert -365.0 <= result.summary["heading_deg"] <= -355.0  # -360.4 deg measured
