"""Scenario files: valid ones parse, bad ones are rejected naming the file, the key and what was expected."""

from __future__ import annotations

import pytest

from core.errors import ConfigError
from plant.params import RobotParams
from plant.sensors import GyroConfig
from sim.scenario import default_scenario, load_scenario, parse_scenario

GOOD = """
name = "t"
duration_s = 5.0
seed = 3
[gyro]
offset_counts = 610.0
[[commands]]
t_s = 1.0
forward = 20
[[commands]]
t_s = 2.0
turn = -30
[[disturbances]]
kind = "push"
t_s = 2.5
duration_s = 0.1
force_n = 3.0
[[faults]]
kind = "battery_dip"
t_s = 3.0
duration_s = 0.5
dip_mv = 800
[criteria]
distance_m = [0.0, 1.0]
"""


def test_good_scenario_parses():
    s = parse_scenario(GOOD, "good.toml")
    assert s.name == "t" and s.seed == 3 and s.ticks == 1250
    assert [(c.t_s, c.forward, c.turn) for c in s.commands] == [(1.0, 20, 0), (2.0, 0, -30)]
    assert s.disturbances[0].force_n == 3.0
    assert s.faults[0].value == 800.0
    assert s.criteria.distance_m == (0.0, 1.0)
    assert s.gyro == GyroConfig(offset_counts=610.0)


def test_default_scenario_is_valid():
    s = default_scenario()
    assert s.duration_s > 10 and s.commands


@pytest.mark.parametrize(
    "text, fragments",
    [
        ("duration_s = 5\nspeed = 3", ["bad.toml", "unknown key", "speed"]),
        ("duration_s = 'long'", ["bad.toml", "duration_s", "a number"]),
        ("duration_s = -1", ["duration_s", ">= 0.004"]),
        ("duration_s = 0.001", ["duration_s", ">= 0.004"]),
        ("duration_s = 1e6", ["duration_s", "<= 86400"]),
        ("duration_s = 5\n[firmware]\nbattery_cutoff_mv = 4000", ["bad.toml: [firmware]", "battery_cutoff_mv", "above battery_floor_mv"]),
        ("seed = 1", ["missing key 'duration_s'"]),
        ("duration_s = 5\n[[commands]]\nt_s = 1\nforward = 200", ["[[commands]] #1", "forward", "from -100 to 100"]),
        ("duration_s = 5\n[[commands]]\nt_s = 2\n[[commands]]\nt_s = 1", ["must not decrease"]),
        ("duration_s = 5\n[[commands]]\nt_s = 9", ["after the end of the run"]),
        ("duration_s = 5\n[[disturbances]]\nkind = 'earthquake'\nt_s = 1", ["[[disturbances]] #1", "kind", "push, slope"]),
        ("duration_s = 5\n[[disturbances]]\nkind = 'push'\nt_s = 1\nduration_s = 0.1", ["needs 'force_n'"]),
        ("duration_s = 5\n[[faults]]\nkind = 'gyro_stuck'\nt_s = 1\nduration_s = 1\ncounts = 2000", ["counts", "from 0 to 1023"]),
        ("duration_s = 5\n[[faults]]\nkind = 'gyro_fault'\nt_s = 1", ["[[faults]] #1", "missing key 'duration_s'"]),
        ("duration_s = 5\n[[faults]]\nkind = 'encoder_fault'\nt_s = 1\nduration_s = 0", ["duration_s", "> 0.0"]),
        ("duration_s = 5\n[[faults]]\nkind = 'battery_low'\nt_s = 1\nduration_s = 1\ndip_mv = 100", ["[[faults]] #1", "unknown key", "dip_mv"]),
        ("duration_s = 5\n[[faults]]\nkind = 'motors_disabled'\nt_s = 6\nduration_s = 1", ["[[faults]] #1", "after the end of the run"]),
        ("duration_s = 5\n[[faults]]\nkind = 'motors_off'\nt_s = 1\nduration_s = 1",
         ["kind", "gyro_fault, encoder_fault, battery_low, motors_disabled"]),
        ("duration_s = 5\n[criteria]\ndistance_m = [2, 1]", ["distance_m", "low <= high"]),
        ("duration_s = 5\n[criteria]\nupright = 1", ["upright", "true or false"]),
        ("duration_s = 5\n[robot]\nM = -1", ["bad.toml: [robot]", "M"]),
        ("duration_s = 5\n[robot]\nmass_of_moon = 1", ["bad.toml: [robot]", "mass_of_moon"]),
        ("duration_s = 5\n[gyro]\nbogus = 1", ["bad.toml: [gyro]", "bogus"]),
        ("duration_s = 5\n[battery]\ninitial_mv = 'full'", ["bad.toml: [battery]", "initial_mv"]),
        ("duration_s = 5\n[firmware]\nk_x = 1", ["bad.toml: [firmware]", "k_x"]),
        ("duration_s = 5\nrobot = 3", ["robot", "expected a table"]),
        ("duration_s = = 5", ["bad.toml", "not valid TOML"]),
    ],
)
def test_bad_scenarios_are_rejected_with_a_message_naming_the_key(text, fragments):
    with pytest.raises(ConfigError) as err:
        parse_scenario(text, "bad.toml")
    for fragment in fragments:
        assert fragment in str(err.value), (fragment, str(err.value))


def test_status_faults_parse_with_their_time_and_duration_only():
    s = parse_scenario("duration_s = 5\n" + "".join(
        f"[[faults]]\nkind = '{k}'\nt_s = {i}\nduration_s = 0.5\n"
        for i, k in enumerate(("gyro_fault", "encoder_fault", "battery_low", "motors_disabled"))
    ), "s.toml")
    assert [(f.kind, f.t_s, f.duration_s, f.value) for f in s.faults] == [
        ("gyro_fault", 0.0, 0.5, 0.0), ("encoder_fault", 1.0, 0.5, 0.0), ("battery_low", 2.0, 0.5, 0.0), ("motors_disabled", 3.0, 0.5, 0.0)]


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_run_overrides():
    s = parse_scenario(GOOD, "good.toml").with_run_overrides(duration_s=2.0, seed=9)
    assert s.duration_s == 2.0 and s.seed == 9 and s.ticks == 500
    for bad in (0.0, 0.001, 1e9, float("nan")):
        with pytest.raises(ConfigError, match="--duration"):
            s.with_run_overrides(duration_s=bad)
    with pytest.raises(ConfigError, match="--seed: expected an integer from 0"):
        s.with_run_overrides(seed=-1)


def test_the_documented_example_scenario_parses_with_every_key_it_shows():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    s = parse_scenario(doc.split("```toml")[1].split("```")[0], "docs/scenarios.md")
    assert s.robot == RobotParams.from_mapping({"M": 0.9, "L": 0.09}) and s.gyro.counts_per_dps == 1.0
    assert s.stand_up_after_s == 3.0 and [d.kind for d in s.disturbances] == ["push", "slope"]
    assert s.criteria.heading_deg == (-400.0, -320.0) and s.criteria.ends_balancing is True


def test_a_hand_written_push_of_zero_is_refused_saying_why_and_what_a_sweep_does():
    with pytest.raises(ConfigError, match=r"#1: a push needs 'force_n' or 'pitch_torque_nm' \(non-zero\): a push of zero does nothing.*"
                                          r"in a sweep, a push varied to zero is a member without it"):
        parse_scenario("duration_s = 1.0\n[[disturbances]]\nkind = 'push'\nt_s = 0.5\nduration_s = 0.1\nforce_n = 0.0\n", "zero.toml")
