"""Whole-process wall and CPU time of two trees' `nxtway sil`, measured A B A B ... in alternating pairs.

The commands, each with --firmware py and --firmware c, run from a fresh temporary folder with PYTHONPATH=TREE
(as bench/behaviour_snapshot.py runs them, importing no nxtway module):
- `sil-0.1s`: `nxtway sil --duration 0.1 --out TMP/run.mcap`: the built-in scenario cut to 0.1 s, mostly start-up
  (imports, the C firmware's load, the log's set-up); it exits 1, its criteria failed (not yet calibrated);
- `sil-20s`: `nxtway sil --out TMP/run.mcap`: the built-in 20 s scenario, start-up plus the run.

A run's wall time is from the fork to the wait; its CPU time is user + system of the whole process and everything it
waited for, from os.wait4's rusage (what resource.getrusage(RUSAGE_CHILDREN) adds for it). Before the pairs, every
(tree, command, firmware) runs once unmeasured, so that the C extensions are built and the files are in the page cache.
The pairs then alternate A and B back to back, so that the machine's drift (another process, the clock) falls on both.
Printed: the median and the minimum of wall and CPU per tree, command and firmware, and B/A of each.

Usage: python3 bench/startup_ab.py --a DIR_A --b DIR_B [--pairs 5] [--firmware py,c] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from behaviour_snapshot import child_env, cli_command, comma_list, git_state  # this folder's module

# name -> (arguments, the exit code it must give: 1 for 0.1 s, whose criteria fail: the firmware has not calibrated yet)
COMMANDS: dict[str, tuple[list[str], int]] = {
    "sil-0.1s": (["sil", "--duration", "0.1"], 1),
    "sil-20s": (["sil"], 0),
}
FIRMWARES = ("py", "c")
TIMEOUT_S = 600


@dataclass(frozen=True)
class Sample:
    """One measured run."""

    tree: str
    command: str
    firmware: str
    pair: int
    wall_s: float
    cpu_s: float
    user_s: float
    sys_s: float
    max_rss_mb: float
    exit_code: int


def run_once(tree: Path, command: str, firmware: str) -> tuple[float, os.struct_rusage, int, str]:
    """Run one command of `tree` in a fresh temporary folder: (wall seconds, its rusage, exit code, stderr tail)."""
    with tempfile.TemporaryDirectory(prefix="startup_ab.") as tmp:
        argv = cli_command(tree, [*COMMANDS[command][0], "--firmware", firmware, "--out", str(Path(tmp) / "run.mcap")])
        with open(Path(tmp) / "stderr.txt", "w+") as err:
            t0 = time.perf_counter()
            proc = subprocess.Popen(
                argv, cwd=tmp, env=child_env(tree), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err
            )
            timer = threading.Timer(TIMEOUT_S, proc.kill)  # a hung run is killed, and then reported as failed
            timer.start()
            try:
                _, status, usage = os.wait4(proc.pid, 0)
            finally:
                timer.cancel()
            wall = time.perf_counter() - t0
            proc.returncode = os.waitstatus_to_exitcode(status)  # reaped by wait4: Popen must not wait for it again
            err.seek(0)
            tail = err.read()[-1000:]
    return wall, usage, proc.returncode, tail


def measure(label: str, tree: Path, command: str, firmware: str, pair: int) -> Sample:
    """One measured run as a Sample; a run with another exit code than its command's ends the bench (it did something else)."""
    wall, usage, code, tail = run_once(tree, command, firmware)
    if code != COMMANDS[command][1]:
        raise SystemExit(
            f"startup_ab: {label} ({tree}) {command} --firmware {firmware} exited {code}, not {COMMANDS[command][1]}:\n{tail}"
        )
    return Sample(
        label,
        command,
        firmware,
        pair,
        wall,
        usage.ru_utime + usage.ru_stime,
        usage.ru_utime,
        usage.ru_stime,
        usage.ru_maxrss / 1024,
        code,
    )


