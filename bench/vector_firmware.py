"""Firmware member-ticks per second of sweep.vector.VectorFirmware at N members, against firmware_py's Firmware.tick, same run.

The inputs are one SIL run of the built-in default scenario (calibrate,
balance, drive, turn), recorded once; every member gets that stream (and,
with --mixed, its own gains), so the batch runs the real balancing path.
Filling the input arrays is not counted. Rates are per CPU second of this
process (time.process_time), so a busy shared machine does not skew them. Throughput is given separately
for the calibration ticks and the balancing ticks, and a breakdown by
section of one N says where the time goes.

Usage: python bench/vector_firmware.py [--sizes 1,100,1000,10000,100000] [--ticks 1000] [--mixed] [--profile N]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from contextlib import contextmanager

import numpy as np

from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.records import DriveCommand, Mode, SensorSample
from nxtway.run import firmware_config_for
from nxtway.scenario import default_scenario
from nxtway.sil import SilHal
from nxtway.world import CommandSchedule, World
from sweep.vector import CommandBatch, SensorBatch, VectorFirmware
from sweep.vector import balance, firmware as vector_firmware, modes

CALIBRATION_TICKS = 260  # the default window is 250 ticks: from here on every member balances


def record(ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """(sensors T x 6, commands T x 3) of the default scenario in the single-run SIL."""
    scenario = default_scenario()
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    fw = Firmware(firmware_config_for(scenario))
    sensors, commands = [], []
    for _ in range(ticks):
        rec = fw.tick(hal)
        sensors.append(rec.sensor.values())
        commands.append(rec.command.values())
    return np.array(sensors, dtype=np.int64), np.array(commands, dtype=np.int64)


class _ListHal:
    def __init__(self, sensors: np.ndarray, commands: np.ndarray):
        self.s = [SensorSample(*map(int, r)) for r in sensors]
        self.c = [DriveCommand(*map(int, r)) for r in commands]
        self.i = 0

    def read_sensors(self) -> SensorSample:
        return self.s[self.i]

    def read_command(self) -> DriveCommand:
        return self.c[self.i]

    def write_actuators(self, command) -> None:
        self.i += 1

    def now_us(self) -> int:
        return 0


def single_ticks_per_s(sensors: np.ndarray, commands: np.ndarray) -> tuple[float, float]:
    """firmware_py Firmware.tick per CPU second: (calibration ticks, balancing ticks)."""
    fw = Firmware()
    hal = _ListHal(sensors, commands)
    clock = time.process_time
    t0 = clock()
    for _ in range(CALIBRATION_TICKS):
        fw.tick(hal)
    t1 = clock()
    for _ in range(len(sensors) - CALIBRATION_TICKS):
        fw.tick(hal)
    t2 = clock()
    assert fw.mode == Mode.BALANCING
    return CALIBRATION_TICKS / (t1 - t0), (len(sensors) - CALIBRATION_TICKS) / (t2 - t1)


def configs(n: int, mixed: bool) -> list[FirmwareConfig]:
    """N configs: all the default, or each with its own k_f and k_i (scaled 0.9 .. 1.1)."""
    base = FirmwareConfig()
    if not mixed:
        return [base] * n
    scale = np.linspace(0.9, 1.1, n) if n > 1 else np.ones(1)
    return [dataclasses.replace(base, k_f=tuple(float(s) * k for k in base.k_f), k_i=float(s) * base.k_i) for s in scale]


def vector_run(n: int, sensors: np.ndarray, commands: np.ndarray, mixed: bool) -> tuple[float, float, VectorFirmware]:
    """VectorFirmware member-ticks per CPU second at n members: (calibration ticks, balancing ticks)."""
    vf = VectorFirmware(configs(n, mixed), check_inputs=False)  # the inputs are a recorded SIL run
    sb = SensorBatch(*(np.zeros(n, dtype=np.int64) for _ in range(5)))
    cb = CommandBatch(*(np.zeros(n, dtype=np.int64) for _ in range(3)))
    fields = (sb.gyro_adc, sb.enc_l_deg, sb.enc_r_deg, sb.battery_mv, sb.status)
    spent = [0.0, 0.0]
    clock = time.process_time  # CPU time: the machine is shared, wall time measures the neighbours
    for t in range(len(sensors)):
        row = sensors[t]
        for k, arr in enumerate(fields):
            arr.fill(row[k + 1])
        cmd = commands[t]
        cb.forward.fill(cmd[0])
        cb.turn.fill(cmd[1])
        cb.stop.fill(cmd[2])
        t0 = clock()
        vf.tick(sb, cb)
        spent[t >= CALIBRATION_TICKS] += clock() - t0
    assert (vf.mode == int(Mode.BALANCING)).all()
    return n * CALIBRATION_TICKS / spent[0], n * (len(sensors) - CALIBRATION_TICKS) / spent[1], vf


# the sections of a tick, as the functions that run them
SECTIONS = (("balance pass (encoders, core step, drift tracker, range check)", balance, "_pass"),
            ("commit (seen ranges, state, fall checks)", balance, "_commit"),
            ("calibration", modes, "calibrate"),
            ("supervisor (battery filter, cutoff)", modes, "supervise"))


@contextmanager
def _timed_sections(spent: dict[str, float]):
    """Accumulate CPU time per section while the block runs (each section's function wrapped, restored after)."""
    saved = []
    for label, module, name in SECTIONS:
        original = getattr(module, name)

        def timed(*a, _original=original, _label=label, **k):
            t0 = time.process_time()
            try:
                return _original(*a, **k)
            finally:
                spent[_label] = spent.get(_label, 0.0) + time.process_time() - t0

        saved.append((module, name, original))
        setattr(module, name, timed)
    try:
        yield
    finally:
        for module, name, original in saved:
            setattr(module, name, original)


def breakdown(n: int, sensors: np.ndarray, commands: np.ndarray, mixed: bool) -> None:
    """Print where the CPU time of a run at n members goes."""
    spent: dict[str, float] = {}
    vf = VectorFirmware(configs(n, mixed), check_inputs=False)
    sb = SensorBatch(*(np.zeros(n, dtype=np.int64) for _ in range(5)))
    cb = CommandBatch(*(np.zeros(n, dtype=np.int64) for _ in range(3)))
    fields = (sb.gyro_adc, sb.enc_l_deg, sb.enc_r_deg, sb.battery_mv, sb.status)
    total = 0.0
    with _timed_sections(spent):
        assert vector_firmware.balance is balance
        for t in range(len(sensors)):
            for k, arr in enumerate(fields):
                arr.fill(sensors[t][k + 1])
            cb.forward.fill(commands[t][0])
            cb.turn.fill(commands[t][1])
            cb.stop.fill(commands[t][2])
            t0 = time.process_time()
            vf.tick(sb, cb)
            total += time.process_time() - t0
    print(f"\nwhere the time goes at N = {n}, {len(sensors)} ticks ({CALIBRATION_TICKS} calibrating): {total:.2f} CPU s, "
          f"{n * len(sensors) / total:,.0f} member-ticks/s")
    rest = total - sum(spent.values())
    for label, seconds in list(spent.items()) + [("scheduler, masks, events, outputs", rest)]:
        print(f"  {seconds / total:6.1%}  {seconds / len(sensors) * 1e3:7.3f} ms/tick  {label}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,100,1000,10000,100000")
    ap.add_argument("--ticks", type=int, default=1000, help="ticks per size (the first 260 calibrate)")
    ap.add_argument("--mixed", action="store_true", help="every member its own gains (per-member parameter arrays)")
    ap.add_argument("--profile", type=int, default=10000, help="members of the run whose time is broken down by section (0: none)")
    args = ap.parse_args()
    sensors, commands = record(args.ticks)
    cal1, bal1 = single_ticks_per_s(sensors, commands)
    print(f"firmware_py Firmware.tick: {cal1:,.0f} ticks/s calibrating, {bal1:,.0f} ticks/s balancing (one instance)")
    print(f"{'N':>8} {'calibrating':>14} {'balancing':>14} {'x firmware_py':>14}   member-ticks/s, {'mixed' if args.mixed else 'uniform'} configs")
    for n in (int(s) for s in args.sizes.split(",")):
        ticks = args.ticks if n <= 10000 else max(CALIBRATION_TICKS + 100, args.ticks // 3)
        cal, bal, _ = vector_run(n, sensors[:ticks], commands[:ticks], args.mixed)
        print(f"{n:>8} {cal:>14,.0f} {bal:>14,.0f} {bal / bal1:>14.1f}")
    if args.profile:
        breakdown(args.profile, sensors, commands, args.mixed)


if __name__ == "__main__":
    main()
