"""SIL speed: the default scenario for 60 s of simulated time with full logging.

Prints the real-time factor of an uninstrumented run (best of --repeat), then
the time split between plant, firmware and logging from an instrumented run
(the instrumentation itself adds ~0.3 us per timed call).

    python3 bench/sil_speed.py [--duration 60] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from firmware_py.firmware import Firmware
from logs.recorder import Recorder
from sim import world as world_module
from sim.scenario import default_scenario
from sim.sil import run_scenario


class _Timer:
    """Wraps a callable and adds up the wall time spent in it."""

    def __init__(self, fn):
        self.fn = fn
        self.total_s = 0.0

    def __call__(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.total_s += time.perf_counter() - t


def _instrumented_split(scenario, path: Path) -> dict[str, float]:
    """Time plant, firmware and logging by wrapping their entry points for one run."""
    timers: dict[str, list[_Timer]] = {"plant": [], "firmware_tick_incl_plant_io": [], "logging": []}
    originals = (world_module.World.read_sensors, world_module.World.apply, world_module.World.truth, Firmware.tick, Recorder.record_tick,
                 Recorder.record_truth)

    def wrap(cls, name, group):
        timer = _Timer(getattr(cls, name))
        timers[group].append(timer)
        setattr(cls, name, lambda self, *a, _t=timer, **k: _t(self, *a, **k))

    try:
        for name in ("read_sensors", "apply", "truth"):
            wrap(world_module.World, name, "plant")
        wrap(Firmware, "tick", "firmware_tick_incl_plant_io")
        wrap(Recorder, "record_tick", "logging")
        wrap(Recorder, "record_truth", "logging")
        t0 = time.perf_counter()
        run_scenario(scenario, path)
        total_s = time.perf_counter() - t0
    finally:
        (world_module.World.read_sensors, world_module.World.apply, world_module.World.truth, Firmware.tick, Recorder.record_tick,
         Recorder.record_truth) = originals
    plant_s = sum(t.total_s for t in timers["plant"])
    plant_io_in_tick_s = timers["plant"][0].total_s + timers["plant"][1].total_s  # read_sensors and apply run inside Firmware.tick
    firmware_s = sum(t.total_s for t in timers["firmware_tick_incl_plant_io"]) - plant_io_in_tick_s
    logging_s = sum(t.total_s for t in timers["logging"])
    return {"total": total_s, "plant": plant_s, "firmware": firmware_s, "logging": logging_s, "other": total_s - plant_s - firmware_s - logging_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    scenario = default_scenario().with_run_overrides(duration_s=args.duration)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        best = min(run_scenario(scenario, path).wall_time_s for _ in range(args.repeat))
        size_mb = path.stat().st_size / 1e6
        split = _instrumented_split(scenario, path)
    ticks = scenario.ticks
    print(f"default scenario, {args.duration:.0f} s simulated, {ticks} ticks, full logging ({size_mb:.1f} MB log)")
    print(f"real-time factor: {args.duration / best:.1f}x  ({best * 1e6 / ticks:.1f} us per 4 ms tick, best of {args.repeat})")
    print("split (instrumented run, us per tick):")
    for name in ("plant", "firmware", "logging", "other"):
        print(f"  {name:9s} {split[name] * 1e6 / ticks:6.1f} us  ({100 * split[name] / split['total']:4.1f}%)")


if __name__ == "__main__":
    main()
