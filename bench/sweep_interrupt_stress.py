"""Stress `nxtway sweep`'s Ctrl-C: hundreds of sweeps signalled at random moments, each checked for a hang, a straggler and its files.

Each iteration draws (seeded) an engine (vector or process; dask with
--dask), a chunk size, a signal (SIGINT or SIGTERM), whom it goes to (the
whole process group, as Ctrl-C on a terminal does, or the main process only;
or SIGKILL to the main process alone, as an out-of-memory killer does),
whether it logs its failing members (--logs failures), and when: once the sweep has made its output directory (before that, the
signal may come before Python has even set up its handlers), at a random
moment within 3 s (while the pool starts) or after 0 to 40 rows are on disk. Every
sweep must exit within a bound, 130 (or 0 if it finished first), with no
traceback, and leave no process of its group alive 10 s later (a SIGKILLed one
too: its fork server and workers die with it), and no partial member log
(logs/NNNNNN.partial.mcap) unless it was SIGKILLed; a SIGKILLed sweep's
results.csv holds whole rows of distinct members; its results
are then read by independent readers (unless it was interrupted before it
made its output directory, while it started: then there is nothing to read) (pyarrow.parquet, the csv module, json):
as many unique members in results.parquet and results.csv as summary.json
says are completed, whole chunks only, the summary the one printed, the
report written. A hang is reported with the Python stacks of the sweep's
processes (faulthandler, on SIGABRT).

    python3 bench/sweep_interrupt_stress.py [--iterations 200] [--seed 1] [--dask] [--json]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent
EXIT_BOUND_S = 60.0
STRAGGLER_BOUND_S = 10.0
SWEEP = """
name = "stress"
members = {members}
seed = {seed}
[base]
duration_s = 0.4
[base.criteria]
calibration_converged = false
[[vary]]
key = "battery.initial_mv"
uniform = [6800.0, 8000.0]
[[vary]]
key = "seed"
per_member = true
"""


def _group(pgid: int) -> list[str]:
    out = subprocess.run(["pgrep", "-g", str(pgid), "-a"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if line.strip()]


def _rows_on_disk(path: Path) -> int:
    try:
        return max(0, path.read_text().count("\n") - 1)
    except OSError:
        return 0


def check_files(out: Path, stdout: str, interrupted: bool, chunk: int) -> list[str]:
    """The problems an independent reading of the sweep's files finds."""
    problems = []
    try:
        printed = json.loads(stdout.strip().splitlines()[-1])
        summary = json.loads((out / "summary.json").read_text())
    except (ValueError, IndexError, OSError) as exc:
        return [f"no summary: {type(exc).__name__}: {exc}"]
    if printed != summary:
        problems.append("the printed summary is not summary.json")
    if bool(summary.get("incomplete")) != interrupted:
        problems.append(f"incomplete is {summary.get('incomplete')!r} for an {'interrupted' if interrupted else 'ended'} sweep")
    completed = summary["completed"]
    members = pq.read_table(out / "results.parquet").column("member").to_pylist()
    with open(out / "results.csv", newline="") as f:
        csv_members = [int(row["member"]) for row in csv.DictReader(f)]
    if len(members) != completed or len(set(members)) != completed:
        problems.append(f"results.parquet: {len(members)} rows ({len(set(members))} members) for {completed} completed")
    if sorted(csv_members) != sorted(members):
        problems.append("results.csv and results.parquet hold different members")
    if interrupted and completed % chunk:
        problems.append(f"{completed} members written: not whole chunks of {chunk}")
    if not (out / "report.png").exists():
        problems.append("no report.png")
    return problems


