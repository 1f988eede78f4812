"""Fuzz the device-side C library's decoder and session (device_c/fuzz/fuzz_decoder.c) longer than the test does.

Builds the driver with gcc under -fsanitize=address,undefined -fno-sanitize-recover=all into a temp dir, runs it
for --inputs inputs (deterministic corpus of valid frames and their mutations; --seed picks another one), and
reports inputs per second. Exit 0 when no sanitizer or invariant fired.

    python3 bench/fuzz_device_c.py [--inputs 5000000] [--seed 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEVICE_C = Path(__file__).resolve().parents[1] / "device_c"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O2", "-fsanitize=address,undefined",
          "-fno-sanitize-recover=all", "-g"]


def build_fuzzer(out_dir: Path) -> Path:
    """The sanitized fuzz driver built into out_dir; SystemExit with gcc's message if it does not build."""
    exe = out_dir / "fuzz_decoder"
    srcs = sorted(str(p) for p in (DEVICE_C / "src").glob("*.c"))
    proc = subprocess.run(["gcc", *CFLAGS, f"-I{DEVICE_C / 'include'}", str(DEVICE_C / "fuzz" / "fuzz_decoder.c"), *srcs,
                           "-o", str(exe)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"fuzz_device_c: gcc failed:\n{proc.stderr}")
    return exe


def main() -> int:
    """Build, run, report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=5_000_000, help="number of fuzz inputs (default 5,000,000)")
    ap.add_argument("--seed", type=int, default=1, help="corpus seed (default 1)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    if args.inputs < 1 or args.seed < 0:
        print("fuzz_device_c: --inputs must be >= 1 and --seed >= 0", file=sys.stderr)
        return 2
    if shutil.which("gcc") is None:
        print("fuzz_device_c: no C compiler (gcc) on PATH", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_fuzzer(Path(tmp))
        t0 = time.perf_counter()
        proc = subprocess.run([str(exe), str(args.inputs), str(args.seed)], capture_output=True, text=True)
        wall_s = time.perf_counter() - t0
    if proc.returncode != 0:
        print(f"fuzz_device_c: FAILED (exit {proc.returncode}):\n{proc.stderr[-5000:]}", file=sys.stderr)
        return 1
    line = proc.stdout.strip().splitlines()[-1]
    result = {"inputs": args.inputs, "seed": args.seed, "wall_s": round(wall_s, 2),
              "inputs_per_s": round(args.inputs / wall_s), "driver": line}
    print(json.dumps(result) if args.json else f"{line}\nwall {wall_s:.1f} s: {args.inputs / wall_s:,.0f} inputs/s, no finding")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
