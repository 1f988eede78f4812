"""SIL runs: the example scenarios pass (and the expected failure fails), runs are deterministic,
the command line reports in text, JSON and JUnit, and bad input gets a clear message."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from mcap.reader import make_reader

from nxtway.cli import main
from plant.sim import Plant
from sim.scenario import load_scenario, parse_scenario
from sim.sil import run_scenario

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "scenarios").glob("*.toml"))
EXPECTED_FAIL = sorted((ROOT / "scenarios" / "expected_fail").glob("*.toml"))

SHORT = """
name = "short"
duration_s = 6.0
seed = 5
[[commands]]
t_s = 3.0
forward = 40
[criteria]
upright = true
"""


def _payloads(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_scenarios_pass(path, tmp_path):
    scenario = load_scenario(path)
    result = run_scenario(scenario, tmp_path / "run.mcap")
    failed = [c for c in result.criteria if not c["passed"]]
    assert result.passed, failed
    assert result.summary["fell"] == (scenario.criteria.upright is False)


@pytest.mark.parametrize("path", EXPECTED_FAIL, ids=[p.stem for p in EXPECTED_FAIL])
def test_expected_failures_fail(path, tmp_path):
    result = run_scenario(load_scenario(path), tmp_path / "run.mcap")
    assert not result.passed
    assert result.summary["fell"]
    assert any(c["name"] == "upright" and not c["passed"] for c in result.criteria)


def test_a_fallen_robot_stood_up_recalibrates_and_balances_again(tmp_path):
    result = run_scenario(load_scenario(ROOT / "scenarios" / "fall_and_restand.toml"), tmp_path / "run.mcap")
    assert result.summary["fell"] and result.summary["ends_balancing"]
    assert result.calibration["windows_completed"] == 2
    # the operator's stand-up (from lying at 77 deg) is not the controller's pitch, nor upright time:
    # at most 20 s - 1 s calibration - 2 s lying - 0.5 s standing up - 1 s recalibration
    assert result.summary["max_abs_psi_deg"] <= math.degrees(Plant().fall_angle_rad)
    assert result.summary["upright_time_s"] <= 20.0 - 1.0 - 2.0 - 0.5 - 1.0


def test_same_scenario_and_seed_give_bit_identical_log_payloads(tmp_path):
    s = parse_scenario(SHORT, "short.toml")
    run_scenario(s, tmp_path / "a.mcap")
    run_scenario(s, tmp_path / "b.mcap")
    a, b = _payloads(tmp_path / "a.mcap"), _payloads(tmp_path / "b.mcap")
    assert len(a) >= 2 * s.ticks
    assert a == b
    run_scenario(s.with_run_overrides(seed=6), tmp_path / "c.mcap")
    assert _payloads(tmp_path / "c.mcap") != a


def test_log_has_every_tick_and_the_run_metadata(tmp_path):
    s = parse_scenario(SHORT, "short.toml")
    run_scenario(s, tmp_path / "a.mcap")
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts["/firmware/input"] == s.ticks
    assert counts["/firmware/output"] == s.ticks
    assert counts["/plant/truth"] == s.ticks
    for name in ("nxtway.run", "nxtway.firmware_config", "nxtway.robot_params", "nxtway.scenario", "nxtway.range_report", "nxtway.result"):
        assert name in meta, name


def test_cli_json_and_junit(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(SHORT)
    bad = ROOT / "scenarios" / "expected_fail" / "push_too_hard.toml"
    report = tmp_path / "report.xml"
    proc = subprocess.run(
        [sys.executable, "-m", "nxtway.cli", "sil", str(good), str(bad), "--out", str(tmp_path / "logs"), "--json", "--junit", str(report)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 1, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [o["scenario"] for o in lines] == ["short", "push-too-hard"]
    assert [o["passed"] for o in lines] == [True, False]
    for o in lines:
        for key in ("ticks", "sim_time_s", "wall_time_s", "max_abs_psi_deg", "distance_m", "fell", "log", "criteria"):
            assert key in o, key
        assert Path(o["log"]).exists()
        assert all(set(c) >= {"name", "passed", "value", "limit"} for c in o["criteria"])
    suite = ET.parse(report).getroot()
    assert suite.tag == "testsuite" and suite.get("tests") == "2" and suite.get("failures") == "1"
    cases = suite.findall("testcase")
    assert cases[0].find("failure") is None and cases[1].find("failure") is not None


def test_cli_human_summary_and_exit_zero(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text(SHORT)
    assert main(["sil", str(good), "--out", str(tmp_path / "x.mcap")]) == 0
    out = capsys.readouterr().out
    assert "short: PASSED" in out and "max |psi|" in out and "log: " in out
    assert (tmp_path / "x.mcap").exists()


def test_cli_bad_scenario_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = 5\n[[commands]]\nt_s = 1\nforward = 500\n")
    proc = subprocess.run([sys.executable, "-m", "nxtway.cli", "sil", str(bad)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "bad.toml" in proc.stderr and "forward" in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_cli_scenarios_sharing_a_name_get_separate_logs(tmp_path, capsys):
    for sub, seconds in (("a", 0.2), ("b", 0.3)):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "same.toml").write_text(f"duration_s = {seconds}\n[criteria]\nupright = false\ncalibration_converged = false\n")
    out = tmp_path / "logs"
    assert main(["sil", str(tmp_path / "a" / "same.toml"), str(tmp_path / "b" / "same.toml"), "--out", str(out), "--json"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [o["log"] for o in lines] == [str(out / "same.mcap"), str(out / "same-2.mcap")]
    for o in lines:
        with open(o["log"], "rb") as f:
            summary = make_reader(f).get_summary()
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        assert counts["/firmware/output"] == o["ticks"]


def _stderr_on_a_pty(argv: list[str]) -> tuple[int, bytes]:
    """Run the command with stderr on a real pseudo-terminal (80 columns) and return its exit code and what it wrote there."""
    import fcntl
    import os
    import pty
    import select
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=slave, cwd=ROOT)
    os.close(slave)
    data = b""
    while select.select([master], [], [], 30)[0]:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        data += chunk
    os.close(master)
    return proc.wait(), data


def test_progress_shows_on_a_terminal_and_stays_quiet_otherwise(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(SHORT)
    argv = [sys.executable, "-m", "nxtway.cli", "sil", str(good), "--out", str(tmp_path / "p.mcap")]
    code, tty_err = _stderr_on_a_pty(argv)
    assert code == 0
    assert b"short:" in tty_err and b"/1.50k" in tty_err and b"tick" in tty_err, tty_err
    piped = subprocess.run(argv, capture_output=True, cwd=ROOT)
    assert piped.returncode == 0 and piped.stderr == b""
    assert b"short: PASSED" in piped.stdout


def test_a_log_to_a_device_is_written_straight(capsys):
    """`--out /dev/null` is the device itself, not a folder to put default.mcap in (issue 32, probe m5)."""
    from nxtway.cli import main

    assert main(["sil", "--duration", "0.2", "--out", "/dev/null"]) in (0, 1)
    out, err = capsys.readouterr()
    assert "log: /dev/null\n" in out and err == "", err
    assert main(["sil", "--duration", "0.2", "--out", "/dev/null", "scenarios/stand_still.toml", "scenarios/slope.toml"]) == 2
    assert "2 scenarios cannot share one device or pipe" in capsys.readouterr().err
