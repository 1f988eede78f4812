"""Real-time HIL sessions between two processes over a pty, hundreds of them, on a loaded machine: none may lose its link.

Each session starts `nxtway device --mode realtime` on a new pty's master
(`--can slcan:fd://N`, `--can serial:fd://N` or `--serial fd://N`, drawn,
seeded) and `nxtway hil --mode realtime --duration D` on its slave, both
logging, with --jobs sessions at once and --load CPU-bound processes
competing. Every session must end as a real-time run on a live link ends:
the bridge "completed" (exit 0, or 1 when a criterion failed because the
loaded machine ran late) with D x 250 ticks, the device on the host's STOP
(exit 0), and both logs readable whole by mcap's python reader and
`node logs/conformance/check_mcap.mjs` (bench/link_stress.py's check).

What it found: on a machine this loaded (two CPU-bound processes, two
sessions at once, 2 cores), about one slcan session in 15 to 90 ended "link
lost: CAN receive failed ... returned no data". The pty was not at fault. The
bridge could not read the device's frames as fast as they came (python-can's
slcan reads one byte per system call) and drained the queue without end, so
it answered almost none (5 frames sent against 1,600 to 3,000 received, 0 to
4 ticks); the device heard nothing for 5 s, ended on host silence and closed
its end, and only then did the bridge see the line hang up. Fixed at both
causes: python-can reads through hil/can_bus.py's ReadAhead (a sample in one
read, not 66), and a real-time tick reads the queue for at most 2 ms, then
runs on the newest sample read (hil/link_hal.py, `backlogged_ticks`). The
summary gives the ticks that ran behind the device.

    python3 bench/can_pty_stress.py [--sessions 200] [--jobs 2] [--load 2] [--duration 4] [--seed 1] [--links slcan,serial-can,serial]

Prints one line per failed session and a summary; exit 1 if any failed.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
import tty
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from link_stress import _last_json, _readable  # noqa: E402

from hil_testing.harness import has_open  # noqa: E402

NXTWAY = [sys.executable, "-m", "nxtway.cli"]
LINKS = ("slcan", "serial-can", "serial")
OPEN_BOUND_S = 60.0  # the bridge opens the slave within this (interpreter start on a loaded machine)


def _link_args(link: str, port: str) -> list[str]:
    """The command-line options of `link` on `port` (the device's fd://N or the bridge's /dev/pts/M)."""
    return {"slcan": ["--can", f"slcan:{port}"], "serial-can": ["--can", f"serial:{port}"], "serial": ["--serial", port]}[link]


def run_session(i: int, link: str, duration_s: float, folder: Path) -> tuple[list[str], int]:
    """One session: the problems it showed (none: it ended as a live link's run ends), and its bridge's backlogged ticks."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    dev_log, br_log = folder / f"{i}-device.mcap", folder / f"{i}-hil.mcap"
    try:
        dev = subprocess.Popen([*NXTWAY, "device", *_link_args(link, f"fd://{master}"), "--json", "--mode", "realtime",
                                "--handshake-timeout", "60", "--out", str(dev_log)], pass_fds=(master,),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    finally:
        os.close(master)
    path = os.ttyname(slave)
    br = subprocess.Popen([*NXTWAY, "hil", *_link_args(link, path), "--mode", "realtime", "--json", "--duration", f"{duration_s:g}",
                           "--out", str(br_log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + OPEN_BOUND_S
    while not has_open(br.pid, path) and br.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    os.close(slave)  # held until the bridge has the path: a pty whose slave was never open reads EIO on its master
    problems = []
    try:
        br_out, br_err = br.communicate(timeout=duration_s + 120)
        dev_out, dev_err = dev.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        br.kill()
        dev.kill()
        return [f"{link}: a process did not end (bridge exit {br.poll()}, device exit {dev.poll()})"], 0
    bridge, device = _last_json(br_out), _last_json(dev_out)
    if br.returncode not in (0, 1) or bridge.get("ended") != "completed" or bridge.get("ticks") != round(duration_s * 250):
        problems.append(f"bridge exit {br.returncode}, ended {bridge.get('ended')!r}, ticks {bridge.get('ticks')}: "
                        f"{br_err.strip().splitlines()[-1] if br_err.strip() else ''}")
        stats, dev_stats = bridge.get("stats", {}), device.get("stats", {})
        problems.append(f"bridge ticks {stats.get('ticks')}, frames sent {stats.get('frames_tx')}, received {stats.get('frames_rx')}, "
                        f"samples skipped {stats.get('skipped_samples')}; device frames received {dev_stats.get('frames_rx')}, "
                        f"dropped for a full line {dev_stats.get('tx_dropped')}")
    if dev.returncode != 0 or device.get("ended") != "stopped: the host sent STOP":
        problems.append(f"device exit {dev.returncode}, ended {device.get('ended')!r}")
    for log in (br_log, dev_log):
        why = _readable(log) if log.exists() else "missing"
        if why:
            problems.append(f"{log.name}: {why}")
    return [f"{link} on {path}: {p}" for p in problems], bridge.get("stats", {}).get("backlogged_ticks", 0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2, help="sessions at once")
    ap.add_argument("--load", type=int, default=2, help="CPU-bound processes competing for the run's length")
    ap.add_argument("--duration", type=float, default=4.0, help="each session's simulated seconds (real time)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--links", default=",".join(LINKS), help=f"the links to draw from, comma-separated (default {','.join(LINKS)})")
    args = ap.parse_args()
    choices = args.links.split(",")
    if not set(choices) <= set(LINKS):
        ap.error(f"--links: each of {', '.join(LINKS)}")
    rng = random.Random(args.seed)
    links = [rng.choice(choices) for _ in range(args.sessions)]
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    failed: Counter[str] = Counter()
    behind_ticks: list[int] = []
    t0 = time.monotonic()
    try:
        with tempfile.TemporaryDirectory(prefix="can_pty_stress") as tmp, ThreadPoolExecutor(args.jobs) as pool:
            results = pool.map(lambda item: (item[1], *run_session(item[0], item[1], args.duration, Path(tmp))), enumerate(links))
            for i, (link, problems, behind) in enumerate(results):
                behind_ticks.append(behind)
                if problems:
                    failed[link] += 1
                for p in problems:
                    print(f"session {i}: {p}", flush=True)
                for log in Path(tmp).glob(f"{i}-*.mcap"):
                    log.unlink()
    finally:
        for h in hogs:
            h.kill()
    counts = Counter(links)
    print(f"{args.sessions} sessions ({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}), jobs {args.jobs}, load {args.load}, "
          f"{time.monotonic() - t0:.0f} s: {sum(failed.values())} failed"
          + (f" ({', '.join(f'{k} {v}' for k, v in sorted(failed.items()))})" if failed else "")
          + f"; ticks behind the device: {sum(behind_ticks)} of {len(behind_ticks) * round(args.duration * 250)}"
          f" ({sum(1 for b in behind_ticks if b)} sessions, at most {max(behind_ticks, default=0)} in one)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
