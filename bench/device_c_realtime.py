"""The C example device (device_c/, pty_device) driven by `nxtway hil` in real time: does it balance, and how many
deadlines are missed, beside the bare pacer measured in the same run (the machine's own floor).

Builds the device library and its example with gcc (-std=c99 -Wall -Wextra -pedantic -Werror -O2) into a
temporary folder, then runs RUNS real-time sessions of the default scenario (DURATION s each) over a real
pty, and the bare 4 ms pacer (bench/hil_serial.py's bare_pacer, the sleep-then-spin loop alone) for as
long. Per run: passed (the scenario's criteria: it balanced and drove), the bridge's deadline misses,
skipped ticks, stale ticks and period jitter, and the C device's own counters (its JSON line). A bridge
that misses about as often as the bare pacer is limited by the machine, not by the link or the device.

Usage: python3 bench/device_c_realtime.py [--runs 3] [--duration 10] [--rt-priority N] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from hil_serial import bare_pacer  # noqa: E402 - the control, shared with bench/hil_serial.py

DEVICE_C = ROOT / "device_c"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2"]
NXTWAY = [sys.executable, "-m", "nxtway.cli"]
BRIDGE_KEYS = ("ticks", "deadline_misses", "skipped_ticks", "stale_ticks", "late_samples", "period_jitter_p99_us",
               "period_jitter_max_us", "host_latency_p99_us", "tx_dropped")


def build(out: Path) -> Path:
    """pty_device, built from the library sources and the example with the project's flags."""
    if shutil.which("gcc") is None:
        raise SystemExit("device_c_realtime: no gcc on PATH")
    inc = f"-I{DEVICE_C / 'include'}"
    ex = DEVICE_C / "examples"
    exe = out / "pty_device"
    subprocess.run(["gcc", *CFLAGS, inc, f"-I{ex}", *sorted(str(p) for p in (DEVICE_C / "src").glob("*.c")),
                    str(ex / "pty_device.c"), str(ex / "plant.c"), "-lm", "-o", str(exe)], check=True)
    return exe


def one_run(exe: Path, duration_s: float, log: Path, rt_priority: int | None) -> dict:
    """One real-time session: the bridge's verdict and figures, and the device's JSON counters."""
    device = subprocess.Popen([str(exe)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = device.stdout.readline()
    if "serial port " not in line:
        device.kill()
        raise SystemExit(f"device_c_realtime: the C device did not start: {line!r} {device.communicate()[1]}")
    port = line.rsplit("serial port ", 1)[1].strip()
    prio = ["--rt-priority", str(rt_priority)] if rt_priority is not None else []
    host = subprocess.run([*NXTWAY, "hil", "--serial", port, "--mode", "realtime", "--duration", f"{duration_s:g}",
                           "--out", str(log), "--json", *prio], capture_output=True, text=True, timeout=duration_s + 120)
    out, _ = device.communicate(timeout=30)
    result = json.loads(host.stdout.strip().splitlines()[-1])
    dev = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    stats = result.get("stats", {})
    return {"passed": result.get("passed"), "ended": result.get("ended"),
            "upright_time_s": result.get("summary", {}).get("upright_time_s"),
            "max_abs_psi_deg": result.get("summary", {}).get("max_abs_psi_deg"),
            **{f"bridge_{k}": stats.get(k) for k in BRIDGE_KEYS}, "device": dev}


def main() -> int:
    """Build, run the sessions and the bare pacer, print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run, and of the bare pacer (default 10)")
    ap.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority for the bridge (needs CAP_SYS_NICE)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="device_c_rt") as tmp:
        exe = build(Path(tmp))
        runs = [one_run(exe, args.duration, Path(tmp) / f"run{i}.mcap", args.rt_priority) for i in range(args.runs)]
    control = bare_pacer(args.duration)
    report = {"runs": runs, "balanced": sum(bool(r["passed"]) for r in runs), "of": len(runs), **control}
    if args.json:
        print(json.dumps(report))
        return 0
    for i, r in enumerate(runs):
        print(f"run {i}: {'PASSED' if r['passed'] else 'FAILED'} ({r['ended']}), upright {r['upright_time_s']} s, "
              f"max |psi| {r['max_abs_psi_deg']} deg; bridge: deadline misses {r['bridge_deadline_misses']} of "
              f"{r['bridge_ticks']} ticks (skipped {r['bridge_skipped_ticks']}, stale {r['bridge_stale_ticks']}), "
              f"period jitter p99 {r['bridge_period_jitter_p99_us']} us; device: {json.dumps(r['device'])}")
    print(f"balanced {report['balanced']} of {report['of']}; bare pacer over {args.duration:g} s: "
          f"{control['bare_pacer_skipped_periods']} skipped periods, jitter p99 {control['bare_pacer_jitter_p99_us']} us, "
          f"max {control['bare_pacer_jitter_max_us']} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
