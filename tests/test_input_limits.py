"""Inputs at the edge of what a TOML file can hold (issue 32, probes M5 and M6): integers too large for a float, nesting
thousands of levels deep. Each is one line naming the file and the key, exit 2; never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.errors import ConfigError, is_finite_number, shown
from nxtway.cli import main
from sim.replay import parse_overrides
from sim.scenario import parse_scenario
from sweep.spec import parse_sweep

ROOT = Path(__file__).resolve().parent.parent
HUGE = "1" + "0" * 400  # an integer literal TOML reads exactly, and no float can hold


def test_the_finite_number_check_and_the_message_form_of_a_huge_integer():
    assert is_finite_number(10**300) and not is_finite_number(10**400) and not is_finite_number(float("inf"))
    assert not is_finite_number(True) and not is_finite_number("1") and is_finite_number(-2.5)
    assert shown(10**400) == "an integer of 401 digits" and shown(12) == "12"


@pytest.mark.parametrize("text, names", [
    (f"duration_s = {HUGE}\n", ["key 'duration_s'", "an integer of 401 digits"]),
    (f"duration_s = 1.0\n[firmware]\nk_i = {HUGE}\n", ["[firmware]: k_i must be finite", "401 digits"]),
    (f"duration_s = 1.0\n[firmware]\ncalib_window_ticks = {HUGE}\n", ["[firmware]: calib_window_ticks", "401 digits"]),
    (f"duration_s = 1.0\n[robot]\nM = {HUGE}\n", ["[robot]: M", "401 digits"]),
    (f"duration_s = 1.0\n[[disturbances]]\nkind = 'push'\nt_s = {HUGE}\nduration_s = 0.1\nforce_n = 1.0\n", ["[[disturbances]] #1", "'t_s'"]),
    (f"duration_s = 1.0\n[criteria]\nmax_abs_psi_deg = {HUGE}\n", ["[criteria]", "'max_abs_psi_deg'"]),
    (f"duration_s = 1.0\n[operator]\nstand_up_after_s = {HUGE}\n", ["[operator]", "'stand_up_after_s'"]),
])
def test_an_integer_too_large_for_a_float_is_a_clear_error(text, names):
    with pytest.raises(ConfigError) as caught:
        parse_scenario(text, "big.toml")
    message = str(caught.value)
    assert message.startswith("big.toml") and all(n in message for n in names) and len(message) < 300, message


def test_huge_integers_in_sweep_values_and_in_set_options_are_clear_errors(capsys):
    with pytest.raises(ConfigError, match=r"key 'uniform': .*got \[0, an integer of 401 digits\]"):
        parse_sweep(f'[base]\nduration_s = 1.0\n[[vary]]\nkey = "battery.initial_mv"\nuniform = [0, {HUGE}]\n', "s.toml")
    with pytest.raises(ConfigError, match=r"k_i must be finite, got an integer of 401 digits"):
        from firmware_py.config import FirmwareConfig

        FirmwareConfig().with_overrides(parse_overrides([f"k_i={HUGE}"]))
    assert main(["sil", "--duration", "0.1", "--set", f"firmware.k_i={HUGE}"]) == 2
    err = capsys.readouterr().err
    assert "k_i must be finite, got an integer of 401 digits" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("command", ["sil", "sweep", "gains"])
def test_nesting_thousands_deep_is_one_line_naming_the_file(tmp_path, capsys, command):
    deep = tmp_path / "deep.toml"
    deep.write_text("duration_s = 1.0\nx = " + "[" * 5000 + "]" * 5000 + "\n")
    args = {"sil": ["sil", str(deep), "--out", str(tmp_path / "x.mcap")], "gains": ["gains", "--params", str(deep)],
            "sweep": ["sweep", str(deep), "--out", str(tmp_path / "out")]}[command]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"{deep}: " in err and "nested too deeply to read" in err and len(err.strip().splitlines()) == 1, err


def test_a_dotted_set_key_thousands_of_parts_deep_is_one_line(tmp_path, capsys):
    sweep = tmp_path / "s.toml"
    sweep.write_text('[base]\nduration_s = 1.0\n[set]\n' + ".".join(["k"] * 3000) + " = 1\n")
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nxtway sweep: error: ") and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err


def test_a_digit_that_is_no_index_and_a_range_too_wide_to_draw_from_are_clear_errors(tmp_path, capsys):
    """Probe M7: "²" is a digit to str.isdigit but no list index; uniform = [-1e308, 1e308] has no finite width to draw in."""
    push = ROOT / "scenarios" / "push_recover.toml"
    with pytest.raises(ConfigError, match=r"disturbances has 1 item\(s\), no item ²"):
        from sweep.members import check_axes

        check_axes(parse_sweep(f'base = "{push}"\nmembers = 2\n[[vary]]\nkey = "disturbances.².force_n"\nuniform = [1, 2]\n', "s.toml"))
    with pytest.raises(ConfigError, match=r"key 'uniform': expected a range .* high - low finite"):
        parse_sweep(f'base = "{push}"\nmembers = 2\n[[vary]]\nkey = "battery.initial_mv"\nuniform = [-1e308, 1e308]\n', "s.toml")
    from firmware_py.config import FirmwareConfig

    with pytest.raises(ConfigError, match=r"k_f.²: k_f has elements k_f.0 .. k_f.3"):
        FirmwareConfig().with_overrides({"k_f.²": "1"})
    assert main(["sil", "--duration", "0.1", "--out", str(tmp_path / "x.mcap"), "--set", "disturbances.¹.force_n=1"]) == 2
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("args, said", [
    (["sil", "--speed", "1e-300"], "--speed '1e-300': expected a factor on real time from 0.001 to 1e+06"),
    (["sil", "--set", "battery.initial_mv=1e12"], "[battery]: initial_mv: expected a value <= 65535"),
    (["sil", "--set", "gyro.noise_counts=1e300"], "[gyro]: noise_counts: expected a value <= 1023"),
    (["hil", "--serial", "/dev/null", "--handshake-timeout", "1e300"], "--handshake-timeout must be a positive number of seconds, at most"),
    (["hil", "--serial", "/dev/null", "--link-timeout", "inf"], "--link-timeout must be a positive number of seconds, at most"),
    (["device", "--serial", "pty", "--handshake-timeout", "1e300"], "--handshake-timeout must be a positive number of seconds, at most"),
])
def test_absurd_but_finite_settings_are_bounded_with_the_bound_in_the_message(tmp_path, capsys, args, said):
    """Issue 32, probe m6: values that were accepted and then never ended (a speed of 1e-300) or ran as no robot could."""
    assert main([*args, *(["--out", str(tmp_path / "x.mcap")] if args[0] == "sil" else [])]) == 2
    err = capsys.readouterr().err
    assert said in err and len(err.strip().splitlines()) == 1, err
