"""`nxtway sweep`: the summary, exported members that `nxtway sil` reproduces bit for bit, logs that replay, Ctrl-C, the examples (issue 13)."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from nxtway.cli import main
from sweep.results import read_table, saturation_variables

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]

SWEEP = """
name = "cli"
[base]
duration_s = 2.5
seed = 3
[[base.disturbances]]
kind = "push"
t_s = 1.6
duration_s = 0.1
force_n = 1.0
[base.criteria]
upright = true
max_abs_psi_deg = 20.0
[[vary]]
key = "disturbances.0.force_n"
values = [1.0, 9.0]
[[vary]]
key = "seed"
values = [3, 4]
"""

TINY = """
name = "tiny"
members = 3
seed = 1
[base]
duration_s = 0.4
[base.criteria]
calibration_converged = false         # 0.4 s is too short to calibrate
[[vary]]
key = "battery.initial_mv"
values = [6800, 8000]
[[vary]]
key = "gyro.noise_counts"
uniform = [0.2, 3.0]
[[vary]]
key = "seed"
per_member = true
[[vary]]
key = "criteria.upright"              # 0.4 s: never released, so only the members that expect no upright robot pass
values = [true, false]
"""


def nxtway(*argv: str) -> tuple[int, str, str]:
    """Run the command in this process (imports are paid once): exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep")
    (folder / "cli.toml").write_text(SWEEP)
    out = folder / "out"
    code, stdout, stderr = nxtway("sweep", folder / "cli.toml", "--out", out, "--workers", 2, "--chunk", 1, "--logs", "all", "--json")
    assert code == 0, stderr
    return folder, out, json.loads(stdout)


