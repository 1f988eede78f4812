"""The C firmware's speed against firmware_py's, measured in the same run (issue 14).

1. Cost per tick on a recorded 20 s balancing/driving sequence (bench/firmware_tick.py's), in-memory HAL, no plant,
   no logging: firmware_py's Firmware.tick; firmware_c's CFirmware.tick (the C calls through cffi plus building the
   TickRecord, the interface every runner uses); and the bare C calls through cffi (nxf_balance_args, nxf_supervise
   when due, nxf_finish with the outputs), which is "the C firmware including the call".
2. SIL real-time factor of the default scenario (plant, firmware, MCAP logging) with each, runs interleaved.
3. With --instructions (needs gcc and valgrind), figures independent of the machine's load: the C firmware's x86-64
   instructions per tick on the same sequence (firmware_c/test/stream_driver.c built with -O2, run under callgrind
   counting only inside nxf_balance, nxf_supervise and nxf_finish); and the instructions per tick of the whole
   process (interpreter included) for Firmware.tick, CFirmware.tick and a SIL run with each, as the difference of two
   run lengths under callgrind (so the start-up cancels).

Both firmwares' outputs are checked identical on the sequence first. Usage:
    python3 bench/firmware_c_speed.py [--passes 10] [--duration 60] [--repeat 3] [--instructions]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import tempfile
import time
from pathlib import Path

from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.records import Mode
from nxtway.run import make_firmware
from nxtway.scenario import default_scenario
from nxtway.sil import run_scenario
from plant.sim import Plant
from firmware_tick import _MemHal, _drive, per_tick_us  # the in-memory HAL, drive schedule and timing of the firmware_py benchmark
from plant_hal import PlantHal


def _bare_cper_tick_us(samples, commands, passes: int) -> list[float]:
    """The C calls alone: the inputs as plain ints (unpacked beforehand), the outputs into a C array, nothing built."""
    from firmware_c.build import load

    lib, ffi = load().lib, load().ffi
    rows = [(s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv, s.status, c.forward, c.turn, c.stop) for s, c in zip(samples, commands)]
    out = []
    for _ in range(passes):
        fw = make_firmware(FirmwareConfig(), "c")._fw
        res = ffi.new("int64_t[]", lib.NXF_N_OUT)
        balance, supervise, finish = lib.nxf_balance_args, lib.nxf_supervise, lib.nxf_finish
        period = FirmwareConfig().supervisor_period_ticks
        t0 = time.perf_counter()
        for k, row in enumerate(rows):
            balance(fw, *row)
            if k % period == 0:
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
    """Run `n` ticks of `kind` and exit (the process callgrind counts): fw-py, fw-c (in-memory HAL), sil-py, sil-c (seconds)."""
    if kind.startswith("sil-"):
        scenario = default_scenario().with_run_overrides(duration_s=float(n))
        with tempfile.TemporaryDirectory() as tmp:
            run_scenario(scenario, Path(tmp) / "x.mcap", implementation=kind[4:])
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
    return f"{name}: best {values[0]:.3f} us, median {values[len(values) // 2]:.3f} us per tick"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of the SIL runs")
    ap.add_argument("--repeat", type=int, default=3, help="SIL runs per implementation (interleaved; best taken)")
    ap.add_argument("--instructions", action="store_true", help="also count instructions per tick under callgrind")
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

    py_us = per_tick_us(Firmware, samples, commands, args.passes)
    c_us = per_tick_us(lambda: make_firmware(FirmwareConfig(), "c"), samples, commands, args.passes)
    bare_us = _bare_cper_tick_us(samples, commands, args.passes)
    print(_stats("firmware_py Firmware.tick       ", py_us))
    print(_stats("firmware_c  CFirmware.tick      ", c_us))
    print(_stats("firmware_c  bare C calls (cffi) ", bare_us))
    print(f"  (the empty Python loop around the bare calls: {_loop_overhead_us(samples, commands, args.passes):.3f} us per tick)")
    print(f"  CFirmware.tick / Firmware.tick: {c_us[0] / py_us[0]:.2f} (best against best)")
    if args.instructions:
        with tempfile.TemporaryDirectory() as tmp:
            print(f"firmware_c instructions per tick (x86-64, gcc -O2, callgrind): {_instructions_per_tick(samples, commands, Path(tmp)):.0f}")
        fw_py = _per_tick_instructions("fw-py", 1000, 5000)
        fw_c = _per_tick_instructions("fw-c", 1000, 5000)
        print(f"instructions per tick of the firmware's tick through the in-memory HAL (interpreter included): "
              f"Firmware.tick {fw_py:.0f}, CFirmware.tick {fw_c:.0f}")
        sil_py = _per_tick_instructions("sil-py", 2, 6, 250)
        sil_c = _per_tick_instructions("sil-c", 2, 6, 250)
        print(f"SIL instructions per tick (default scenario, plant and logging included): py {sil_py:.0f}, c {sil_c:.0f}, "
              f"ratio {sil_py / sil_c:.2f}")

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
