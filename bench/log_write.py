"""Benchmark: microseconds per tick of Recorder.record_tick + record_truth (the SIL logging cost).

Run: python3 bench/log_write.py [--ticks N]. Writes a real MCAP file to a temp dir.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time

from core.records import ActuatorCommand, ControllerState, DriveCommand, SensorSample, TaskTiming, TickRecord
from logs.recorder import Recorder
from plant.truth import PlantTruth


def make_ticks(n: int) -> list[tuple[TickRecord, PlantTruth]]:
    """Plausible, varying records (so compression sees realistic data)."""
    out = []
    for k in range(n):
        s = math.sin(k * 0.01)
        rec = TickRecord(
            timing=TaskTiming(k, k * 4000, 40 + k % 7, 5 if k % 25 == 0 else 0, 0),
            sensor=SensorSample(k * 4000, 600 + int(20 * s), 1000 + k // 3, 1010 + k // 3, 8100 - k % 11, 0),
            command=DriveCommand(30 if k > 1000 else 0, 0),
            actuator=ActuatorCommand(int(40 * s), int(38 * s), 1),
            state=ControllerState(*(int((i + 1) * 123457 * s) for i in range(12)), k // 100),
        )
        truth = PlantTruth(k * 4000, 0.01 * s, 0.2 * s, 0.001 * k, 0.4, 0.0, 0.0, 0.0005 * k, 0.0, 3.0 * s, 2.9 * s, 0.1, 0.1, 8.1,
                           601.5 + 1e-4 * k, False, False)
        out.append((rec, truth))
    return out


def main() -> None:
    """Time the logging of N ticks (inputs, outputs, truth, 3D frames) and print us/tick."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=30000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    samples = make_ticks(1000)
    best = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            with Recorder(path, {"nxtway.run": {"kind": "sil"}}) as rec:
                for k in range(args.ticks):
                    tick_rec, truth = samples[k % 1000]
                    time_ns = k * 4_000_000
                    rec.record_tick(tick_rec, time_ns)
                    rec.record_truth(truth, k, time_ns)
            best = min(best, time.perf_counter() - t0)
            size = os.path.getsize(path)
    us = best / args.ticks * 1e6
    print(f"log_write: {args.ticks} ticks, {us:.2f} us/tick best of {args.repeat} (record_tick + record_truth, incl. 25 Hz 3D frames, zstd, close), "
          f"{size / args.ticks:.1f} bytes/tick on disk")


if __name__ == "__main__":
    main()
