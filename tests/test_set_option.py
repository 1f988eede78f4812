"""`--set KEY=VALUE`: one spelling of a scenario's keys for `nxtway sil`, `nxtway sweep` and `nxtway replay` (issue 31, item 6)."""

from __future__ import annotations

import json

import pytest

from logs.reader import LogReader
from nxtway.cli import main
from sim.replay import parse_overrides
from sim.scenario import parse_scenario
from sim.scenario_keys import parse_set_option, scenario_with_settings

pytestmark = pytest.mark.e2e


def _sil(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["sil", *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_sil_set_changes_the_run_and_the_log_records_the_scenario_as_run(tmp_path, capsys):
    log = tmp_path / "set.mcap"
    code, out, err = _sil(capsys, "--duration", "2", "--json", "--out", str(log), "--set", "firmware.k_i=-0.6",
                          "--set", "battery.initial_mv=6800")
    assert code in (0, 1), err
    with LogReader(log) as r:
        meta = r.metadata()
    assert meta["nxtway.firmware_config"]["k_i"] == -0.6
    text = meta["nxtway.scenario"]["toml"]
    assert text.startswith("# <built-in default scenario> with firmware.k_i = -0.6, battery.initial_mv = 6800\n")
    again = parse_scenario(text, "again")  # the recorded text alone is the scenario that ran
    assert again.firmware.k_i == -0.6 and again.battery.initial_mv == 6800.0
    default_code, default_out, _ = _sil(capsys, "--duration", "2", "--json", "--out", str(tmp_path / "plain.mcap"))
    assert json.loads(out)["max_abs_psi_deg"] != json.loads(default_out)["max_abs_psi_deg"]  # the settings changed the run


def test_sil_set_takes_a_sweeps_keys_into_lists_and_a_scenario_file(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text('duration_s = 1.0\n[[disturbances]]\nkind = "push"\nt_s = 0.5\nduration_s = 0.1\nforce_n = 2.0\n')
    s = scenario_with_settings(str(scenario), [parse_set_option("disturbances.0.force_n=3.5"), parse_set_option("firmware.k_f.1=-30")])
    assert s.disturbances[0].force_n == 3.5 and s.firmware.k_f[1] == -30.0 and s.source == str(scenario)
    assert scenario_with_settings(str(scenario), []).toml_text == scenario.read_text()  # nothing set: the file as it is


@pytest.mark.parametrize("setting, message", [
    ("batery.initial_mv=1", "unknown key(s): batery"),
    ("firmware.k_i=zzz", "--set firmware.k_i: expected a TOML value"),
    ("battery.initial_mv=-5", "[battery]: initial_mv"),
    ("disturbances.3.force_n=1", "--set disturbances.3.force_n: the scenario has no value at 'disturbances'"),
])
def test_a_bad_sil_setting_is_one_line_naming_it_exit_2(tmp_path, capsys, setting, message):
    code, out, err = _sil(capsys, "--duration", "0.1", "--out", str(tmp_path / "x.mcap"), "--set", setting)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.mcap").exists()


def test_replay_set_takes_the_same_spelling_and_the_short_one():
    assert parse_overrides(["firmware.k_i=-0.6", "firmware.k_f.1=-30"]) == {"k_i": "-0.6", "k_f.1": "-30"}
    assert parse_overrides(["k_i=-0.6", "k_f.1=-30"]) == {"k_i": "-0.6", "k_f.1": "-30"}


@pytest.mark.parametrize("setting", ["battery.initial_mv=6800", "robot.M=0.8", "seed=3", "disturbances.0.force_n=1"])
def test_replay_refuses_what_a_replay_cannot_change_naming_the_key(setting):
    from core.errors import NxtwayError

    with pytest.raises(NxtwayError, match=r"a replay feeds the firmware the recorded inputs: only its settings can change"):
        parse_overrides([setting])
