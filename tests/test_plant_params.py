"""Robot parameters: the seed's defaults, derived values, overrides and clear errors for bad tables."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from core.errors import ConfigError
from plant.params import RobotParams, load_params_toml, parameter_ranges


def test_defaults_are_the_seed_table_with_derived_values():
    p = RobotParams()
    assert (p.g, p.m, p.R, p.M, p.W, p.D, p.H) == (9.81, 0.03, 0.04, 0.6, 0.14, 0.04, 0.144)
    assert (p.Jm, p.Rm, p.Kb, p.Kt, p.n, p.fm, p.fw) == (1e-5, 6.69, 0.468, 0.317, 1.0, 0.0022, 0.0)
    assert p.Jw == pytest.approx(0.03 * 0.04**2 / 2, rel=1e-15)
    assert p.L == pytest.approx(0.072, rel=1e-15)
    assert p.Jpsi == pytest.approx(0.6 * 0.072**2 / 3, rel=1e-15)
    assert p.Jphi == pytest.approx(0.6 * (0.14**2 + 0.04**2) / 12, rel=1e-15)
    assert p.alpha == pytest.approx(0.317 / 6.69, rel=1e-15)
    assert p.beta == pytest.approx(0.317 * 0.468 / 6.69 + 0.0022, rel=1e-15)


def test_derived_values_follow_base_changes_unless_set_explicitly():
    heavier = RobotParams.from_mapping({"M": 0.9, "H": 0.2})
    assert heavier.L == pytest.approx(0.1)
    assert heavier.Jpsi == pytest.approx(0.9 * 0.1**2 / 3)
    payload = RobotParams.from_mapping({"M": 0.8, "L": 0.1})
    assert payload.L == 0.1 and payload.H == 0.144
    assert payload.Jpsi == pytest.approx(0.8 * 0.1**2 / 3)
    again = payload.with_changes(M=1.0)
    assert again.L == 0.1
    assert again.Jpsi == pytest.approx(1.0 * 0.1**2 / 3)
    assert RobotParams().with_changes(m=0.06).Jw == pytest.approx(0.06 * 0.04**2 / 2)


def test_to_dict_round_trips_through_from_mapping():
    p = RobotParams.from_mapping({"M": 0.75, "L": 0.09, "fw": 0.01})
    d = p.to_dict()
    assert set(d) == {"g", "m", "R", "M", "W", "D", "H", "Jm", "Rm", "Kb", "Kt", "n", "fm", "fw", "Jw", "L", "Jpsi", "Jphi"}
    assert all(isinstance(v, float) for v in d.values())
    assert RobotParams.from_mapping(d) == p


@pytest.mark.parametrize(
    ("table", "words"),
    [
        ({"Mass": 1.0}, ["'Mass'", "unknown"]),
        ({"M": "heavy"}, ["M", "expected a number", "'heavy'"]),
        ({"M": True}, ["M", "expected a number"]),
        ({"M": 0}, ["M", "0.001..100 kg", "got 0"]),
        ({"m": -0.01}, ["m", "0.001..100 kg", "got -0.01"]),
        ({"R": math.nan}, ["R", "finite"]),
        ({"fw": -0.1}, ["fw", "0..1 N m s/rad", "got -0.1"]),
        ({"L": 0.0}, ["L", "0.0001..10 m"]),
        ({"Kt": 0}, ["Kt", "0.001..10 N m/A", "got 0"]),
        ({"Kb": 0.0}, ["Kb", "0.001..10 V s/rad", "got 0.0"]),
        ({"Kt": 1e9}, ["Kt", "0.001..10 N m/A", "got 1000000000.0"]),
        ({"Rm": 1e-9}, ["Rm", "0.01..1000 ohm", "got 1e-09"]),
        ({"g": 1e6}, ["g", "0.1..100 m/s^2", "got 1000000.0"]),
        ({"M": 1e300}, ["M", "0.001..100 kg", "got 1e+300"]),
        ({"R": 1e-300}, ["R", "0.001..10 m", "got 1e-300"]),
        ({"fm": 1e9}, ["fm", "0..1 N m s/rad"]),
        ({"n": 0.001}, ["n", "0.01..1000"]),
        ({"Jm": 2.0}, ["Jm", "0..1 kg m^2"]),
        ({"Jpsi": 1e5}, ["Jpsi", "1e-11..10000 kg m^2"]),
        ({"M": math.inf}, ["M", "finite"]),
        ({"M": 10**400}, ["M", "finite", "401 digits"]),
    ],
)
def test_bad_values_name_the_source_and_key(table, words):
    with pytest.raises(ConfigError) as info:
        RobotParams.from_mapping(table, source="robot.toml [robot]")
    text = str(info.value)
    assert text.startswith("robot.toml [robot]: ")
    for word in words:
        assert word in text
    assert "\n" not in text


def test_load_params_toml_robot_table_and_flat(tmp_path):
    nested = tmp_path / "nested.toml"
    nested.write_text("[robot]\nM = 0.8\nL = 0.1\n\n[other]\nx = 1\n")
    p = load_params_toml(nested)
    assert (p.M, p.L) == (0.8, 0.1)
    flat = tmp_path / "flat.toml"
    flat.write_text("fw = 0.002\nKb = 0.5\n")
    q = load_params_toml(flat)
    assert (q.fw, q.Kb, q.M) == (0.002, 0.5, 0.6)


def test_load_params_toml_errors_name_the_file_and_key(tmp_path):
    bad_syntax = tmp_path / "syntax.toml"
    bad_syntax.write_text("[robot\nM = 1\n")
    with pytest.raises(ConfigError, match=r"syntax\.toml: invalid TOML"):
        load_params_toml(bad_syntax)
    with pytest.raises(ConfigError, match=r"missing\.toml: no such file"):
        load_params_toml(tmp_path / "missing.toml")
    bad_key = tmp_path / "key.toml"
    bad_key.write_text("[robot]\nM = -1\n")
    with pytest.raises(ConfigError, match=r"key\.toml \[robot\]: M: expected a value in 0\.001\.\.100 kg"):
        load_params_toml(bad_key)
    not_table = tmp_path / "table.toml"
    not_table.write_text("robot = 3\n")
    with pytest.raises(ConfigError, match=r"table\.toml \[robot\]: expected a table"):
        load_params_toml(not_table)


def test_every_parameter_has_a_range_holding_its_default():
    ranges = parameter_ranges()
    assert set(ranges) == set(RobotParams().to_dict())
    for key, value in RobotParams().to_dict().items():
        lo, hi, _unit, _meaning = ranges[key]
        assert lo <= value <= hi, key
        assert lo < hi


def test_derived_defaults_of_in_range_base_values_are_in_range():
    ranges = parameter_ranges()
    base = [k for k in ranges if k not in ("Jw", "L", "Jpsi", "Jphi")]
    for end in (0, 1):
        extreme = {k: ranges[k][end] for k in base if k not in ("Kt", "Kb")}
        p = RobotParams.from_mapping(extreme)
        for key in ("Jw", "L", "Jpsi", "Jphi"):
            assert ranges[key][0] <= getattr(p, key) <= ranges[key][1], (end, key)


def test_with_changes_is_checked_too():
    with pytest.raises(ConfigError, match="Kt: expected a value in"):
        RobotParams().with_changes(Kt=0.0)


def test_a_binary_file_is_a_one_line_error(tmp_path):
    binary = tmp_path / "robot.toml"
    binary.write_bytes(b"M = 1\n\xff\xfe\x00\x81")
    with pytest.raises(ConfigError, match=r"robot\.toml: not a TOML file: .*not UTF-8"):
        load_params_toml(binary)


def test_the_documented_table_is_the_code_s():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "robot-parameters.md").read_text()
    rows = {}
    for line in doc.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0].startswith("`"):
            rows[cells[0].strip("`")] = cells
    assert set(rows) == set(parameter_ranges())
    defaults = RobotParams().to_dict()
    for key, (lo, hi, unit, meaning) in parameter_ranges().items():
        _key, doc_meaning, doc_unit, doc_range, doc_default = rows[key]
        assert doc_meaning == meaning.split(" (default")[0] and doc_unit == unit, key
        assert [float(x) for x in doc_range.split("..")] == [lo, hi], key
        assert float(doc_default.split("=")[-1]) == pytest.approx(defaults[key], rel=1e-3), key
