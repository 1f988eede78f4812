"""Robot-ticks per second of the vector sweep engine (sim.batch.engine.run_batch) at N members, 1 and 2 workers, against the single-run SIL, same run.

What runs:
- the baseline: the single-run SIL, `sim.sil.run_scenario(scenario, None)`
  (no log) on the built-in default scenario (its 20 s; "x single" is against
  this) and cut to --duration-s (for reference: run set-up weighs more in a
  short run), each best of --repeat;
- `run_batch` on N members of (a) `default`: the default scenario with a seed
  per member, and (b) `mixed`: a sweep file (parsed by sweep.spec, members made
  by sweep.members as `nxtway sweep` makes them) on the default scenario plus a
  push, varying the battery, the payload (robot.M), the push force, k_f and k_i
  (scaled 0.7 .. 1.3) and the seed;
- with 1 worker (one process) and 2 workers (two batches of N members each, in
  2 processes started together behind a barrier): robot-ticks per wall second
  of the pair (total ticks over the span from the first start to the last end)
  and per CPU second (total ticks over the CPU seconds of both);
- one instrumented 1-worker run (--split-size, `default` members) that says
  where the time goes: batch set-up (VectorWorld, CVectorFirmware, VectorMetrics
  made from the scenarios), firmware (CVectorFirmware.tick), plant/world
  (VectorWorld.read_sensors, commands, apply), metrics (VectorMetrics.update),
  whole ticks in C (sim.batch.fused: sensors, firmware, metrics, plant and
  battery of every member for the ticks between events, one C call; the
  firmware, plant and metrics lines are then the ticks run step by step),
  leaving (members that end: CVectorFirmware.finish, judge, run_result,
  VectorMetrics.keep, VectorWorld.finish) and the rest of run_batch's loop.

- with --sweep-members N, the whole command end to end: `nxtway sweep` of N
  members of the default scenario (cut to --duration-s, a seed per member)
  with --engine vector and 1 and 2 workers, its own --json figure
  (robot_ticks_per_s: all ticks over the sweep's wall time, so it counts what
  run_batch does not: making each member's scenario, starting the workers,
  the results table). This is the figure a user sees.

Every measurement runs in a fresh process (spawn), so the peak RSS
(getrusage ru_maxrss) is that size's own, scenarios included. Making the
members (parsing N scenarios) is set-up and is not timed; it is reported per
member. A run is the whole scenario, calibration included: the default
scenario's firmware calibrates for its first 1.0 s (250 ticks) with the robot
held still by the operator (the body is not integrated, so those ticks are
cheaper), releases it at 1.0 s and balances from then on; its first drive
command is at 4 s. The default --duration-s of 2 s is thus half held, half
balancing (commands after the end are dropped), and keeps 100,000 members
within a few minutes; the full 20 s would take ten times as long.

The issue's target (issue 13): 10,000,000 robot-ticks per second with 2
workers on this 2-core machine, about 300 times the single-run SIL.

The vector engine is the C engine (sim/batch/csrc); the first line says
how wide its loops over members run here.

Usage: python bench/sweep_speed.py [--sizes 1000,10000,100000] [--duration-s 2] [--kinds default,mixed] [--split-size N]
       [--repeat 3] [--no-workers2] [--sweep-members N] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import os
import resource
import subprocess
import sys
import tempfile
import time
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from sim.scenario import Scenario, default_scenario
from sim.sil import run_scenario

TARGET = 10_000_000  # robot-ticks per second with 2 workers (issue 13)


def default_members(n: int, duration_s: float) -> list[Scenario]:
    """n members of the default scenario cut to duration_s, member i with seed i."""
    base = default_scenario().with_run_overrides(duration_s=duration_s)
    return [dataclasses.replace(base, seed=i) for i in range(n)]


def default_base(duration_s: float) -> dict[str, Any]:
    """The default scenario's tables cut to duration_s (its drive commands after the end dropped), as a sweep's inline base."""
    base = tomllib.loads(resources.files("sim").joinpath("default_scenario.toml").read_text(encoding="utf-8"))
    base["duration_s"] = duration_s
    base["commands"] = [c for c in base.get("commands", []) if c["t_s"] <= duration_s]
    return base


def mixed_sweep_text(n: int, duration_s: float) -> str:
    """A sweep file of n members: the default scenario (cut to duration_s) with a push, battery, payload, push force, gains, seed varied."""
    from sim import tomlw

    base = default_base(duration_s)
    base["disturbances"] = [{"kind": "push", "t_s": round(min(1.5, 0.75 * duration_s), 3), "duration_s": 0.1, "force_n": 2.0}]
    data = {
        "name": "bench-mixed", "members": n, "seed": 13, "base": base,
        "vary": [
            {"key": "battery.initial_mv", "uniform": [6500.0, 8500.0]},
            {"key": "robot.M", "uniform": [0.5, 1.0]},
            {"key": "disturbances.0.force_n", "uniform": [0.0, 6.0]},
            {"key": "firmware.k_f", "scale": {"uniform": [0.7, 1.3]}},
            {"key": "firmware.k_i", "scale": {"uniform": [0.7, 1.3]}},
            {"key": "seed", "per_member": True},
        ],
    }
    return tomlw.dumps(data, "bench/sweep_speed.py: the mixed sweep")


def mixed_members(n: int, duration_s: float) -> list[Scenario]:
    """The n members of the mixed sweep, made as `nxtway sweep` makes them."""
    from sweep.members import members
    from sweep.spec import parse_sweep

    spec = parse_sweep(mixed_sweep_text(n, duration_s), "<bench/sweep_speed.py mixed>")
    return [m.scenario() for m in members(spec, 0, n)]


def make_members(kind: str, n: int, duration_s: float) -> list[Scenario]:
    return default_members(n, duration_s) if kind == "default" else mixed_members(n, duration_s)


class Sections:
    """CPU seconds (time.process_time) spent inside some functions, by section, while installed (not re-entrant per section)."""

    def __init__(self) -> None:
        self.cpu_s: dict[str, float] = {}
        self._saved: list[tuple[object, str, Any]] = []

    def wrap(self, owner: object, attr: str, section: str) -> None:
        fn = getattr(owner, attr)
        self._saved.append((owner, attr, fn))

        def timed(*a, _fn=fn, **k):
            t0 = time.process_time()
            try:
                return _fn(*a, **k)
            finally:
                self.cpu_s[section] = self.cpu_s.get(section, 0.0) + time.process_time() - t0
        setattr(owner, attr, timed)

    def restore(self) -> None:
        for owner, attr, fn in reversed(self._saved):
            setattr(owner, attr, fn)
        self._saved.clear()


def _install_sections() -> Sections:
    from sim.batch import engine, fused
    from sim.batch.cfirmware import CVectorFirmware
    from sim.batch.metrics import VectorMetrics
    from sim.batch.world import VectorWorld

    sec = Sections()
    for owner, name in ((VectorWorld, "__init__"), (CVectorFirmware, "__init__"), (VectorMetrics, "__init__")):
        sec.wrap(owner, name, "batch set-up")
    sec.wrap(CVectorFirmware, "tick", "firmware")
    for name in ("read_sensors", "commands", "apply"):
        sec.wrap(VectorWorld, name, "plant")
    sec.wrap(VectorMetrics, "update", "metrics")
    sec.wrap(fused.FusedTicks, "run", "whole ticks in C")
    for owner, name in ((CVectorFirmware, "finish"), (VectorWorld, "finish"), (VectorMetrics, "keep"), (engine, "judge"), (engine, "run_result")):
        sec.wrap(owner, name, "leaving")
    return sec


def batch_job(kind: str, n: int, duration_s: float, split: bool = False, barrier: Any = None) -> dict[str, Any]:
    """Make n members, then time run_batch on them (after the barrier, if any). Runs in its own process."""
    from sim.batch.engine import Diverged, run_batch

    t0 = time.process_time()
    scenarios = make_members(kind, n, duration_s)
    setup_s = time.process_time() - t0
    sec = _install_sections() if split else None
    if barrier is not None:
        barrier.wait()
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        results = run_batch(scenarios)
    finally:
        cpu_s, w1 = time.process_time() - c0, time.perf_counter()
        if sec is not None:
            sec.restore()
    ticks = sum(r.ticks for r in results)
    return {
        "kind": kind, "members": n, "robot_ticks": ticks, "batch_ticks": max(s.ticks for s in scenarios),
        "start": w0, "end": w1, "wall_s": w1 - w0, "cpu_s": cpu_s, "setup_us_per_member": setup_s / n * 1e6,
        "passed": sum(1 for r in results if not isinstance(r, Diverged) and r.passed),
        "diverged": sum(1 for r in results if isinstance(r, Diverged)),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "sections_cpu_s": sec.cpu_s if sec is not None else None,
    }


def _child(queue: Any, args: tuple, barrier: Any) -> None:
    try:
        queue.put(batch_job(*args, barrier=barrier))
    except Exception as exc:  # noqa: BLE001 (any failure is reported to the parent instead of hanging it)
        queue.put({"error": f"{type(exc).__name__}: {exc}"})
        if barrier is not None:
            barrier.abort()


def in_processes(workers: int, kind: str, n: int, duration_s: float, split: bool = False) -> list[dict[str, Any]]:
    """batch_job in `workers` fresh processes at once (each n members), the timed runs started together."""
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    barrier = ctx.Barrier(workers) if workers > 1 else None
    procs = [ctx.Process(target=_child, args=(queue, (kind, n, duration_s, split), barrier)) for _ in range(workers)]
    for p in procs:
        p.start()
    out = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    for o in out:
        if "error" in o:
            raise SystemExit(f"{kind} x {n} members: a worker failed: {o['error']}")
    return out


def combined(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Robot-ticks per wall second (first start to last end) and per CPU second of runs that ran together."""
    ticks = sum(r["robot_ticks"] for r in runs)
    wall = max(r["end"] for r in runs) - min(r["start"] for r in runs)
    cpu = sum(r["cpu_s"] for r in runs)
    return {"workers": len(runs), "members_per_worker": runs[0]["members"], "robot_ticks": ticks, "wall_s": wall, "cpu_s": cpu,
            "per_wall_s": ticks / wall, "per_cpu_s": ticks / cpu, "peak_rss_mib": max(r["peak_rss_mib"] for r in runs),
            "setup_us_per_member": runs[0]["setup_us_per_member"], "passed": sum(r["passed"] for r in runs),
            "diverged": sum(r["diverged"] for r in runs)}


