"""The C firmware's speed against firmware_py's, measured in the same run (issue 14).

1. Cost per tick on a recorded 20 s balancing/driving sequence (bench/firmware_tick.py's), in-memory HAL, no plant,
   no logging, from the cheapest to the whole interface:
   - the C tick alone: nxf_steps, every tick of the sequence in one cffi call (the C code with no call per tick);
   - the C tick behind one cffi call per tick: nxf_step(fw, &sample, &command, 0, 0, out), the input structs filled
     beforehand (one per tick) and the output array preallocated: "the C firmware including the call";
   - the C calls as CFirmware.tick makes them: nxf_balance_args (the inputs as ints, unpacked beforehand),
     nxf_supervise when due, nxf_finish into the preallocated outputs, no record built;
   - CFirmware.tick (the calls, the HAL's reads, clock and write, the outputs read back and the TickRecord built:
     the interface every runner uses), and firmware_py's Firmware.tick.
   The machine's load average is printed beside the figures (they are times on a shared machine).
2. SIL real-time factor of the default scenario (plant, firmware, MCAP logging) with each, runs interleaved: firmware_py,
   firmware_c as --firmware c runs it (the closed loop in the vector kernels) and firmware_c tick by tick.
3. With --instructions (needs gcc and valgrind), figures independent of the machine's load: the C firmware's x86-64
   instructions per tick on the same sequence (firmware_c/test/stream_driver.c built with -O2, run under callgrind
   counting only inside nxf_balance, nxf_supervise and nxf_finish); and the instructions per tick of the whole
   process (interpreter included) for Firmware.tick, CFirmware.tick and a SIL run with each, as the difference of two
   run lengths under callgrind (so the start-up cancels).

All the ways give the same outputs on the sequence (checked first). Usage:
    python3 bench/firmware_c_speed.py [--passes 10] [--duration 60] [--repeat 3] [--instructions] [--no-sil]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import tempfile
import time
from array import array
from pathlib import Path

from firmware_tick import _drive, _MemHal, per_tick_us  # the in-memory HAL, drive schedule and timing of the firmware_py benchmark
from plant_hal import PlantHal

from core.records import ActuatorCommand, ControllerState, Mode, TaskTiming, TickRecord
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from plant.sim import Plant
from sim.run import make_firmware
from sim.scenario import default_scenario
from sim.sil import run_scenario

# the SIL runs compared: firmware_py; firmware_c with its loop in the vector kernels (what --firmware c runs); firmware_c tick by tick
SIL_WAYS = {"py": {"implementation": "py"}, "c": {"implementation": "c", "kernels": True}, "c-ticks": {"implementation": "c", "kernels": False}}


def _rows(samples, commands) -> list[tuple[int, ...]]:
    return [(s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status, c.forward, c.turn, c.stop) for s, c in zip(samples, commands)]


def _c_structs(ffi, rows):
    """The inputs as C structs, one nxf_sample and one nxf_command per tick, filled once (and the arrays that own them)."""
    n = len(rows)
    sample, command = ffi.new("nxf_sample[]", n), ffi.new("nxf_command[]", n)
    for k, (gyro, enc_l, enc_r, mv, status, forward, turn, stop) in enumerate(rows):
        sample[k].gyro_adc, sample[k].enc_l_deg, sample[k].enc_r_deg, sample[k].battery_mv, sample[k].status = gyro, enc_l, enc_r, mv, status
        command[k].forward, command[k].turn, command[k].stop = forward, turn, stop
    return sample, command, [(sample + k, command + k) for k in range(n)]


def _c_ways(samples, commands) -> dict:
    """{name: run(fw, out) -> None} for the three bare ways of running the sequence's ticks, and the C module."""
    from firmware_c.build import load

    lib, ffi = load().lib, load().ffi
    rows = _rows(samples, commands)
    sample, command, pointers = _c_structs(ffi, rows)
    period = FirmwareConfig().supervisor_period_ticks
    n = len(rows)

    def c_alone(fw, out):
        lib.nxf_steps(fw, sample, command, n, out)

    def one_call(fw, out):
        step = lib.nxf_step
        for s, c in pointers:
            step(fw, s, c, 0, 0, out)

    def wrapper_calls(fw, out):
        balance, supervise, finish = lib.nxf_balance_args, lib.nxf_supervise, lib.nxf_finish
        for k, row in enumerate(rows):
            balance(fw, *row)
            if k % period == 0:
                supervise(fw)
            finish(fw, 0, 0, out)

    return {"c_alone": c_alone, "one_call": one_call, "wrapper_calls": wrapper_calls, "_keep": (sample, command)}