def one(k: int, rng: random.Random, tmp: Path, engines: tuple[str, ...]) -> dict:
    """One iteration: its case and the problems found (none: it passed)."""
    engine = rng.choice(engines)
    chunk = rng.choice((1, 8)) if engine == "process" else rng.choice((1, 32, 64))
    members = chunk * rng.randint(8, 20)
    sig = rng.choice((signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGTERM, signal.SIGKILL))
    to_group = rng.random() < 0.75 and sig != signal.SIGKILL
    logs = rng.choice(("none", "failures"))
    after_rows = rng.choice((None, 0, 1, 5, 40))
    case = {"k": k, "engine": engine, "chunk": chunk, "members": members, "signal": sig.name, "to": "group" if to_group else "main",
            "after_rows": after_rows, "logs": logs}
    folder = tmp / f"s{k}"
    folder.mkdir()
    (folder / "s.toml").write_text(SWEEP.format(members=members, seed=k))
    out = folder / "o"
    err_path = folder / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sweep", str(folder / "s.toml"), "--out", str(out), "--engine", engine,
                                 "--workers", "2", "--chunk", str(chunk), "--logs", logs, "--json"], stdout=subprocess.PIPE, stderr=err,
                                text=True,
                                start_new_session=True, cwd=ROOT, env=dict(os.environ, PYTHONFAULTHANDLER="1"))
    problems: list[str] = []
    deadline = time.monotonic() + EXIT_BOUND_S  # first the sweep's start: its output directory (a signal before its handlers exist is Python's)
    while time.monotonic() < deadline and proc.poll() is None and not out.exists():
        time.sleep(0.005)
    if after_rows is None:
        time.sleep(rng.uniform(0.0, 3.0))
    else:
        while time.monotonic() < deadline and proc.poll() is None and _rows_on_disk(out / "results.csv") < after_rows:
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 0.3))
    try:
        os.killpg(proc.pid, sig) if to_group else os.kill(proc.pid, sig)
    except ProcessLookupError:
        pass
    try:
        stdout, _ = proc.communicate(timeout=EXIT_BOUND_S)
    except subprocess.TimeoutExpired:
        left = _group(proc.pid)
        for line in left:
            os.kill(int(line.split()[0]), signal.SIGABRT)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {**case, "exit": None, "problems": [f"did not exit within {EXIT_BOUND_S:g} s; its group: {left}",
                                                   err_path.read_text()[-4000:]]}
    code = proc.returncode
    stderr = err_path.read_text()
    killed = sig == signal.SIGKILL and code == -signal.SIGKILL
    if code not in (0, 130) and not killed:
        problems.append(f"exit {code}: {stderr.strip()[-300:]}")
    if "Traceback" in stderr:
        problems.append(f"traceback: {stderr.strip()[-600:]}")
    deadline = time.monotonic() + STRAGGLER_BOUND_S
    while (left := _group(proc.pid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    if left:
        problems.append(f"processes of its group still alive {STRAGGLER_BOUND_S:g} s after it exited: {left}")
        os.killpg(proc.pid, signal.SIGKILL)
    early = code == 130 and not out.exists()  # interrupted before the sweep had made its output: nothing to check but the exit
    if code in (0, 130) and not early:
        problems += check_files(out, stdout, code == 130, chunk)
        partial = sorted(p.name for p in (out / "logs").glob("*.partial.mcap")) if (out / "logs").is_dir() else []
        if partial:
            problems.append(f"partial member logs left: {partial}")
    if killed:
        problems += check_killed_rows(out)
    return {**case, "exit": "130 before any output" if early else code, "problems": problems}


def check_killed_rows(out: Path) -> list[str]:
    """A SIGKILLed sweep's results.csv (appended chunk by chunk): whole rows, each member once."""
    try:
        with open(out / "results.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        return []  # killed before the first chunk was written
    except (OSError, csv.Error) as exc:
        return [f"results.csv unreadable after SIGKILL: {exc}"]
    members = [row.get("member") for row in rows]
    if any(m is None or not m.isdigit() for m in members) or any(None in row.values() for row in rows):
        return ["results.csv holds a cut row after SIGKILL"]
    if len(set(members)) != len(members):
        return ["results.csv holds a member twice after SIGKILL"]
    return []


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dask", action="store_true", help="also the dask engine (a LocalCluster per sweep: slower)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    engines = ("vector", "process", "dask") if args.dask else ("vector", "process")
    failures, cases, exits = [], Counter(), Counter()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.iterations):
            result = one(k, rng, Path(tmp), engines)
            cases[(result["engine"], result["signal"], result["to"])] += 1
            exits[str(result["exit"])] += 1
            if result["problems"]:
                failures.append(result)
                print(f"#{k} FAILED {result}", file=sys.stderr, flush=True)
    report = {"iterations": args.iterations, "seed": args.seed, "failed": len(failures), "wall_s": round(time.monotonic() - t0, 1),
              "load_average": os.getloadavg(), "exits": dict(exits), "cases": {"/".join(c): n for c, n in sorted(cases.items())},
              "failures": failures}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{args.iterations} sweeps, {len(failures)} failed, {report['wall_s']} s (load {report['load_average'][0]:.2f}); "
              f"exits {dict(exits)}")
        print("cases: " + ", ".join(f"{k} {v}" for k, v in report["cases"].items()))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
