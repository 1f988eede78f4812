"""Stress the HIL link's ends against frozen and killed peers: hundreds of sessions over real ptys, every log checked.

Each session runs `nxtway device --serial pty` and `nxtway hil` (lockstep or
real time, drawn at random) with logs on both sides, then, at a random moment
in its first seconds, freezes (SIGSTOP) or kills (SIGKILL) one of them, the
host or the device. It then checks that:

- the survivor ends on its own within its documented bound plus MARGIN_S
  (device: 5 s host silence or its 5 s handshake timeout; bridge: 2 s link
  lost or its 5 s handshake timeout);
- a device that ran a session says its motors are off ("... motors off", or
  the host's STOP);
- a frozen victim, resumed (SIGCONT) once the survivor has ended, ends on its
  own too, and its log is finished;
- every log present at its destination is readable by two independent
  readers: mcap's python reader (summary and every message) and
  `node logs/conformance/check_mcap.mjs FILE` (Foxglove's @mcap/core:
  `npm install --prefix logs/conformance`, versions pinned in its package.json).

A log of a SIGKILLed process is never finished (the process had no chance);
those are counted apart and not required to be readable.

The script holds a descriptor on each device's pty until that session's bridge
has opened it (or the session is over): a device killed before its bridge
opened the path would otherwise free its /dev/pts/N, the next session's device
could get the same number, and the late bridge would open that pty and talk to
the wrong device (a stray HELLO ends that device's running session), which
showed as survivors that "hung" (a bridge running another session) and
bridges that "ended before they were hit" (end of file on a pty whose device
a stray HELLO had ended). Held, the dead device's pty fails the bridge's open
at once (EIO), as a vanished device should.

Usage: python3 bench/link_stress.py [--sessions 200] [--jobs 3] [--seed 1]
Prints one line per problem and a summary of counts; exit 1 if any check failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from hil.link import LINK_LOST_S, SESSION_TIMEOUT_S  # noqa: E402
from hil_testing.harness import has_open, start_bridge, start_device  # noqa: E402

HANDSHAKE_TIMEOUT_S = 5.0  # both ends: neither waits longer than this for the other to appear
MARGIN_S = 10.0  # a loaded machine may schedule the survivor late, never this late
RESUMED_BOUND_S = 30.0  # a resumed victim finds its peer gone and ends within this
CHECK_MCAP = ROOT / "logs" / "conformance" / "check_mcap.mjs"


@dataclass
class Outcome:
    """What one session showed."""

    name: str
    problems: list[str] = field(default_factory=list)
    logs_checked: int = 0
    logs_unfinished_killed: int = 0
    survivor_s: float = 0.0
    motors_off_said: bool = False
    device_ran: bool = False  # the device opened a session (else its handshake timed out, or it was killed)
    port: str = ""
    span: tuple[float, float] = (0.0, 0.0)  # monotonic start and end of the session


def _pick(rng: random.Random, i: int) -> tuple[str, str, str, float]:
    return rng.choice(("lockstep", "realtime")), rng.choice(("host", "device")), rng.choice(("STOP", "KILL")), rng.uniform(0.0, 3.0)


def _last_json(text: str) -> dict:
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                return {}
    return {}


def _wait(proc: subprocess.Popen, timeout_s: float) -> tuple[str, str] | None:
    """(stdout, stderr) once `proc` ended within `timeout_s`, else None."""
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


def _readable(path: Path) -> str:
    """'' if both independent readers read `path` whole, else why not."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            if reader.get_summary() is None:
                return "mcap-python: no summary"
            for _ in reader.iter_messages():
                pass
    except Exception as exc:  # any failure of the independent reader is the finding
        return f"mcap-python: {type(exc).__name__}: {exc}"
    node = subprocess.run(["node", str(CHECK_MCAP), str(path)], capture_output=True, text=True, timeout=120)
    if node.returncode != 0:
        return f"check_mcap.mjs: {node.stderr.strip().splitlines()[-1] if node.stderr.strip() else node.returncode}"
    return ""


def bound_for(victim: str) -> float:
    """How long the survivor may take to end after `victim` was hit."""
    return (max(SESSION_TIMEOUT_S, HANDSHAKE_TIMEOUT_S) if victim == "host" else max(LINK_LOST_S, HANDSHAKE_TIMEOUT_S)) + MARGIN_S