def _check_c_ways(ways: dict, samples, commands, reference) -> None:
    """Each bare way's outputs on every tick are the records' (nxf_step per tick; nxf_steps' last tick and its final state)."""
    from firmware_c.build import load

    lib, ffi = load().lib, load().ffi
    fw, out = make_firmware(FirmwareConfig(), "c")._fw, ffi.new("int64_t[]", lib.NXF_N_OUT)
    _, _, pointers = _c_structs(ffi, _rows(samples, commands))
    for k, ((s, c), r) in enumerate(zip(pointers, reference)):
        lib.nxf_step(fw, s, c, 0, 0, out)
        assert list(out) == [*r.actuator.values(), r.timing.overruns, *r.state.values()], f"tick {k}: nxf_step differs"
    final = list(out)
    for name in ("c_alone", "wrapper_calls"):
        fw, out = make_firmware(FirmwareConfig(), "c")._fw, ffi.new("int64_t[]", lib.NXF_N_OUT)
        ways[name](fw, out)
        assert list(out) == final and fw.tick == len(samples), name


def _bare_per_tick_us(way, n: int, passes: int) -> list[float]:
    from firmware_c.build import load

    lib, ffi = load().lib, load().ffi
    out = []
    for _ in range(passes):
        fw, res = make_firmware(FirmwareConfig(), "c")._fw, ffi.new("int64_t[]", lib.NXF_N_OUT)
        t0 = time.perf_counter()
        way(fw, res)
        out.append((time.perf_counter() - t0) / n * 1e6)
        assert res[2] == int(Mode.BALANCING)
    return sorted(out)


class _WithoutCalls:
    """CFirmware.tick with its three C calls taken out (their arguments still read, the outputs read from an array of
    zeros): what the wrapper costs in Python alone, the HAL's calls and the TickRecord."""

    def __init__(self) -> None:
        self._outputs = array("q", bytes(8 * 17)).tolist
        self._tick, self._period = 0, FirmwareConfig().supervisor_period_ticks
        self.mode = Mode.BALANCING

    def tick(self, hal):
        now = hal.now_us
        t_start = now()
        s = hal.read_sensors()
        c = hal.read_command()
        tb0 = now()
        _ = (s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status, c.forward, c.turn, c.stop)
        tb1 = now()
        balance_us = tb1 - tb0
        tick = self._tick
        if tick % self._period:
            supervisor_us = 0
        else:
            supervisor_us = now() - tb1
        self._tick = tick + 1
        v = self._outputs()
        actuator = ActuatorCommand(v[0], v[1], v[2])
        hal.write_actuators(actuator)
        return TickRecord(TaskTiming(tick, t_start, balance_us, supervisor_us, v[3]), s, c, actuator, ControllerState(*v[4:]), ())


def _loop_overhead_us(samples, commands, passes: int) -> float:
    """An empty Python loop over the same number of ticks (the floor under any per-tick Python loop; reported alongside)."""
    rows = [(s.gyro_adc,) for s in samples]
    best = float("inf")
    for _ in range(passes):
        t0 = time.perf_counter()
        for _row in rows:
            pass
        best = min(best, (time.perf_counter() - t0) / len(rows) * 1e6)
    return best