def single_run(duration_s: float | None, repeat: int) -> dict[str, Any]:
    """The single-run SIL (no log) on the default scenario (cut to duration_s unless None): best of `repeat`, wall and CPU."""
    scenario = default_scenario().with_run_overrides(duration_s=duration_s)
    best_wall = best_cpu = float("inf")
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        result = run_scenario(scenario, None)
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    ticks = result.ticks
    return {"robot_ticks": ticks, "wall_s": best_wall, "cpu_s": best_cpu, "per_wall_s": ticks / best_wall, "per_cpu_s": ticks / best_cpu,
            "us_per_tick": best_wall / ticks * 1e6}


def split_of(run: dict[str, Any]) -> dict[str, Any]:
    """The instrumented run's CPU split: % of run_batch, us per batch tick, ns per robot-tick."""
    sec = dict(run["sections_cpu_s"])
    total = run["cpu_s"]
    rows = {name: sec.get(name, 0.0) for name in ("batch set-up", "whole ticks in C", "firmware", "plant", "metrics", "leaving")}
    rows["loop (rest)"] = total - sum(rows.values())
    return {"members": run["members"], "cpu_s": total, "batch_ticks": run["batch_ticks"],
            "sections": {name: {"cpu_s": s, "percent": 100 * s / total, "us_per_batch_tick": s / run["batch_ticks"] * 1e6,
                                "ns_per_robot_tick": s / run["robot_ticks"] * 1e9} for name, s in rows.items()}}


