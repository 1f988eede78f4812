"""Robot parameters: the seed's defaults, derived values, overrides and clear errors for bad tables."""

from __future__ import annotations

import math

import pytest

from firmware_py.errors import ConfigError
from plant.params import RobotParams, load_params_toml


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
        ({"M": 0}, ["M", "> 0", "got 0"]),
        ({"m": -0.01}, ["m", "> 0"]),
        ({"R": math.nan}, ["R", "finite"]),
        ({"fw": -0.1}, ["fw", ">= 0"]),
        ({"L": 0.0}, ["L", "> 0"]),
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
    with pytest.raises(ConfigError, match=r"key\.toml \[robot\]: M: expected a value > 0"):
        load_params_toml(bad_key)
    not_table = tmp_path / "table.toml"
    not_table.write_text("robot = 3\n")
    with pytest.raises(ConfigError, match=r"table\.toml \[robot\]: expected a table"):
        load_params_toml(not_table)
