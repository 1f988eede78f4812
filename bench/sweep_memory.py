"""Peak memory of `nxtway sweep` against the number of members: the main process must stay flat (members made per chunk, rows streamed).

Runs a sweep of a tiny scenario (default 0.1 s, one random axis and a seed
per member) at each size in a child process, samples the process tree's
VmHWM (peak RSS) from /proc, and prints the main process's peak and the
largest worker's peak per size.

    python bench/sweep_memory.py                      # 10,000 and 100,000 members
    python bench/sweep_memory.py --members 1000 10000 --workers 2 --duration 0.1
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SWEEP = """
name = "memory"
members = {members}
seed = 1
[base]
duration_s = {duration}
[[vary]]
key = "battery.initial_mv"
uniform = [6500.0, 8500.0]
[[vary]]
key = "seed"
per_member = true
"""


def _status_kb(pid: int, field: str) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                children = (task / "children").read_text().split()
                found.extend(int(c) for c in children)
                todo.extend(int(c) for c in children)
        except OSError:
            continue
    return found


def measure(members: int, duration_s: float, workers: int, chunk: int | None, engine: str | None = None) -> dict:
    """Run one sweep; the main process's and the largest worker's peak RSS (MiB), and the sweep's summary."""
    with tempfile.TemporaryDirectory() as folder:
        sweep = Path(folder) / "memory.toml"
        sweep.write_text(SWEEP.format(members=members, duration=duration_s))
        cmd = [sys.executable, "-m", "nxtway.cli", "sweep", str(sweep), "--out", str(Path(folder) / "out"), "--workers", str(workers), "--json"]
        if chunk:
            cmd += ["--chunk", str(chunk)]
        if engine:
            cmd += ["--engine", engine]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        main_peak, worker_peak = 0, 0
        while proc.poll() is None:
            main_peak = max(main_peak, _status_kb(proc.pid, "VmHWM") or 0)
            for child in _descendants(proc.pid):
                worker_peak = max(worker_peak, _status_kb(child, "VmHWM") or 0)
            time.sleep(0.2)
        stdout, stderr = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"sweep of {members} members failed ({proc.returncode}): {stderr}")
        summary = json.loads(stdout)
        return {"members": members, "main_peak_mib": round(main_peak / 1024, 1), "worker_peak_mib": round(worker_peak / 1024, 1),
                "wall_s": round(time.perf_counter() - t0, 1), "robot_ticks_per_s": summary["robot_ticks_per_s"]}


def main() -> None:
    """Measure each size and print one line per size (and the growth from the first)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, nargs="+", default=[10_000, 100_000])
    parser.add_argument("--duration", type=float, default=0.1, help="each member's run, seconds")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--chunk", type=int, help="members per chunk (default: the command's)")
    parser.add_argument("--engine", help="vector, process or dask (default: the command's, vector)")
    args = parser.parse_args()
    results = [measure(n, args.duration, args.workers, args.chunk, args.engine) for n in args.members]
    for r in results:
        print(f"{r['members']:>9} members: main process peak RSS {r['main_peak_mib']:7.1f} MiB, largest worker {r['worker_peak_mib']:7.1f} MiB, "
              f"{r['wall_s']:7.1f} s, {r['robot_ticks_per_s']:.0f} robot-ticks/s")
    first, last = results[0], results[-1]
    print(f"main process: {last['main_peak_mib'] - first['main_peak_mib']:+.1f} MiB from {first['members']} to {last['members']} members")


if __name__ == "__main__":
    main()