def _instructions_per_tick(samples, commands, tmp: Path) -> float:
    """Instructions per tick inside the C firmware's three entry points, under callgrind (mean over the sequence)."""
    from firmware_py.gains import FixedGains

    root = Path(__file__).resolve().parent.parent / "firmware_c"
    exe = tmp / "stream_driver"
    subprocess.run(["gcc", "-std=c99", "-O2", f"-I{root / 'include'}", str(root / "src" / "nxf_firmware.c"),
                    str(root / "test" / "stream_driver.c"), "-o", str(exe)], check=True)
    g = FixedGains.from_config(FirmwareConfig())
    lines = ["G " + " ".join(str(getattr(g, n)) for n in g.__slots__)]
    lines += [f"T {s.gyro_adc} {s.enc_l_deg} {s.enc_r_deg} {s.battery_mv} {s.status} {c.forward} {c.turn} {c.stop} 0 0"
              for s, c in zip(samples, commands)]
    script = tmp / "stream.txt"
    script.write_text("\n".join(lines) + "\n")
    out = tmp / "callgrind.out"
    with script.open() as stdin:
        proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", "--toggle-collect=nxf_balance",
                               "--toggle-collect=nxf_supervise", "--toggle-collect=nxf_finish", str(exe)],
                              stdin=stdin, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=True)
    m = re.search(r"Collected : (\d+)", proc.stderr)
    assert m, proc.stderr
    return int(m.group(1)) / len(samples)


def _child(kind: str, n: int) -> None:
    """Run `n` ticks of `kind` and exit (the process callgrind counts): fw-py, fw-c (in-memory HAL), sil-py, sil-c (seconds;
    sil-c its loop in the vector kernels, sil-c-ticks tick by tick)."""
    if kind.startswith("sil-"):
        scenario = default_scenario().with_run_overrides(duration_s=float(n))
        with tempfile.TemporaryDirectory() as tmp:
            run_scenario(scenario, Path(tmp) / "x.mcap", **SIL_WAYS[kind[4:]])
        return
    hal = PlantHal(Plant(seed=1), _drive)
    rec = Firmware()
    recs = [rec.tick(hal) for _ in range(1000)]  # the same recording whatever n: it cancels in the difference
    mem = _MemHal([r.sensor for r in recs], [r.command for r in recs])
    make = Firmware if kind == "fw-py" else (lambda: make_firmware(FirmwareConfig(), "c"))
    for _ in range(n // 1000):
        fw = make()
        for _ in range(1000):
            fw.tick(mem)


def _process_instructions(kind: str, n: int) -> int:
    import sys

    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg.out", sys.executable, __file__,
                               "--child", kind, str(n)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=True)
    m = re.search(r"Collected : (\d+)", proc.stderr)
    assert m, proc.stderr
    return int(m.group(1))


def _per_tick_instructions(kind: str, n1: int, n2: int, ticks_per_n: int = 1) -> float:
    return (_process_instructions(kind, n2) - _process_instructions(kind, n1)) / ((n2 - n1) * ticks_per_n)