def run_session(i: int, seed: int, folder: Path, hold: bool = True) -> Outcome:
    """One session: start both ends, hit one of them, check the other and every log."""
    rng = random.Random(seed * 1_000_003 + i)
    mode, victim, action, after_s = _pick(rng, i)
    out = Outcome(f"#{i} {mode} {action} {victim} after {after_s:.2f} s")
    dev_log, hil_log = folder / f"{i}-device.mcap", folder / f"{i}-hil.mcap"
    # the pty is held until the bridge has it open: a device hit before that must not free its /dev/pts/N for
    # another session's device to take, with this bridge then opening (and talking to) that one
    started = time.monotonic()
    device = start_device("--mode", mode, "--out", str(dev_log), "--handshake-timeout", f"{HANDSHAKE_TIMEOUT_S:g}", hold_port=hold)
    out.port = device.port
    bridge = start_bridge(device.port, "--out", str(hil_log), "--mode", mode, "--duration", "60",
                          "--handshake-timeout", f"{HANDSHAKE_TIMEOUT_S:g}")
    procs = {"device": device.proc, "host": bridge}
    hit, survivor = procs[victim], procs["host" if victim == "device" else "device"]
    outputs: dict[str, tuple[str, str]] = {}
    try:
        hit_due = time.monotonic() + after_s
        while time.monotonic() < hit_due and bridge.poll() is None:
            if has_open(bridge.pid, device.port):
                device.release_port()  # from here a killed bridge hangs the pty up for the device, as it should
                break
            time.sleep(0.005)
        if (done := _wait(hit, max(0.0, hit_due - time.monotonic()))) is not None:
            other = "host" if victim == "device" else "device"
            peer = _wait(survivor, bound_for(victim)) or ("", "(still running)")
            out.problems.append(f"the {victim} ended before it was hit: {done[1].strip()[-300:]} | {done[0].strip()[-300:]}"
                                f" || the {other}: {peer[1].strip()[-300:]} | {peer[0].strip()[-300:]}")
            return out
        os.kill(hit.pid, signal.SIGSTOP if action == "STOP" else signal.SIGKILL)
        hit_at = time.monotonic()
        bound_s = bound_for(victim)
        done = _wait(survivor, bound_s)
        out.survivor_s = time.monotonic() - hit_at
        if done is None:
            survivor.send_signal(signal.SIGINT)  # what was it doing? an interrupted run says so in its output
            done = _wait(survivor, 10.0)
            if done is None:
                survivor.kill()
                done = survivor.communicate()
            out.problems.append(f"the survivor hung: still running {bound_s:g} s after the {victim} was hit; interrupted, "
                                f"it said: {done[1].strip()[-300:]} | {done[0].strip()[-400:]}")
        outputs["device" if victim == "host" else "host"] = done
        if action == "STOP":
            os.kill(hit.pid, signal.SIGCONT)
            resumed = _wait(hit, RESUMED_BOUND_S)
            if resumed is None:
                out.problems.append(f"the resumed {victim} did not end within {RESUMED_BOUND_S:g} s")
                hit.kill()
                resumed = hit.communicate()
            outputs[victim] = resumed
        else:
            hit.communicate()
    finally:
        device.release_port()
        for p in procs.values():
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
                p.communicate()
    if "device" in outputs:
        result = _last_json(outputs["device"][0])
        ended = result.get("ended", "")
        if result:  # a session ran (a device whose handshake timed out prints an error instead)
            out.device_ran = True
            out.motors_off_said = ended == "stopped: the host sent STOP" or ended.endswith("motors off")
            if not out.motors_off_said:
                out.problems.append(f"the device did not say its motors are off: {ended!r}")
    for who, path in (("device", dev_log), ("host", hil_log)):
        if not path.exists():
            continue
        why = _readable(path)
        if who == victim and action == "KILL":
            out.logs_unfinished_killed += bool(why)
            out.logs_checked += not why
            continue
        out.logs_checked += 1
        if why:
            out.problems.append(f"the {who}'s log {path.name} is not readable: {why}")
    for path in (dev_log, hil_log):
        path.unlink(missing_ok=True)
    out.span = (started, time.monotonic())
    return out


def main() -> int:
    """Run the sessions, print the problems and the counts."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=3, help="sessions at once (default 3)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-hold", action="store_true",
                        help="do not hold each device's pty until its bridge opened it (shows the pty-number reuse race)")
    args = parser.parse_args()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="link_stress") as tmp, ThreadPoolExecutor(args.jobs) as pool:
        outcomes = list(pool.map(lambda i: run_session(i, args.seed, Path(tmp), not args.no_hold), range(args.sessions)))
    failed = [o for o in outcomes if o.problems]
    for o in failed:
        shared = [x.name.split()[0] for x in outcomes if x is not o and x.port == o.port
                  and x.span[0] < o.span[1] and o.span[0] < x.span[1]]
        for p in o.problems:
            print(f"{o.name} [{o.port}" + (f", also the pty of {' '.join(shared)} meanwhile" if shared else "") + f"]: {p}")
    kinds: dict[str, int] = {}
    for o in outcomes:
        key = " ".join(o.name.split()[1:4])
        kinds[key] = kinds.get(key, 0) + 1
    print(json.dumps({
        "sessions": len(outcomes), "failed": len(failed), "wall_s": round(time.monotonic() - t0, 1),
        "by_kind": dict(sorted(kinds.items())),
        "device_sessions_ended": sum(o.device_ran for o in outcomes),
        "device_said_motors_off": sum(o.motors_off_said for o in outcomes),
        "logs_read_by_both_readers": sum(o.logs_checked for o in outcomes),
        "logs_of_killed_processes_unfinished": sum(o.logs_unfinished_killed for o in outcomes),
        "survivor_end_max_s": round(max((o.survivor_s for o in outcomes), default=0.0), 2),
    }))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
