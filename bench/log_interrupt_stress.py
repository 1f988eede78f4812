"""Stress: interrupt a thousand runs that write logs at random moments, and check every log with independent readers.

Each trial starts one command that writes a log (`nxtway sil`, `nxtway sil
--firmware c` whose loop runs in the vector kernels, `nxtway replay --out`, or a
`nxtway device --out` / `nxtway hil --out` pair over a pty) and
sends SIGINT or SIGTERM after a random delay (seeded) that falls anywhere from
start-up through the run to the finishing block; some trials send a second
signal shortly after the first. Then every log the trial wrote is checked:
- the process exited 0 (finished first) or 130 (interrupted), with no traceback;
- no `.partial.mcap` file is left (a live process always puts its log in place);
- mcap-python reads it indexed and streaming with CRCs validated, and the
  summary's message count equals the messages read;
- Foxglove's TypeScript reader (`logs/conformance/check_mcap.mjs`, @mcap/core)
  reads it indexed and streaming;
- nxtway's reader finds it finished, its ticks consecutive from 0, as many
  /firmware/input as /firmware/output messages, `nxtway.aborted` when the
  process exited 130 (interrupted) unless the log holds its whole run (a
  result and no abort: the signal came after the log was finished), and none
  when it exited 0.

    python3 bench/log_interrupt_stress.py [--trials 1000] [--jobs 2] [--seed 12] [--kinds sil,sil-c,replay,hil] [--json]

Needs node with @mcap/core and @mcap/support resolvable from logs/conformance
(`npm install --prefix logs/conformance`, versions pinned in its package.json), or --no-node to skip that reader.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402

from logs.log_file import partial_path  # noqa: E402
from logs.reader import LogReader  # noqa: E402

NXTWAY = [sys.executable, "-m", "nxtway.cli"]
CHECKER = ROOT / "logs" / "conformance" / "check_mcap.mjs"
KINDS = ("sil", "sil-c", "replay", "hil")
SIL_ARGS = {"sil": ["--duration", "2"], "sil-c": ["--firmware", "c", "--duration", "20"]}  # about as long a run each


def check_log(path: Path, exit_code: int | None, use_node: bool) -> list[str]:
    """Every problem the independent readers find in one log (empty: the log is sound)."""
    problems: list[str] = []
    if partial_path(path).exists():
        problems.append(f"{partial_path(path).name} left behind")
    if not path.exists():
        return problems
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                problems.append("mcap: no summary")
            read = sum(1 for _ in reader.iter_messages())
            if summary is not None and summary.statistics is not None and read != summary.statistics.message_count:
                problems.append(f"mcap: read {read} messages, statistics say {summary.statistics.message_count}")
        with open(path, "rb") as f:
            for _ in StreamReader(f, validate_crcs=True).records:
                pass
    except Exception as exc:  # noqa: BLE001 - any reader failure is the finding
        problems.append(f"mcap: {type(exc).__name__}: {exc}")
    if use_node:
        proc = subprocess.run(["node", str(CHECKER), str(path)], capture_output=True, text=True, timeout=120)
        if proc.returncode != 0:
            problems.append(f"check_mcap.mjs: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode}")
    try:
        with LogReader(path) as r:
            ticks = [t.tick for t in r.ticks()]
            meta = r.metadata()
            counts = r.message_counts()
            if not r.finished or r.problems:
                problems.append(f"nxtway reader: finished={r.finished} problems={r.problems[:2]}")
            if ticks != list(range(len(ticks))):
                problems.append("nxtway reader: ticks not consecutive from 0")
            kind = meta.get("nxtway.run", {}).get("kind")
            if kind != "device" and counts is not None and counts.get("/firmware/input") != counts.get("/firmware/output"):
                problems.append(f"input/output counts differ: {counts}")
            aborted = meta.get("nxtway.aborted", {}).get("reason")
            # exit 130 with a log that holds its whole run (a result, no abort): the signal came after the log was finished
            finished_first = aborted is None and "nxtway.result" in meta
            if kind != "device" and ((exit_code == 130 and not aborted and not finished_first) or (exit_code == 0 and aborted)):
                problems.append(f"exit {exit_code} but aborted metadata {aborted!r}")
    except Exception as exc:  # noqa: BLE001
        problems.append(f"nxtway reader: {type(exc).__name__}: {exc}")
    return problems


def _signal_later(proc: subprocess.Popen, delay_s: float, signum: int, second_after_s: float | None) -> None:
    time.sleep(delay_s)
    for sig, wait in ((signum, 0.0), (signal.SIGINT, second_after_s)):
        if wait is None:
            break
        time.sleep(wait)
        if proc.poll() is None:
            proc.send_signal(sig)


def _outcome(proc: subprocess.Popen, name: str, timeout_s: float, signalled: bool) -> tuple[bool, bool, list[str]]:
    """(said it was interrupted, died in the interpreter's start-up, problems) for one process.

    The signalled process must exit 0, 1 (a criterion failed) or 130; its peer may
    also exit 2 or 3 (the other side vanished), as long as it says so without a traceback.
    Before nxtway's own code runs (the interpreter's start-up) a signal still kills
    Python its own way: counted apart, and only where no log was opened yet.
    """
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return False, False, [f"{name}: hung (killed after {timeout_s:.0f} s)"]
    if proc.returncode in (-signal.SIGINT, -signal.SIGTERM) or (proc.returncode == 1 and err.rstrip().endswith("KeyboardInterrupt")):
        if "nxtway/cli.py" not in err or "in main" not in err:
            return False, True, []
    problems = []
    if "Traceback" in err:
        problems.append(f"{name}: traceback: {err.strip().splitlines()[-1]}")
    if proc.returncode not in ((0, 1, 130) if signalled else (0, 1, 2, 3, 130)):
        problems.append(f"{name}: exit {proc.returncode}: {err.strip()[-200:]}")
    return proc.returncode == 130, False, problems


def trial(index: int, kind: str, rng: random.Random, work: Path, replay_input: Path, use_node: bool) -> dict:
    """One interrupted run and the check of its logs."""
    out = work / f"{index:04d}.mcap"
    signum = rng.choice((signal.SIGINT, signal.SIGTERM))
    second = rng.uniform(0.0, 0.05) if rng.random() < 0.2 else None
    problems: list[str] = []
    logs: list[tuple[Path, str]] = []
    if kind in SIL_ARGS:
        proc = subprocess.Popen([*NXTWAY, "sil", *SIL_ARGS[kind], "--out", str(out)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        target, delay = proc, rng.uniform(0.0, 2.5)
        procs = [(proc, "sil")]
        logs.append((out, "sil"))
    elif kind == "replay":
        proc = subprocess.Popen([*NXTWAY, "replay", str(replay_input), "--out", str(out)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        target, delay = proc, rng.uniform(0.0, 2.5)
        procs = [(proc, "replay")]
        logs.append((out, "replay"))
    else:
        device_log = work / f"{index:04d}-device.mcap"
        device = subprocess.Popen([*NXTWAY, "device", "--serial", "pty", "--out", str(device_log), "--handshake-timeout", "10"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = device.stdout.readline()
        port = line.strip().rsplit(" ", 1)[-1]
        bridge = subprocess.Popen([*NXTWAY, "hil", "--serial", port, "--mode", "lockstep", "--duration", "2", "--out", str(out)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        target = rng.choice((bridge, device))
        delay = rng.uniform(0.0, 3.0)
        procs = [(bridge, "hil"), (device, "device")]
        logs += [(out, "hil"), (device_log, "device")]
        threading.Thread(target=device.stdout.read, daemon=True).start()
    _signal_later(target, delay, signum, second)
    said, startup = {}, False
    for proc, name in procs:
        _, in_startup, found = _outcome(proc, name, 120.0, proc is target)
        said[name] = proc.returncode
        startup |= in_startup
        problems += found
    for path, name in logs:
        if startup and not path.exists() and not partial_path(path).exists():
            continue
        problems += [f"{name} log: {p}" for p in check_log(path, said[name], use_node)]
    for path, _ in logs:
        path.unlink(missing_ok=True)
    return {"index": index, "kind": kind, "signal": signal.Signals(signum).name, "delay_s": round(delay, 3),
            "second_signal": second is not None, "interrupted": 130 in said.values(), "startup": startup, "problems": problems}


def main() -> int:
    """Run the trials; exit 1 if any log was unsound."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=12)
    parser.add_argument("--no-node", action="store_true", help="skip the TypeScript reader")
    parser.add_argument("--kinds", default=",".join(KINDS), help="the kinds of trial, taken in turn")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    kinds = tuple(args.kinds.split(","))
    if not kinds or set(kinds) - set(KINDS):
        parser.error(f"--kinds: a comma-separated list of {', '.join(KINDS)}")
    use_node = not args.no_node
    if use_node and shutil.which("node") is None:
        parser.error("node is not installed (or pass --no-node)")
    work = Path(tempfile.mkdtemp(prefix="log-interrupt-stress-"))
    replay_input = work / "replay-input.mcap"
    subprocess.run([*NXTWAY, "sil", "--duration", "6", "--out", str(replay_input)], stdout=subprocess.DEVNULL)
    master = random.Random(args.seed)
    plan = [(i, kinds[i % len(kinds)], random.Random(master.getrandbits(64))) for i in range(args.trials)]
    started = time.monotonic()
    results: list[dict] = []
    with ThreadPoolExecutor(args.jobs) as pool:
        for r in pool.map(lambda p: trial(*p, work, replay_input, use_node), plan):
            results.append(r)
            if r["problems"]:
                print(f"trial {r['index']} ({r['kind']}, {r['signal']} after {r['delay_s']} s): {'; '.join(r['problems'])}", file=sys.stderr)
            if len(results) % 50 == 0:
                print(f"{len(results)}/{args.trials} trials", file=sys.stderr)
    shutil.rmtree(work, ignore_errors=True)
    bad = [r for r in results if r["problems"]]
    summary = {"trials": len(results), "interrupted": sum(r["interrupted"] for r in results),
               "second_signal": sum(r["second_signal"] for r in results),
               "killed_in_interpreter_startup": sum(r["startup"] for r in results),
               "by_kind": {k: sum(r["kind"] == k for r in results) for k in sorted(set(kinds))},
               "unsound": len(bad), "wall_time_s": round(time.monotonic() - started, 1), "node_reader": use_node}
    print(json.dumps(summary) if args.json else "\n".join(f"{k}: {v}" for k, v in summary.items()))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