def test_summary_and_files(swept):
    folder, out, summary = swept
    assert (summary["members"], summary["completed"], summary["passed"], summary["failed"]) == (4, 4, 2, 2)
    assert summary["incomplete"] is False and summary["pass_rate"] == 0.5 and summary["engine"] == "vector" and summary["workers"] == 2
    assert summary["robot_ticks"] == 4 * 625 and summary["robot_ticks_per_s"] > 0
    assert json.loads((out / "summary.json").read_text()) == summary
    assert [w["member"] for w in summary["worst"][:2]] == [2, 3] and summary["worst"][0]["fell"]  # the 9 N pushes fall
    assert summary["worst"][0]["varied"] == {"disturbances.0.force_n": 9.0, "seed": 3}
    assert sorted(p.name for p in (out / "members").iterdir()) == [f"{k:06d}.toml" for k in range(4)]
    assert sorted(p.name for p in (out / "logs").iterdir()) == [f"{k:06d}.mcap" for k in range(4)]
    assert (out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = read_table(out / "results.parquet")
    assert table.column("passed").to_pylist() == [True, True, False, False]
    assert table.column("fell").to_pylist() == [False, False, True, True]
    assert (out / "results.csv").read_text().count("\n") == 5


def _firmware_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    with open(path, "rb") as f:
        found: dict[str, list[tuple[int, bytes]]] = {}
        for _, channel, message in make_reader(f).iter_messages(topics=["/firmware/input", "/firmware/output"], log_time_order=True):
            found.setdefault(channel.topic, []).append((message.log_time, message.data))
    return found


@pytest.mark.parametrize("member", [1, 2])
def test_exported_member_reproduces_alone(swept, member, tmp_path):
    folder, out, _ = swept
    exported = tmp_path / "m.toml"
    code, stdout, stderr = nxtway("sweep", folder / "cli.toml", "--member", member, "--export", exported)
    assert code == 0, stderr
    assert exported.read_text() == (out / "members" / f"{member:06d}.toml").read_text()
    log = tmp_path / "alone.mcap"
    proc = subprocess.run([sys.executable, "-m", "nxtway.cli", "sil", str(exported), "--json", "--out", str(log)],
                          capture_output=True, text=True, cwd=tmp_path)
    alone = json.loads(proc.stdout)
    row = read_table(out / "results.parquet").to_pylist()[member]
    assert proc.returncode == (0 if row["passed"] else 1)
    assert alone["passed"] == row["passed"] and alone["ticks"] == row["ticks"] and alone["fell"] == row["fell"]
    assert alone["fall_time_s"] == row["fall_time_s"]
    for key, digits in (("max_abs_psi_deg", 3), ("distance_m", 4), ("heading_deg", 2), ("upright_time_s", 3), ("pwm_saturation_pct", 3)):
        assert alone[key] == round(row[key], digits), key
    assert [(c["name"], c["passed"], c["value"]) for c in alone["criteria"]] == \
           [(c["name"], row[f"criterion.{c['name']}.passed"], row[f"criterion.{c['name']}"]) for c in alone["criteria"]]
    assert alone["firmware_saturations"] == {v: row[f"saturations.{v}"] for v in saturation_variables() if row[f"saturations.{v}"]}
    assert alone["calibration"]["converged"] == row["calibration_converged"]
    swept_log = _firmware_messages(out / "logs" / f"{member:06d}.mcap")
    assert len(swept_log["/firmware/output"]) == row["ticks"]
    assert _firmware_messages(log) == swept_log


def test_sweep_logs_replay_bit_identical(swept):
    _, out, _ = swept
    for k in range(4):
        code, stdout, stderr = nxtway("replay", out / "logs" / f"{k:06d}.mcap")
        assert code == 0 and stdout.startswith("identical: 625 ticks"), (stdout, stderr)


def test_same_table_whatever_workers_and_chunk_and_failure_logs(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    a, b = tmp_path / "a", tmp_path / "b"
    code, stdout, _ = nxtway("sweep", tmp_path / "tiny.toml", "--out", a, "--workers", 1, "--chunk", 1, "--logs", "failures", "--json")
    assert code == 0 and (json.loads(stdout)["passed"], json.loads(stdout)["failed"]) == (6, 6)
    code, stdout, _ = nxtway("sweep", tmp_path / "tiny.toml", "--out", b, "--workers", 2, "--chunk", 5, "--require-all-pass", "--json")
    assert code == 1 and json.loads(stdout)["failed"] == 6
    table = read_table(a / "results.parquet")
    assert table.equals(read_table(b / "results.parquet"))
    failing = [k for k, ok in zip(table.column("member").to_pylist(), table.column("passed").to_pylist()) if not ok]
    assert failing == [0, 1, 2, 6, 7, 8]  # grid points 0 and 2 (criteria.upright = true, the last grid axis), 3 draws each
    assert sorted(p.name for p in (a / "logs").iterdir()) == [f"{k:06d}.mcap" for k in failing]
    # failing, and the 10 worst (all 0 deg: by number)
    assert sorted(p.name for p in (a / "members").iterdir()) == [f"{k:06d}.toml" for k in range(10)]


@pytest.mark.parametrize("chunk, members", [(1, 200), (32, 2000)], ids=["single-runs", "vector-batches"])
def test_ctrl_c_keeps_the_rows_done(tmp_path, chunk, members):
    (tmp_path / "long.toml").write_text(TINY.replace("members = 3", f"members = {members}"))
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sweep", str(tmp_path / "long.toml"), "--out", str(out),
                             "--workers", "2", "--chunk", str(chunk), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    csv = out / "results.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.exists() and csv.read_text().count("\n") >= 4:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C on a terminal: the whole process group, the pool's workers too
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    summary = json.loads(stdout)
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["incomplete"] is True and 3 <= summary["completed"] < summary["members"] == 4 * members
    assert summary["completed"] % chunk == 0  # whole chunks: a chunk's rows are written together or not at all
    table = read_table(out / "results.parquet")
    members = table.column("member").to_pylist()
    assert len(members) == len(set(members)) == summary["completed"]
    assert (out / "results.csv").read_text().count("\n") == summary["completed"] + 1
    assert (out / "report.png").exists()


def _sigint_masks(pid: int) -> tuple[bool, bool]:
    """Whether SIGINT is (blocked, ignored) in process pid."""
    with open(f"/proc/{pid}/status") as f:
        masks = {k: int(v, 16) for k, v in (line.split(":") for line in f if line.startswith(("SigBlk:", "SigIgn:")))}
    return tuple(bool(masks[k] >> (signal.SIGINT - 1) & 1) for k in ("SigBlk", "SigIgn"))


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the signal masks in /proc")
def test_the_pool_and_its_workers_do_not_take_ctrl_c_and_the_sweep_itself_does(tmp_path):
    """Ctrl-C goes to the whole process group: the fork server and the workers start with SIGINT blocked (a worker caught
    starting up printed a KeyboardInterrupt traceback), so only the sweep's own process takes it, and ends them."""
    (tmp_path / "long.toml").write_text(TINY.replace("members = 3", "members = 200"))
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sweep", str(tmp_path / "long.toml"), "--out", str(out),
                             "--engine", "process", "--workers", "2", "--chunk", "1", "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and not ((out / "results.csv").exists()
                                                                          and (out / "results.csv").read_text().count("\n") >= 3):
            time.sleep(0.05)
        children = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()
        helpers = [int(pid) for pid in children if int(pid) != proc.pid]
        assert proc.poll() is None and len(helpers) >= 3, (helpers, proc.poll())  # the fork server, the resource tracker, workers
        assert _sigint_masks(proc.pid) == (False, False)
        assert all(any(_sigint_masks(pid)) for pid in helpers), {pid: _sigint_masks(pid) for pid in helpers}  # (the tracker ignores it)
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr


EXAMPLES = {  # each example at a small size: fewer draws, shorter runs (events moved inside them)
    "battery_payload.toml": ["--set", "duration_s=1.0", "--set", "commands.0.t_s=0.5", "--set", "commands.1.t_s=0.8",
                             "--set", "disturbances.0.t_s=0.7"],
    "push_monte_carlo.toml": ["--members", "3", "--set", "duration_s=1.5", "--set", "disturbances.0.t_s=1.2"],
    "gyro_drift_noise.toml": ["--set", "duration_s=0.5"],
    "gain_robustness.toml": ["--members", "3", "--set", "duration_s=1.5", "--set", "disturbances.0.t_s=1.2"],
}


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_sweeps_run_small(name, tmp_path):
    sweep_file = ROOT / "sweeps" / name
    code, stdout, stderr = nxtway("sweep", sweep_file, "--out", tmp_path, "--workers", 2, "--json", *EXAMPLES[name])
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert summary["completed"] == summary["members"] > 0 and not summary["incomplete"]
    assert pq.ParquetFile(tmp_path / "results.parquet").metadata.num_rows == summary["members"]
    expected = {"battery_payload.toml": 30, "push_monte_carlo.toml": 3, "gyro_drift_noise.toml": 16, "gain_robustness.toml": 3}[name]
    assert summary["members"] == expected
