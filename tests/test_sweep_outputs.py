"""Where a sweep writes (issue 32, probes M8, M9, M12): a results folder that cannot be one, an export path that cannot
be written, inputs the sweep would overwrite or clear, and more workers than cores. Each is one line, exit 2, and
nothing is lost."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from nxtway.cli import main

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "sweeps" / "gain_robustness.toml"


def _sweep(capsys, *args: str) -> tuple[int, str]:
    code = main(["sweep", *map(str, args)])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("kind", ["file", "under a file", "/dev/null"])
def test_a_results_folder_that_cannot_be_one_is_one_line(tmp_path, capsys, kind):
    plain = tmp_path / "afile"
    plain.write_text("mine")
    out = {"file": plain, "under a file": plain / "sub", "/dev/null": Path("/dev/null")}[kind]
    code, err = _sweep(capsys, TINY, "--members", "2", "--out", out)
    assert code == 2 and err.startswith(f"nxtway sweep: error: --out {out}: ") and len(err.strip().splitlines()) == 1, err
    assert plain.read_text() == "mine"


def test_an_export_to_a_folder_or_a_missing_folder_is_one_line(tmp_path, capsys):
    code, err = _sweep(capsys, TINY, "--member", "0", "--export", tmp_path)
    assert code == 2 and "that is a folder" in err, err
    code, err = _sweep(capsys, TINY, "--member", "0", "--export", tmp_path / "missing" / "x.toml")
    assert code == 2 and "cannot write the member's scenario file: No such file or directory" in err, err


@pytest.mark.parametrize("where", ["members/000000.toml", "summary.json", "results.parquet", "report.png"])
def test_an_input_where_the_sweep_writes_or_clears_is_refused_and_kept(tmp_path, capsys, where):
    out = tmp_path / "out"
    base = out / where
    base.parent.mkdir(parents=True)
    base.write_text((ROOT / "scenarios" / "stand_still.toml").read_text())
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'base = "{base}"\n[[vary]]\nkey = "seed"\nvalues = [1, 2]\n')
    before = base.read_text()
    code, err = _sweep(capsys, sweep, "--out", out)
    assert code == 2 and f"--out {out}" in err and "the base scenario" in err and len(err.strip().splitlines()) == 1, err
    assert base.read_text() == before


@pytest.mark.skipif((os.cpu_count() or 1) > 64, reason="the machine has more cores than the test asks for")
def test_more_workers_than_cores_are_capped_and_said(tmp_path, capsys):
    code = main(["sweep", str(TINY), "--members", "4", "--workers", "1000", "--out", str(tmp_path / "o"), "--json"])
    out, err = capsys.readouterr()
    cores = os.cpu_count() or 1
    assert code == 0 and f"--workers 1000 is more than this machine's {cores} cores: using {cores}" in err, err
    assert f'"workers": {cores}' in out


def test_the_printed_worst_members_say_never_released_and_which_criteria_failed():
    from sweep.cmd_sweep import _human

    worst = [{"member": 2, "passed": False, "diverged": False, "fell": False, "fall_time_s": None, "max_abs_psi_deg": 0.0,
              "never_released": True, "failed_criteria": ["upright", "calibration_converged"], "varied": {"gyro.noise_counts": 5.0}}]
    summary = {"sweep": "s", "passed": 0, "completed": 1, "members": 1, "incomplete": False, "robot_ticks": 10, "wall_time_s": 1.0,
               "robot_ticks_per_s": 10.0, "engine": "vector", "workers": 1, "worst": worst, "out": "o"}
    line = _human(summary).splitlines()[2]
    assert "never released by the operator" in line and "0.00 deg" not in line and "failed upright, calibration_converged" in line


def test_a_second_sweep_into_the_folder_another_is_writing_is_refused(tmp_path):
    """Issue 32, probe M10: two sweeps into one --out mixed their tables; the folder is locked while a sweep writes it."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    first = subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sweep", str(TINY), "--members", "400", "--engine", "process",
                              "--workers", "1", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and first.poll() is None and not (out / "results.csv").exists():
            time.sleep(0.05)
        assert first.poll() is None and (out / "results.csv").exists(), first.communicate()
        second = subprocess.run([sys.executable, "-m", "nxtway.cli", "sweep", str(TINY), "--members", "2", "--out", str(out)],
                                capture_output=True, text=True, env=env, timeout=120)
        assert second.returncode == 2 and "another sweep is writing its results there now" in second.stderr, second.stderr
        assert first.poll() is None  # the first goes on, its files its own
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=120)
    assert first.returncode == 130
    again = subprocess.run([sys.executable, "-m", "nxtway.cli", "sweep", str(TINY), "--members", "2", "--out", str(out)],
                           capture_output=True, text=True, env=env, timeout=120)
    assert again.returncode == 0, again.stderr  # the lock went with the first sweep


def test_no_partial_member_log_is_left_by_an_interrupt_or_kept_by_a_rerun(tmp_path, capsys):
    """Issue 32, probe m1: SIGTERM to a sweep with --logs left logs/NNNNNN.partial.mcap (3 of 50), which reruns never
    removed. An interrupted sweep removes the logs its members did not finish; a rerun removes an earlier one's."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sweep", str(TINY), "--members", "200", "--engine", "process",
                             "--workers", "2", "--logs", "all", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and len(list((out / "logs").glob("*.mcap"))) < 4:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGTERM)  # the whole group, as a terminal or a CI runner's timeout does
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert list((out / "logs").glob("*.partial.mcap")) == [] and list((out / "logs").glob("*.mcap"))
    planted = out / "logs" / "000005.partial.mcap"  # as a SIGKILLed sweep (no clean-up at all) leaves one
    planted.write_bytes(b"\x89MCAP0\r\n")
    keep = out / "logs" / "notes.partial.mcap"
    keep.write_text("not a member's")
    assert main(["sweep", str(TINY), "--members", "2", "--out", str(out)]) == 0
    capsys.readouterr()
    assert not planted.exists() and keep.exists()
