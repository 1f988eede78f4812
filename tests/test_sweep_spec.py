"""The sweep file: grid and random axes, members reproducible whatever the chunking, strict validation (issue 13)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from core.errors import ConfigError
from firmware_py.config import FirmwareConfig
from plant.battery import BatteryConfig
from plant.params import RobotParams
from sim import tomlw
from sweep.members import base_scenario, build_member, check_axes, members
from sweep.spec import load_sweep, parse_sweep

ROOT = Path(__file__).resolve().parents[1]
PUSH = str(ROOT / "scenarios" / "push_recover.toml")


def sweep(text: str, tmp_path: Path, **kwargs):
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    return parse_sweep(text, str(path), **kwargs)


MIXED = f"""
base = "{PUSH}"
members = 3
seed = 9
[[vary]]
key = "battery.initial_mv"
values = [6500, 7000, 8000]
[[vary]]
key = "robot.M"
values = [0.6, 0.9]
[[vary]]
key = "disturbances.0.force_n"
uniform = [1.0, 6.0]
[[vary]]
key = "gyro.noise_counts"
normal = [1.0, 5.0]
clip = [0.1, 2.0]
[[vary]]
key = "firmware.k_f"
scale = {{ uniform = [0.7, 1.3] }}
[[vary]]
key = "seed"
per_member = true
"""


def test_grid_times_draws_in_documented_order(tmp_path):
    spec = sweep(MIXED, tmp_path)
    assert (spec.grid_points, spec.members_per_point, spec.members) == (6, 3, 18)
    grid = [(build_member(spec, k).choices["battery.initial_mv"], build_member(spec, k).choices["robot.M"]) for k in range(18)]
    points = [(b, m) for b in (6500, 7000, 8000) for m in (0.6, 0.9)]
    assert grid == [p for p in points for _ in range(3)]  # member k at grid point k // members, the last grid axis fastest


def test_draws_are_per_member_whatever_the_chunking(tmp_path):
    spec = sweep(MIXED, tmp_path)
    whole = [m.text for m in members(spec, 0, spec.members)]
    chunked = [m.text for start in range(0, spec.members, 4) for m in members(spec, start, start + 4)]
    backwards = [build_member(spec, k).text for k in reversed(range(spec.members))][::-1]
    assert whole == chunked == backwards
    assert len(set(whole)) == spec.members
    again = sweep(MIXED, tmp_path)
    assert [m.text for m in members(again, 0, again.members)] == whole
    other_seed = sweep(MIXED.replace("seed = 9", "seed = 10"), tmp_path)
    assert build_member(other_seed, 0).choices["disturbances.0.force_n"] != build_member(spec, 0).choices["disturbances.0.force_n"]


def test_draws_land_in_their_ranges_and_scale_is_elementwise(tmp_path):
    spec = sweep(MIXED, tmp_path)
    k_f = FirmwareConfig().to_dict()["k_f"]
    seeds = set()
    for m in members(spec, 0, spec.members):
        c = m.choices
        assert 1.0 <= c["disturbances.0.force_n"] <= 6.0
        assert 0.1 <= c["gyro.noise_counts"] <= 2.0
        assert 0.7 <= c["scale(firmware.k_f)"] <= 1.3
        scenario = m.scenario()
        assert scenario.firmware.k_f == tuple(x * c["scale(firmware.k_f)"] for x in k_f)
        assert scenario.disturbances[0].force_n == c["disturbances.0.force_n"]  # the float survives the TOML text exactly
        assert scenario.seed == c["seed"] == m.seed
        seeds.add(scenario.seed)
    assert len(seeds) == spec.members


def test_set_inline_base_and_overrides(tmp_path):
    text = """
