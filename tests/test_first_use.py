"""What a new user trips on (issue 32, item 7): a version to ask for, the nearest command, option or key to a typo, a
scenario given to `sweep`, a log name without .mcap."""

from __future__ import annotations

from pathlib import Path

import pytest

from nxtway.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _run(capsys, *args: str) -> tuple[int, str, str]:
    try:
        code = main(list(args))
    except SystemExit as exc:  # argparse's own errors end the process with 2
        code = int(exc.code)
    out, err = capsys.readouterr()
    return code, out, err


def test_nxtway_version(capsys):
    code, out, _ = _run(capsys, "--version")
    assert code == 0 and out.startswith("nxtway ") and len(out.split()) == 2


@pytest.mark.parametrize("args, hint", [
    (["sill"], "unknown command 'sill'"),
    (["sil", "--duraton", "2"], "(did you mean --duration?)"),
])
def test_a_typo_in_a_command_or_an_option_names_the_nearest(capsys, args, hint):
    code, _, err = _run(capsys, *args)
    assert code == 2 and hint in err, err
    if args == ["sill"]:
        assert "did you mean 'sil'?" in err


@pytest.mark.parametrize("text, hint", [
    ("duraton_s = 2.0\n", "missing key 'duration_s' (a number >= 0.004 and <= 86400.0); the table has 'duraton_s': a typo?"),
    ("duration_s = 2.0\n[[disturbances]]\nkind = 'push'\nt_s = 1.0\nduration_s = 0.1\nforce_N = 3.0\n",
     "unknown key(s): force_N (known: duration_s, force_n, kind, pitch_torque_nm, t_s); did you mean 'force_n'?"),
    ("duration_s = 2.0\nsede = 3\n", "did you mean 'seed'?"),
])
def test_a_misspelt_key_is_named_with_the_known_one_it_is_near(tmp_path, capsys, text, hint):
    scenario = tmp_path / "typo.toml"
    scenario.write_text(text)
    code, _, err = _run(capsys, "sil", str(scenario), "--out", str(tmp_path / "x.mcap"))
    assert code == 2 and hint in err and len(err.strip().splitlines()) == 1, err


def test_a_scenario_given_to_sweep_is_named_a_scenario(capsys, tmp_path):
    code, _, err = _run(capsys, "sweep", str(ROOT / "scenarios" / "push_recover.toml"), "--out", str(tmp_path / "o"))
    assert code == 2 and "this is a scenario file, not a sweep file" in err and "nxtway sil" in err, err
    assert not (tmp_path / "o").exists()


def test_a_log_name_with_another_extension_is_refused_not_made_a_folder(tmp_path, capsys):
    out = tmp_path / "x.txt"
    code, _, err = _run(capsys, "sil", "--duration", "0.1", "--out", str(out))
    assert code == 2 and f"did you mean {tmp_path / 'x.mcap'}?" in err and not out.exists(), err
    folder = tmp_path / "runs.v2"
    folder.mkdir()  # a folder that exists takes the logs, whatever its name
    code, out_text, err = _run(capsys, "sil", "--duration", "0.1", "--out", str(folder))
    assert code in (0, 1) and (folder / "default.mcap").exists(), err