def run_pairs(trees: dict[str, Path], firmwares: list[str], pairs: int, progress: bool) -> list[Sample]:
    """A warm-up of each (tree, command, firmware), then `pairs` rounds of A, B for each command and firmware."""
    configs = [(c, f) for c in COMMANDS for f in firmwares]
    for command, firmware in configs:
        for label, tree in trees.items():
            measure(label, tree, command, firmware, -1)  # warm-up, not kept
    samples = []
    for pair in range(pairs):
        for command, firmware in configs:
            for label, tree in trees.items():
                samples.append(measure(label, tree, command, firmware, pair))
        if progress:
            print(f"pair {pair + 1}/{pairs} done", file=sys.stderr, flush=True)
    return samples


def summarize(samples: list[Sample]) -> list[dict[str, Any]]:
    """Median and min of wall and CPU per (command, firmware, tree), and B/A of each."""
    rows = []
    keys = sorted({(s.command, s.firmware) for s in samples}, key=lambda k: (list(COMMANDS).index(k[0]), FIRMWARES.index(k[1])))
    for command, firmware in keys:
        stats = {}
        for label in ("A", "B"):
            mine = [s for s in samples if (s.command, s.firmware, s.tree) == (command, firmware, label)]
            stats[label] = {
                "n": len(mine),
                "wall_median_s": statistics.median(s.wall_s for s in mine),
                "wall_min_s": min(s.wall_s for s in mine),
                "cpu_median_s": statistics.median(s.cpu_s for s in mine),
                "cpu_min_s": min(s.cpu_s for s in mine),
                "max_rss_mb": max(s.max_rss_mb for s in mine),
            }
        ratio = {k: stats["B"][k] / stats["A"][k] for k in ("wall_median_s", "wall_min_s", "cpu_median_s", "cpu_min_s")}
        rows.append({"command": command, "firmware": firmware, "A": stats["A"], "B": stats["B"], "B/A": ratio})
    return rows


def print_table(rows: list[dict[str, Any]], trees: dict[str, Path]) -> None:
    """The summary as a text table."""
    for label, tree in trees.items():
        print(f"{label}: {tree} ({git_state(tree)['commit']})")
    head = f"{'command':<10} {'fw':<3} {'tree':<4} {'wall med':>9} {'wall min':>9} {'cpu med':>9} {'cpu min':>9} {'rss MB':>7}"
    print(head)
    print("-" * len(head))
    for r in rows:
        for label in ("A", "B"):
            s = r[label]
            print(
                f"{r['command']:<10} {r['firmware']:<3} {label:<4} {s['wall_median_s']:>8.3f}s {s['wall_min_s']:>8.3f}s "
                f"{s['cpu_median_s']:>8.3f}s {s['cpu_min_s']:>8.3f}s {s['max_rss_mb']:>7.1f}"
            )
        q = r["B/A"]
        print(
            f"{r['command']:<10} {r['firmware']:<3} {'B/A':<4} {q['wall_median_s']:>9.3f} {q['wall_min_s']:>9.3f} "
            f"{q['cpu_median_s']:>9.3f} {q['cpu_min_s']:>9.3f}"
        )
    n = rows[0]["A"]["n"] if rows else 0
    print(f"({n} pairs; wall from fork to wait, CPU user+sys of the process and its children, os.wait4)")


def main(argv: list[str] | None = None) -> int:
    """Measure and print."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", type=Path, required=True, help="tree A (PYTHONPATH), the reference")
    ap.add_argument("--b", type=Path, required=True, help="tree B (PYTHONPATH), the one compared with A")
    ap.add_argument("--pairs", type=int, default=5, help="measured A B pairs per command and firmware (default 5)")
    ap.add_argument("--firmware", type=lambda s: comma_list(s, FIRMWARES), default=list(FIRMWARES), help="py,c (default both)")
    ap.add_argument("--json", action="store_true", help="print one JSON object (summary and every sample) instead of the table")
    args = ap.parse_args(argv)
    if args.pairs < 1:
        ap.error("--pairs must be at least 1")
    trees = {"A": args.a.resolve(), "B": args.b.resolve()}
    samples = run_pairs(trees, args.firmware, args.pairs, progress=not args.json)
    rows = summarize(samples)
    if args.json:
        print(
            json.dumps(
                {
                    "trees": {k: {"path": str(v), "commit": git_state(v)["commit"]} for k, v in trees.items()},
                    "pairs": args.pairs,
                    "summary": rows,
                    "samples": [asdict(s) for s in samples],
                },
                indent=1,
            )
        )
    else:
        print_table(rows, trees)
    return 0


if __name__ == "__main__":
    sys.exit(main())
