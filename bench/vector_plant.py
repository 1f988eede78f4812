"""Member-ticks per second of the vector plant (sweep.vector.world.VectorWorld) at N members, against the scalar World, same run.

Open loop: every member (own seed) gets the PWM and mode of one SIL run of
the built-in default scenario, so the batch runs the real held, balancing
and driving path; the scalar World is driven by the same sequence
(read_sensors + apply = Plant.read_sensors + Plant.step and the events).
Closed loop: VectorFirmware + VectorWorld, the vector engine's tick, split
into firmware and plant. Rates are per CPU second of the process
(time.process_time), so a busy shared machine skews them less; --workers 2
runs the closed loop in 2 processes at once and gives robot-ticks per wall
second of the pair. A breakdown by section says where the plant's time goes.

The timed ticks follow an untimed warm-up (the calibration window, where the
robots are held and the body is not integrated).

Usage: python bench/vector_plant.py [--sizes 1,1000,10000,100000] [--ticks 1250] [--warmup 260] [--workers 1] [--mixed]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import time
from contextlib import contextmanager

import numpy as np

from firmware_py.firmware import Firmware
from firmware_py.records import ActuatorCommand
from nxtway.run import firmware_config_for
from nxtway.scenario import Scenario, default_scenario
from nxtway.sil import SilHal
from nxtway.world import CommandSchedule, World
from sweep.vector import VectorFirmware
from sweep.vector import plant as vector_plant
from sweep.vector import sensors as vector_sensors
from sweep.vector.world import VectorWorld


def record(scenario: Scenario, ticks: int) -> tuple[np.ndarray, float]:
    """(T x 3 pwm_l, pwm_r, mode) of the scenario in the single-run SIL, and its CPU seconds per tick."""
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    fw = Firmware(firmware_config_for(scenario))
    out = np.empty((ticks, 3), dtype=np.int64)
    t0 = time.process_time()
    for t in range(ticks):
        a = fw.tick(hal).actuator
        out[t] = (a.pwm_l, a.pwm_r, a.mode)
    return out, (time.process_time() - t0) / ticks


def scalar_world(scenario: Scenario, actuators: np.ndarray) -> float:
    """CPU seconds per tick of World.read_sensors + World.apply driven by the recorded actuators."""
    world = World(scenario)
    commands = [ActuatorCommand(*map(int, a)) for a in actuators]
    t0 = time.process_time()
    for c in commands:
        world.read_sensors()
        world.apply(c)
    return (time.process_time() - t0) / len(commands)


def members(n: int, mixed: bool) -> list[Scenario]:
    """n members of the default scenario, each its own seed; mixed: battery and payload drawn too."""
    base = default_scenario()
    rng = np.random.default_rng(13)
    out = []
    for i in range(n):
        changes = {"seed": i}
        if mixed:
            changes["battery"] = {**base.battery, "initial_mv": float(rng.uniform(7200.0, 8200.0))}
            changes["robot"] = {**base.robot, "M": float(rng.uniform(0.5, 0.8))}
        out.append(dataclasses.replace(base, **changes))
    return out


class Sections:
    """CPU time spent inside some functions, by name, while installed."""

    def __init__(self) -> None:
        self.cpu_s: dict[str, float] = {}

    @contextmanager
    def installed(self, targets: list[tuple[object, str, str]]):
        saved = []
        for owner, attr, name in targets:
            fn = getattr(owner, attr)
            saved.append((owner, attr, fn))

            def timed(*a, _fn=fn, _name=name, **k):
                t0 = time.process_time()
                try:
                    return _fn(*a, **k)
                finally:
                    self.cpu_s[_name] = self.cpu_s.get(_name, 0.0) + time.process_time() - t0
            setattr(owner, attr, timed)
        try:
            yield self
        finally:
            for owner, attr, fn in saved:
                setattr(owner, attr, fn)


def open_loop(n: int, actuators: np.ndarray, sections: bool, warmup: int) -> dict[str, float]:
    """Per member-tick CPU ns of VectorWorld(n members) driven by the recorded actuators (all members the same PWM),
    timed after the first `warmup` ticks (calibration: held robots cost less)."""
    t0 = time.process_time()
    world = VectorWorld(members(n, False))
    setup_s = time.process_time() - t0
    pwm_l = [np.full(n, a[0], dtype=np.int64) for a in actuators]
    pwm_r = [np.full(n, a[1], dtype=np.int64) for a in actuators]
    mode = [np.full(n, a[2], dtype=np.int64) for a in actuators]
    for t in range(warmup):
        world.read_sensors()
        world.commands()
        world.apply(pwm_l[t], pwm_r[t], mode[t])
    sec = Sections()
    targets = [(vector_plant, "rk4", "rk4"), (vector_sensors.VectorSensors, "read", "sensors.read")] if sections else []
    with sec.installed(targets):
        t0 = time.process_time()
        for t in range(warmup, len(actuators)):
            world.read_sensors()
            world.commands()
            world.apply(pwm_l[t], pwm_r[t], mode[t])
        total = time.process_time() - t0
    per = 1e9 / (n * (len(actuators) - warmup))
    out = {"setup_us_per_member": setup_s / n * 1e6, "plant_ns": total * per}
    out.update({f"{k}_ns": v * per for k, v in sec.cpu_s.items()})
    return out


def closed_loop(n: int, ticks: int, mixed: bool, warmup: int) -> dict[str, float]:
    """Per member-tick CPU ns of VectorFirmware + VectorWorld (n members), split firmware / plant, after `warmup` ticks."""
    scenarios = members(n, mixed)
    world = VectorWorld(scenarios)
    fw = VectorFirmware([firmware_config_for(s) for s in scenarios])
    for _ in range(warmup):
        out = fw.tick(world.read_sensors(), world.commands())
        world.apply(out.pwm_l, out.pwm_r, out.mode)
    fw_s = plant_s = 0.0
    w0 = time.perf_counter()
    for _ in range(ticks - warmup):
        t0 = time.process_time()
        s = world.read_sensors()
        c = world.commands()
        t1 = time.process_time()
        out = fw.tick(s, c)
        t2 = time.process_time()
        world.apply(out.pwm_l, out.pwm_r, out.mode)
        t3 = time.process_time()
        fw_s += t2 - t1
        plant_s += (t1 - t0) + (t3 - t2)
    wall = time.perf_counter() - w0
    per = 1e9 / (n * (ticks - warmup))
    return {"firmware_ns": fw_s * per, "plant_ns": plant_s * per, "wall_s": wall, "member_ticks": n * (ticks - warmup)}


def _closed_loop_job(args: tuple[int, int, bool, int]) -> dict[str, float]:
    return closed_loop(*args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,1000,10000,100000")
    ap.add_argument("--ticks", type=int, default=1250, help="ticks per size, warm-up included")
    ap.add_argument("--warmup", type=int, default=260, help="untimed first ticks (the default calibration window, robots held)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--mixed", action="store_true", help="closed loop with battery and payload drawn per member")
    args = ap.parse_args()
    scenario = default_scenario()
    actuators, sil_s = record(scenario, args.ticks)
    scalar_s = scalar_world(scenario, actuators)
    from sweep.vector import ckernel

    print(f"vector plant kernels: {'c' if ckernel.selected() is not None else 'numpy'} (NXTWAY_VECTOR_KERNELS=c|numpy;"
          " with c, the body's step is one C call: the rk4 column stays 0)")
    print(f"scalar SIL (firmware_py + World): {sil_s * 1e6:.1f} us/tick = {1 / sil_s:,.0f} ticks/s")
    print(f"scalar World.read_sensors + apply (Plant.read_sensors + step): {scalar_s * 1e6:.1f} us/tick = {1 / scalar_s:,.0f} ticks/s")
    print(f"{'N':>8} {'setup us/m':>10} {'plant ns/mt':>11} {'rk4':>7} {'sensors':>8} {'plant mt/s':>12} {'x scalar':>8} |"
          f" {'closed: fw ns':>13} {'plant ns':>9} {'robot-ticks/s':>14}")
    for n in (int(s) for s in args.sizes.split(",")):
        ticks = args.ticks if n <= 10_000 else args.warmup + max(100, (args.ticks - args.warmup) // 4)
        o = open_loop(n, actuators[:ticks], True, args.warmup)
        c = closed_loop(n, ticks, args.mixed, args.warmup)
        rate = 1e9 / o["plant_ns"]
        print(f"{n:>8} {o['setup_us_per_member']:>10.0f} {o['plant_ns']:>11.0f} {o.get('rk4_ns', 0):>7.0f} {o.get('sensors.read_ns', 0):>8.0f}"
              f" {rate:>12,.0f} {rate * scalar_s:>8.0f} | {c['firmware_ns']:>13.0f} {c['plant_ns']:>9.0f}"
              f" {1e9 / (c['firmware_ns'] + c['plant_ns']):>14,.0f}")
    if args.workers > 1:
        n = int(args.sizes.split(",")[-1])
        ticks = args.ticks if n <= 10_000 else args.warmup + max(100, (args.ticks - args.warmup) // 4)
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            w0 = time.perf_counter()
            results = pool.map(_closed_loop_job, [(n, ticks, args.mixed, args.warmup)] * args.workers)
            wall = time.perf_counter() - w0
        total = sum(r["member_ticks"] for r in results)
        loops = sum(r["member_ticks"] / r["wall_s"] for r in results)
        print(f"{args.workers} workers x {n} members x {ticks - args.warmup} timed ticks: {loops:,.0f} robot-ticks per wall second"
              f" in the timed loops together ({total / wall:,.0f} counting set-up and warm-up in the pair's wall time)")


if __name__ == "__main__":
    main()
