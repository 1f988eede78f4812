"""The C firmware's speed against firmware_py's, measured in the same run (issue 14).

1. Cost per tick on a recorded 20 s balancing/driving sequence (bench/firmware_tick.py's), in-memory HAL, no plant,
   no logging: firmware_py's Firmware.tick; firmware_c's CFirmware.tick (the C calls through cffi plus building the
   TickRecord, the interface every runner uses); and the bare C calls through cffi (nxf_balance_args, nxf_supervise
   when due, nxf_finish with the outputs), which is "the C firmware including the call".
2. SIL real-time factor of the default scenario (plant, firmware, MCAP logging) with each, runs interleaved.

Both firmwares' outputs are checked identical on the sequence first. Usage:
    python3 bench/firmware_c_speed.py [--passes 10] [--duration 60] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.records import DriveCommand, Mode
from nxtway.run import make_firmware
from nxtway.scenario import default_scenario
from nxtway.sil import run_scenario
from plant.sim import Plant
from plant_hal import PlantHal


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


def _per_tick_us(make, samples, commands, passes: int) -> list[float]:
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


def _bare_c_per_tick_us(samples, commands, passes: int) -> list[float]:
    """The C calls alone: the inputs as plain ints (unpacked beforehand), the outputs into a C array, nothing built."""
    from firmware_c.build import load

    lib, ffi = load().lib, load().ffi
    rows = [(s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status, c.forward, c.turn, c.stop) for s, c in zip(samples, commands)]
    out = []
    for _ in range(passes):
        fw = make_firmware(FirmwareConfig(), "c")._fw
        res = ffi.new("int64_t[]", lib.NXF_N_OUT)
        balance, supervise, finish = lib.nxf_balance_args, lib.nxf_supervise, lib.nxf_finish
        t0 = time.perf_counter()
        for row in rows:
            balance(fw, *row)
            if fw.supervisor_due:
                supervise(fw)
            finish(fw, 0, 0, res)
        out.append((time.perf_counter() - t0) / len(rows) * 1e6)
        assert res[2] == int(Mode.BALANCING)
    return sorted(out)


def _loop_overhead_us(samples, commands, passes: int) -> float:
    """The Python loop of _bare_c_per_tick_us with no call in it (subtracted from nothing: reported alongside)."""
    rows = [(s.gyro_adc,) for s in samples]
    best = float("inf")
    for _ in range(passes):
        t0 = time.perf_counter()
        for row in rows:
            pass
        best = min(best, (time.perf_counter() - t0) / len(rows) * 1e6)
    return best


def _stats(name: str, values: list[float]) -> str:
    return f"{name}: best {values[0]:.3f} us, median {values[len(values) // 2]:.3f} us per tick"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of the SIL runs")
    ap.add_argument("--repeat", type=int, default=3, help="SIL runs per implementation (interleaved; best taken)")
    args = ap.parse_args()

    hal = PlantHal(Plant(seed=1), _drive)
    py = Firmware()
    recs = [py.tick(hal) for _ in range(5000)]
    samples = [r.sensor for r in recs]
    commands = [r.command for r in recs]
    c = make_firmware(FirmwareConfig(), "c")
    mem = _MemHal(samples, commands)
    for k, r in enumerate(recs):  # the same outputs (the in-memory HAL's clock reads 0: the timing differs from the recording's)
        rc = c.tick(mem)
        assert (rc.actuator, rc.state, rc.events) == (r.actuator, r.state, r.events), f"tick {k}: the C firmware differs"
    balancing = sum(r.actuator.mode == Mode.BALANCING for r in recs)
    print(f"recorded sequence: {len(samples)} ticks ({balancing} balancing), identical records with both firmwares")

    py_us = _per_tick_us(Firmware, samples, commands, args.passes)
    c_us = _per_tick_us(lambda: make_firmware(FirmwareConfig(), "c"), samples, commands, args.passes)
    bare_us = _bare_c_per_tick_us(samples, commands, args.passes)
    print(_stats("firmware_py Firmware.tick       ", py_us))
    print(_stats("firmware_c  CFirmware.tick      ", c_us))
    print(_stats("firmware_c  bare C calls (cffi) ", bare_us))
    print(f"  (the empty Python loop around the bare calls: {_loop_overhead_us(samples, commands, args.passes):.3f} us per tick)")
    print(f"  CFirmware.tick / Firmware.tick: {c_us[0] / py_us[0]:.2f} (best against best)")

    scenario = default_scenario().with_run_overrides(duration_s=args.duration)
    sim_s = scenario.ticks * 0.004
    times: dict[str, list[float]] = {"py": [], "c": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            for impl in ("py", "c"):
                t0 = time.perf_counter()
                run_scenario(scenario, Path(tmp) / f"{impl}.mcap", implementation=impl)
                times[impl].append(time.perf_counter() - t0)
    for impl in ("py", "c"):
        best = min(times[impl])
        print(f"SIL default scenario {args.duration:g} s with --firmware {impl}: best {best:.2f} s of {args.repeat} "
              f"({sim_s / best:.0f}x real time)")
    print(f"  SIL speed-up with the C firmware: {min(times['py']) / min(times['c']):.2f}x")


if __name__ == "__main__":
    main()