def _stats(name: str, values: list[float]) -> str:
    return f"{name}: best {values[0]:.3f} us, median {values[len(values) // 2]:.3f} us per tick ({len(values)} passes)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of the SIL runs")
    ap.add_argument("--repeat", type=int, default=3, help="SIL runs per implementation (interleaved; best taken)")
    ap.add_argument("--instructions", action="store_true", help="also count instructions per tick under callgrind")
    ap.add_argument("--no-sil", action="store_true", help="skip the SIL runs")
    ap.add_argument("--child", nargs=2, metavar=("KIND", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child[0], int(args.child[1]))
        return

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

    ways = _c_ways(samples, commands)
    _check_c_ways(ways, samples, commands, recs)
    print("  and the same outputs with nxf_step per tick, nxf_steps in one call and the wrapper's three calls")

    load_before = os.getloadavg()
    print(f"load average (1, 5, 15 min) before: {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f} on {os.cpu_count()} CPUs")
    n = len(samples)
    per_tick: dict[str, list[float]] = {k: [] for k in ("c_alone", "one_call", "wrapper_calls", "cfw", "no_calls", "py")}
    for _ in range(args.passes):  # interleaved: each pass of each, so that the load changes hit all alike
        for key in ("c_alone", "one_call", "wrapper_calls"):
            per_tick[key] += _bare_per_tick_us(ways[key], n, 1)
        per_tick["cfw"] += per_tick_us(lambda: make_firmware(FirmwareConfig(), "c"), samples, commands, 1)
        per_tick["no_calls"] += per_tick_us(_WithoutCalls, samples, commands, 1)
        per_tick["py"] += per_tick_us(Firmware, samples, commands, 1)
    for v in per_tick.values():
        v.sort()
    load_after = os.getloadavg()
    print(_stats("firmware_c  C tick alone (nxf_steps: all ticks in one call)         ", per_tick["c_alone"]))
    print(_stats("firmware_c  C tick + one cffi call (nxf_step, preallocated structs) ", per_tick["one_call"]))
    print(_stats("firmware_c  CFirmware.tick's C calls (3 cffi calls, ints in)        ", per_tick["wrapper_calls"]))
    print(_stats("firmware_c  CFirmware.tick (HAL, C calls, TickRecord)               ", per_tick["cfw"]))
    print(_stats("  of which Python alone (CFirmware.tick without its C calls)        ", per_tick["no_calls"]))
    print(_stats("firmware_py Firmware.tick                                           ", per_tick["py"]))
    print(f"  (the empty Python loop over the ticks: {_loop_overhead_us(samples, commands, args.passes):.3f} us per tick)")
    print(f"  CFirmware.tick / Firmware.tick: {per_tick['cfw'][0] / per_tick['py'][0]:.2f} (best against best)")
    print(f"load average (1, 5, 15 min) after: {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")
    if args.instructions:
        with tempfile.TemporaryDirectory() as tmp:
            print(f"firmware_c instructions per tick (x86-64, gcc -O2, callgrind): {_instructions_per_tick(samples, commands, Path(tmp)):.0f}")
        fw_py = _per_tick_instructions("fw-py", 1000, 5000)
        fw_c = _per_tick_instructions("fw-c", 1000, 5000)
        print(f"instructions per tick of the firmware's tick through the in-memory HAL (interpreter included): "
              f"Firmware.tick {fw_py:.0f}, CFirmware.tick {fw_c:.0f}")
        sil = {way: _per_tick_instructions(f"sil-{way}", 2, 6, 250) for way in SIL_WAYS}
        print("SIL instructions per tick (default scenario, plant and logging included): "
              + ", ".join(f"{way} {n:.0f} (py / {way}: {sil['py'] / n:.2f})" for way, n in sil.items()))

    if args.no_sil:
        return
    scenario = default_scenario().with_run_overrides(duration_s=args.duration)
    sim_s = scenario.ticks * 0.004
    times: dict[str, list[float]] = {way: [] for way in SIL_WAYS}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            for way, kwargs in SIL_WAYS.items():
                t0 = time.perf_counter()
                run_scenario(scenario, Path(tmp) / f"{way}.mcap", **kwargs)
                times[way].append(time.perf_counter() - t0)
    for way in SIL_WAYS:
        best = min(times[way])
        print(f"SIL default scenario {args.duration:g} s, {way:8}: best {best:.2f} s of {args.repeat} ({sim_s / best:.0f}x real time)")
    print("  SIL speed-up over firmware_py: " + ", ".join(f"{way} {min(times['py']) / min(times[way]):.2f}x" for way in SIL_WAYS if way != "py"))


if __name__ == "__main__":
    main()
