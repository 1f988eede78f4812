"""Cost of one Firmware.tick on this machine, with a trivial in-memory HAL (no plant, no logging).

Replays a balancing/driving sequence recorded once from plant.sim.Plant, so
the firmware runs its real balancing path (balance task every tick, the
supervisor every 25th). Usage: python3 bench/firmware_tick.py [passes]
"""

from __future__ import annotations

import sys
import time

from plant_hal import PlantHal

from core.records import DriveCommand, Mode
from firmware_py.firmware import Firmware
from plant.sim import Plant


def _drive(tick: int) -> DriveCommand:
    return DriveCommand(50 if 1000 < tick < 3000 else 0, 30 if 3500 < tick < 4500 else 0)


class _MemHal:
    __slots__ = ("samples", "commands", "i", "n")

    def __init__(self, samples, commands):
        self.samples, self.commands, self.i, self.n = samples, commands, 0, len(samples)

    def read_sensors(self):
        return self.samples[self.i]

    def read_command(self):
        return self.commands[self.i]

    def write_actuators(self, cmd):
        self.i = (self.i + 1) % self.n

    def now_us(self):
        return 0


def per_tick_us(make, samples, commands, passes: int) -> list[float]:
    """us per tick of a firmware made by make(), replaying the recorded inputs from memory, each pass; sorted."""
    out = []
    for _ in range(passes):
        fw = make()
        hal = _MemHal(samples, commands)
        tick = fw.tick
        t0 = time.perf_counter()
        for _ in range(len(samples)):
            tick(hal)
        out.append((time.perf_counter() - t0) / len(samples) * 1e6)
        assert fw.mode == Mode.BALANCING
    return sorted(out)


def main(passes: int) -> None:
    fw = Firmware()
    hal = PlantHal(Plant(seed=1), _drive)
    recs = [fw.tick(hal) for _ in range(5000)]
    samples = [r.sensor for r in recs]
    commands = [r.command for r in recs]
    balancing = sum(r.actuator.mode == Mode.BALANCING for r in recs)
    per_tick = per_tick_us(Firmware, samples, commands, passes)
    print(f"Firmware.tick, in-memory HAL, {len(samples)} ticks ({balancing} balancing) x {passes} passes: "
          f"best {per_tick[0]:.2f} us, median {per_tick[len(per_tick) // 2]:.2f} us per tick")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