def end_to_end(members: int, duration_s: float, workers: int) -> dict[str, Any]:
    """`nxtway sweep` of `members` default-scenario members (a seed each) with the vector engine: its --json summary."""
    from sim import tomlw

    data = {"name": "bench-default", "members": members, "seed": 1, "base": default_base(duration_s),
            "vary": [{"key": "seed", "per_member": True}]}
    with tempfile.TemporaryDirectory(prefix="sweep_speed_") as tmp:
        sweep_path = Path(tmp, "sweep.toml")
        sweep_path.write_text(tomlw.dumps(data), encoding="utf-8")
        cmd = [sys.executable, "-m", "nxtway.cli", "sweep", str(sweep_path), "--engine", "vector", "--workers", str(workers), "--json",
               "--out", str(Path(tmp, "out"))]
        done = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
        if done.returncode != 0:
            raise SystemExit(f"nxtway sweep failed ({done.returncode}): {done.stderr.strip()[-400:]}")
        return json.loads(done.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000,100000", help="members per batch, comma-separated")
    ap.add_argument("--duration-s", type=float, default=2.0, help="simulated seconds per member (the first 1.0 s is calibration, robot held)")
    ap.add_argument("--kinds", default="default,mixed", help="member sets: default (seed per member), mixed (a sweep)")
    ap.add_argument("--split-size", type=int, default=None, help="members of the instrumented run (default: the largest size up to 10,000; 0: none)")
    ap.add_argument("--repeat", type=int, default=3, help="single-run SIL: best of this many")
    ap.add_argument("--no-workers2", action="store_true", help="skip the 2-worker runs")
    ap.add_argument("--sweep-members", type=int, default=0, help="also `nxtway sweep` end to end of this many default members (0: not)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    if not sizes or any(n < 1 for n in sizes) or not set(kinds) <= {"default", "mixed"} or not kinds:
        ap.error("--sizes: positive integers; --kinds: default and/or mixed")
    split_size = args.split_size if args.split_size is not None else max([n for n in sizes if n <= 10_000] or [min(sizes)])

    from sim.batch import ckernel

    module = ckernel.load()  # what the spawned batches will use
    kernels = f"c, loops over members {module.lib.vk_lane_doubles()} doubles wide"
    single = single_run(None, args.repeat)
    single_cut = single_run(args.duration_s, args.repeat)
    rows = []
    for kind in kinds:
        for n in sizes:
            one = combined(in_processes(1, kind, n, args.duration_s))
            two = None if args.no_workers2 else combined(in_processes(2, kind, n, args.duration_s))
            rows.append({"kind": kind, "members": n, "workers1": one, "workers2": two,
                         "speedup_2_workers": two["per_wall_s"] / one["per_wall_s"] if two else None})
    split = split_of(in_processes(1, "default", split_size, args.duration_s, split=True)[0]) if split_size > 0 else None
    best2 = max((r["workers2"]["per_wall_s"] for r in rows if r["workers2"]), default=None)
    sweeps = [end_to_end(args.sweep_members, args.duration_s, w) for w in (1, 2)] if args.sweep_members > 0 else []
    out = {"kernels": kernels, "duration_s": args.duration_s, "single_run": single, "single_run_cut": single_cut, "runs": rows, "split": split,
           "target": TARGET, "best_2_workers_per_wall_s": best2, "sweep_end_to_end": sweeps}
    if args.json:
        print(json.dumps(out, indent=2))
        return

    ticks = single_cut["robot_ticks"]
    print(f"vector engine kernels: {kernels}")
    print(f"vector runs of {args.duration_s:g} s = {ticks} ticks each (the first 250 ticks, 1.0 s, are calibration, the robot held)")
    for what, s in ((f"default scenario, {single['robot_ticks']} ticks: the baseline", single), (f"cut to {ticks} ticks", single_cut)):
        print(f"single-run SIL (run_scenario, no log, best of {args.repeat}), {what}: {s['us_per_tick']:.1f} us/tick ="
              f" {s['per_wall_s']:,.0f} robot-ticks/s wall, {s['per_cpu_s']:,.0f} per CPU s")
    print()
    print(f"{'kind':>7} {'members':>8} {'make':>8} | {'1 worker /wall s':>16} {'/CPU s':>12} {'x single':>8} {'RSS MiB':>8} |"
          f" {'2 workers /wall s':>17} {'/CPU s':>12} {'x single':>8} {'RSS MiB':>8} {'1->2':>5} | {'diverged':>8}")
    print(f"{'':>7} {'':>8} {'us/memb':>8} | robot-ticks per second")
    for r in rows:
        one, two = r["workers1"], r["workers2"]
        line = (f"{r['kind']:>7} {r['members']:>8} {one['setup_us_per_member']:>8.0f} | {one['per_wall_s']:>16,.0f} {one['per_cpu_s']:>12,.0f}"
                f" {one['per_wall_s'] / single['per_wall_s']:>8.0f} {one['peak_rss_mib']:>8.0f} |")
        if two:
            line += (f" {two['per_wall_s']:>17,.0f} {two['per_cpu_s']:>12,.0f} {two['per_wall_s'] / single['per_wall_s']:>8.0f}"
                     f" {two['peak_rss_mib']:>8.0f} {r['speedup_2_workers']:>5.2f} |")
        else:
            line += f" {'-':>17} {'':>12} {'':>8} {'':>8} {'':>5} |"
        print(line + f" {one['diverged']:>8}")
    print("(2 workers: two batches of N members each in 2 processes at once; /wall s = the pair's ticks over its wall time;"
          " x single = against the single-run SIL's wall rate; RSS = one process's peak;"
          "\n make = making one member's Scenario, untimed; diverged = members whose plant diverged, 1 worker)")
    if split:
        print()
        print(f"where the time goes: default x {split['members']} members, {split['batch_ticks']} batch ticks, "
              f"{split['cpu_s']:.2f} CPU s in run_batch")
        for name, s in split["sections"].items():
            print(f"  {name:13s} {s['percent']:5.1f} %  {s['us_per_batch_tick']:9.0f} us per batch tick  "
                  f"{s['ns_per_robot_tick']:7.1f} ns per robot-tick")
    if sweeps:
        print()
        print(f"nxtway sweep end to end, {args.sweep_members:,} default members of {args.duration_s:g} s, --engine vector (its --json):")
        for r in sweeps:
            print(f"  {r['workers']} worker(s): {r['robot_ticks_per_s']:>12,.0f} robot-ticks/s ({r['robot_ticks']:,} in {r['wall_time_s']:.1f} s,"
                  f" {r['completed']:,} members, {r['passed']:,} passed)")
    if best2 is not None:
        print()
        print(f"target {TARGET:,} robot-ticks/s with 2 workers: best {best2:,.0f} ({100 * best2 / TARGET:.0f} % of it,"
              f" {best2 / single['per_wall_s']:.0f}x the single run)")


if __name__ == "__main__":
    main()