members = 2
[base]
duration_s = 1.0
[base.battery]
initial_mv = 7500
[set]
robot.M = 0.8
[[vary]]
key = "battery.initial_mv"
scale = { values = [0.9, 1.1] }
[[vary]]
key = "seed"
per_member = true
"""
    spec = sweep(text, tmp_path, members=3, settings=[("duration_s", 0.5)])
    assert spec.members == 6
    s = build_member(spec, 5).scenario()
    assert s.robot == RobotParams.from_mapping({"M": 0.8}) and s.duration_s == 0.5
    assert s.battery == BatteryConfig(initial_mv=pytest.approx(7500 * 1.1))
    assert s.name == "s-000005"


def test_member_text_is_a_scenario_file(tmp_path):
    spec = sweep(MIXED, tmp_path)
    m = build_member(spec, 7)
    path = tmp_path / "m.toml"
    path.write_text(m.text)
    from sim.scenario import load_scenario
    a, b = load_scenario(path), m.scenario()
    assert (a.firmware, a.gyro, a.robot, a.battery, a.disturbances, a.seed) == (b.firmware, b.gyro, b.robot, b.battery, b.disturbances, b.seed)


@pytest.mark.parametrize("path", sorted(str(p) for p in (ROOT / "sweeps").glob("*.toml")) + ["mixed"])
def test_a_member_made_from_its_tables_is_the_member_parsed_from_its_file(path, tmp_path):
    """The vector engine's batch takes each member's scenario from its tables (no TOML text written and parsed): it must
    be, field for field, the scenario that `nxtway sil` reads from the member's file, but the text."""
    import dataclasses

    spec = sweep(MIXED, tmp_path) if path == "mixed" else load_sweep(path)
    base = base_scenario(spec)  # members that vary seeds, config values and items' values are made from the typed base
    assert base is not None, path
    for index in sorted({0, 1, spec.members // 2, spec.members - 1}):
        m = build_member(spec, index, base)
        fast = m.scenario(with_text=False)  # first: the file (m.text) is written after, from the same tables
        parsed = m.scenario()
        assert fast.toml_text == "" and parsed.toml_text == m.text == build_member(spec, index).text  # tables not changed
        assert dataclasses.replace(fast, toml_text=m.text) == parsed, (path, index)
        assert fast == next(members(spec, index, index + 1)).scenario(with_text=False)  # as a chunk makes it


def test_members_of_seeds_and_config_tables_share_the_typed_base_and_still_differ():
    """A sweep of seeds and a battery value: each member made from the typed base is its own (seed, battery, name, source),
    shares the configs it does not vary (the very objects), and the base is not changed by them."""
    spec = parse_sweep(f'base = "{PUSH}"\nmembers = 2\nseed = 3\n[[vary]]\nkey = "battery.initial_mv"\nvalues = [6500, 8000]\n'
                       '[[vary]]\nkey = "seed"\nper_member = true', "s.toml")
    chunk = list(members(spec, 0, spec.members))
    template = chunk[0].base
    assert template is not None and all(m.base is template for m in chunk)
    made = [m.scenario(with_text=False) for m in chunk]
    assert all(s.robot is template.robot and s.firmware is template.firmware and s.gyro is template.gyro for s in made)
    parsed = [build_member(spec, i).scenario() for i in range(spec.members)]
    assert [s.seed for s in made] == [s.seed for s in parsed] and len({s.seed for s in made}) == 4
    assert [s.battery for s in made] == [BatteryConfig(initial_mv=6500.0)] * 2 + [BatteryConfig(initial_mv=8000.0)] * 2
    assert [(s.name, s.source) for s in made] == [(s.name, s.source) for s in parsed]
    assert template.battery == BatteryConfig() and template.seed == 14 and template.name == "s-000000"  # the base's (PUSH's seed), unchanged


@pytest.mark.parametrize("key, bad", [("robot.M", "-2.5"), ("seed", "-1"), ("disturbances.0.t_s", "-1.0")])
def test_a_bad_value_is_named_the_same_whether_the_member_is_parsed_or_made(key, bad):
    spec = parse_sweep(f'base = "{PUSH}"\n[[vary]]\nkey = "{key}"\nvalues = [1, {bad}]', "s.toml")
    errors = []
    for make in (lambda: build_member(spec, 1).scenario(), lambda: build_member(spec, 1).scenario(with_text=False),
                 lambda: next(members(spec, 1, 2)).scenario(with_text=False)):
        with pytest.raises(ConfigError) as err:
            make()
        errors.append(str(err.value))
    assert errors[0] == errors[1] == errors[2] and "member 1" in errors[0] and f"{key} = {bad}" in errors[0], errors


@pytest.mark.parametrize("value", [0.1, 1e-05, 1.0000000000000002, 7e22, -0.0, 123456789.123456789, 5e-324])
def test_toml_writer_round_trips_floats_and_strings(value):
    data = {"x": value, "s": 'a "q" \\ \n \x7f é', "t": {"l": [1, 2.5, True]}, "a": [{"k": value}, {"k": 1}]}
    back = tomllib.loads(tomlw.dumps(data, "header\nline 2"))
    assert back == data and math.copysign(1.0, back["x"]) == math.copysign(1.0, value)


@pytest.mark.parametrize("change, message", [
    ('base = "missing.toml"', "key 'base': no such scenario file"),
    ('members = 0', "key 'members': expected an integer from 1"),
    ('colour = 1', "unknown key(s): colour"),
    ('[[vary]]\nkey = "robot.M"\nvalues = [1.0]\nuniform = [0, 1]',
     "expected exactly one of values, uniform, normal, scale, per_member, got values, uniform"),
    ('members = 2\n[[vary]]\nkey = "robot.M"\nuniform = [2, 1]', "key 'uniform': expected a range [low, high]"),
    ('members = 2\n[[vary]]\nkey = "robot.M"\nnormal = [1, -1]', "key 'normal': expected [mean, std] with std >= 0"),
    ('[[vary]]\nkey = "robot.M"\nvalues = []', "key 'values': expected a non-empty array"),
    ('[[vary]]\nkey = "robot.M"\nvalues = [1.0]\nclip = [0, 1]', "key 'clip' goes with uniform or normal"),
    ('members = 2\n[[vary]]\nkey = "robot.M"\nuniform = [0.5, 1]\nstep = 1', "unknown key(s): step"),
    ('members = 2\n[[vary]]\nkey = "disturbances.3.force_n"\nscale = { uniform = [0.5, 1] }', "disturbances has 1 item(s), no item 3"),
    ('members = 2\n[[vary]]\nkey = "robot.nope"\nscale = { uniform = [0.5, 1] }', "no value at 'robot.nope'"),
    ('[[vary]]\nkey = "name"\nvalues = ["x"]', "cannot be varied"),
    ('members = 2\n[[vary]]\nkey = "gyro.noise_counts"\nper_member = true', 'per_member draws the scenario seed: it needs key = "seed"'),
    ('members = 2\n[[vary]]\nkey = "seed"\nuniform = [0, 5]', "the seed is an integer"),
    ('[[vary]]\nkey = "robot.M"\nvalues = [0.7]\n[[vary]]\nkey = "robot.M"\nvalues = [0.8]', "is already varied by [[vary]] #1"),
    ('[[vary]]\nkey = "robot.M"\nvalues = ["heavy"]', "robot.M = \"heavy\""),
])
def test_bad_sweep_files_name_file_and_key(tmp_path, change, message):
    text = change if change.startswith("base") else f'base = "{PUSH}"\n' + change
    with pytest.raises(ConfigError) as err:
        check_axes(sweep(text, tmp_path))
    assert message in str(err.value) and str(tmp_path / "s.toml") in str(err.value)


def test_members_rules(tmp_path):
    with pytest.raises(ConfigError, match="missing key 'members'"):
        sweep(f'base = "{PUSH}"\n[[vary]]\nkey = "robot.M"\nuniform = [0.5, 1.0]', tmp_path)
    with pytest.raises(ConfigError, match="would repeat identical runs"):
        sweep(f'base = "{PUSH}"\nmembers = 3\n[[vary]]\nkey = "robot.M"\nvalues = [0.5, 1.0]', tmp_path)


def test_a_bad_varied_value_names_the_member_key_and_value(tmp_path):
    spec = sweep(f'base = "{PUSH}"\n[[vary]]\nkey = "robot.M"\nvalues = [0.7, -2.5]', tmp_path)
    with pytest.raises(ConfigError) as err:
        check_axes(spec)
    text = str(err.value)
    assert "member 1" in text and "robot.M = -2.5" in text and "M: expected a value in" in text


def test_cli_bad_sweep_exits_2_with_one_line(tmp_path, capsys):
    from nxtway.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(f'base = "{PUSH}"\n[[vary]]\nkey = "robot.M"\nvalues = [0.7, -2.5]\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("nxtway sweep: error: ") and "member 1" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_a_sweep_that_varies_more_than_values_makes_its_members_from_their_tables():
    """The typed base serves members that vary seeds, config values and values of the base's items; one that varies the
    run's length (or an item the base does not have) is made from its own tables, the same scenario either way."""
    spec = parse_sweep(f'base = "{PUSH}"\n[[vary]]\nkey = "duration_s"\nvalues = [6.0, 8.0]\n', "s.toml")
    assert base_scenario(spec) is None
    assert [m.scenario(with_text=False).duration_s for m in members(spec, 0, 2)] == [6.0, 8.0]
    spec = parse_sweep(f'base = "{PUSH}"\nmembers = 3\n[[vary]]\nkey = "disturbances.0.t_s"\nuniform = [0.5, 1.5]\n', "s.toml")
    made = [m.scenario(with_text=False) for m in members(spec, 0, 3)]
    parsed = [build_member(spec, i).scenario() for i in range(3)]
    assert base_scenario(spec) is not None and [s.disturbances for s in made] == [s.disturbances for s in parsed]
    assert all(s.robot is made[0].robot and s.commands is made[0].commands for s in made)  # what is not varied, shared
