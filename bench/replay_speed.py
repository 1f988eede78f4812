"""Benchmark: replay of a 10-minute SIL log; prints the real-time factor (target >= 100x).

Run: python3 bench/replay_speed.py [--log LOG.mcap] [--minutes 10]. Without --log it first
records the default scenario for that long with `sim.sil.run_scenario` (full logging).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from logs.reader import LogReader
from sim.replay import replay_log


def record(path: str, minutes: float) -> None:
    """Record the default scenario for `minutes` of simulated time."""
    from sim.scenario import default_scenario
    from sim.sil import run_scenario

    scenario = default_scenario().with_run_overrides(minutes * 60.0, None)
    result = run_scenario(scenario, path)
    print(f"recorded {result.ticks} ticks ({result.sim_time_s:.0f} s simulated) in {result.wall_time_s:.1f} s: {path}")


def main() -> None:
    """Record (if needed) and replay a long log; print the replay's real-time factor and the reading share."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--log", help="an existing log to replay")
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.log or os.path.join(tmp, "long.mcap")
        if not args.log:
            record(path, args.minutes)
        t0 = time.perf_counter()
        with LogReader(path) as reader:
            n_read = sum(1 for _ in reader.tick_payloads())
        read_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        report = replay_log(path)
        replay_s = time.perf_counter() - t0
    sim_s = report.ticks * 0.004
    print(f"replay: {report.ticks} ticks ({sim_s:.0f} s simulated) in {replay_s:.2f} s wall = {sim_s / replay_s:.0f}x real time, "
          f"identical={report.identical}; reading alone {read_s:.2f} s ({read_s / max(n_read, 1) * 1e6:.1f} us/tick), "
          f"firmware + compare {(replay_s - read_s) / max(report.ticks, 1) * 1e6:.1f} us/tick")


if __name__ == "__main__":
    main()
