"""Stress the live view: hundreds of `nxtway sil --live` runs with clients that read, stall, vanish or pile up, and signals at any moment.

Each iteration draws (seeded) a run length, a pace, a client behaviour and a
signal: no client; one reading everything; one that subscribes and stops
reading (nor answers pings); one that connects, reads a little and resets the
connection; three readers at once; and SIGINT or SIGTERM at a random moment,
or none. Every run must exit within a bound with the exit status its case
allows (0/1 finished, 130 interrupted; a signal that comes after the command
returned is ignored, never a death by signal), no reading client has a
subscription refused as "Unknown channel ID" for a channel still open (the
client does not retry), and its log is then checked with an
independent reader, mcap's own (`mcap.reader.make_reader`): it opens, its
summary is there, input and output counts agree, a finished run holds every
tick, an interrupted one says why (`nxtway.aborted`; a signal after the run's end leaves a finished log); and what a reading
client received is a contiguous run of the log's `/firmware/output` messages,
byte for byte, up to the end of the run.

    python3 bench/live_stress.py [--iterations 200] [--seed 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from hil_testing.foxglove_client import FoxgloveClient, live_url  # noqa: E402
from hil_testing.harness import NXTWAY  # noqa: E402
from logs.schemas import INPUT_TOPIC, OUTPUT_TOPIC, TF_TOPIC, TRUTH_TOPIC  # noqa: E402

CLIENTS = ("none", "reading", "stalled", "reset", "three")
SIGNALS = (None, None, signal.SIGINT, signal.SIGTERM)
EXIT_BOUND_S = 60.0


def _reader(url: str, got: list, errors: list, refused: list) -> None:
    client = FoxgloveClient(url)
    try:
        client.connect()
        client.subscribe([OUTPUT_TOPIC])
        got.extend(client.receive_all(timeout_s=EXIT_BOUND_S))
    except Exception as exc:  # noqa: BLE001 - a client's failure is a finding, judged by the check (a signalled run may end before it subscribed)
        errors.append(f"reader: {type(exc).__name__}: {exc}")
    finally:  # the test client does not retry: a subscription refused as "Unknown channel ID" for an open channel is a finding in every run
        refused += [f"reader: subscription refused, channel {c} unknown though never unadvertised" for c in client.refused_open_channels()]


def _stalled(url: str, done: threading.Event, errors: list) -> None:
    try:
        client = FoxgloveClient(url, max_queue=1, keepalive=False).connect()
        client.subscribe([INPUT_TOPIC, OUTPUT_TOPIC, TRUTH_TOPIC, TF_TOPIC])
        done.wait(EXIT_BOUND_S)
        client.close()
    except Exception as exc:  # noqa: BLE001
        errors.append(f"stalled: {type(exc).__name__}: {exc}")  # (judged like the reader's)


def _reset(url: str, rng: random.Random, errors: list) -> None:
    try:
        client = FoxgloveClient(url).connect()
        client.subscribe([OUTPUT_TOPIC, TRUTH_TOPIC])
        time.sleep(rng.uniform(0.0, 0.5))
        raw = client._ws.socket
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # close with RST: the peer vanishes
        raw.close()
    except Exception:  # noqa: BLE001 - a client that tears its own connection down may trip over it: not the run's doing
        pass


def check_log(path: Path, interrupted: bool, ticks: int | None) -> tuple[list[bytes], list[str]]:
    """The log's /firmware/output payloads and the problems an independent reader (mcap's) finds."""
    problems: list[str] = []
    outputs: list[bytes] = []
    counts: Counter = Counter()
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                problems.append("no summary section")
            for _schema, channel, message in reader.iter_messages():
                counts[channel.topic] += 1
                if channel.topic == OUTPUT_TOPIC:
                    outputs.append(message.data)
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    except Exception as exc:  # noqa: BLE001
        return outputs, [f"mcap reader: {type(exc).__name__}: {exc}"]
    if counts[INPUT_TOPIC] != counts[OUTPUT_TOPIC]:
        problems.append(f"{counts[INPUT_TOPIC]} inputs but {counts[OUTPUT_TOPIC]} outputs")
    finished = "nxtway.result" in metadata
    if interrupted and not finished and "nxtway.aborted" not in metadata:
        problems.append("interrupted before its end, but no nxtway.aborted metadata")  # (a signal after the run's end leaves a finished log)
    if not interrupted and not finished:
        problems.append("finished, but no nxtway.result metadata")
    if ticks is not None and counts[OUTPUT_TOPIC] != ticks:
        problems.append(f"finished with {ticks} ticks, but {counts[OUTPUT_TOPIC]} outputs in the log")
    return outputs, problems


def one(k: int, rng: random.Random, tmp: Path) -> dict:
    """One iteration; its case and the problems found (none: it passed)."""
    duration = rng.choice((0.5, 1.0, 2.0))
    speed = rng.choice(("max", "4", "1"))
    client = rng.choice(CLIENTS)
    sig = rng.choice(SIGNALS)
    log = tmp / f"run-{k}.mcap"
    cmd = [*NXTWAY, "sil", "--duration", str(duration), "--speed", speed, "--json", "--out", str(log), "--live", "127.0.0.1:0"]
    case = {"k": k, "duration_s": duration, "speed": speed, "client": client, "signal": sig.name if sig else None}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    problems: list[str] = []
    client_errors: list[str] = []
    refused: list[str] = []
    threads: list[threading.Thread] = []
    received: list[list] = []
    done = threading.Event()
    try:
        url = live_url(proc)
        if client in ("reading", "three"):
            for _ in range(1 if client == "reading" else 3):
                got: list = []
                received.append(got)
                threads.append(threading.Thread(target=_reader, args=(url, got, client_errors, refused), daemon=True))
        elif client == "stalled":
            threads.append(threading.Thread(target=_stalled, args=(url, done, client_errors), daemon=True))
        elif client == "reset":
            threads.append(threading.Thread(target=_reset, args=(url, rng, client_errors), daemon=True))
        for t in threads:
            t.start()
        if sig is not None:
            time.sleep(rng.uniform(0.0, duration / (4.0 if speed == "max" else 1.0)))
            proc.send_signal(sig)
        try:
            out, err = proc.communicate(timeout=EXIT_BOUND_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            problems.append(f"did not exit within {EXIT_BOUND_S:g} s")
    finally:
        done.set()
        for t in threads:
            t.join(timeout=EXIT_BOUND_S)
    code = proc.returncode
    interrupted = code == 130
    allowed = (0, 1, 130) if sig is not None else (0, 1)  # a signal after the command returned is ignored (nxtway.cli.entry)
    if code not in allowed:
        problems.append(f"exit {code}: {err.strip()[-300:]}")
    if sig is None:
        problems += client_errors
    problems += refused
    if "Traceback" in err:
        problems.append(f"traceback: {err.strip()[-300:]}")
    ticks = json.loads(out.splitlines()[-1])["ticks"] if out.strip() and not interrupted else None
    if log.exists():
        outputs, log_problems = check_log(log, interrupted, ticks)
        problems += log_problems
        for got in received:
            payloads = [m.payload for m in got]
            if not payloads and sig is None:
                problems.append("a reading client got nothing")
            elif payloads:
                try:
                    start = outputs.index(payloads[0])
                except ValueError:
                    problems.append("a reading client's first message is not in the log")
                    continue
                if payloads != outputs[start:start + len(payloads)]:
                    problems.append("a reading client's messages are not a contiguous run of the log's")
                elif sig is None and start + len(payloads) != len(outputs):
                    problems.append(f"a reading client missed the last {len(outputs) - start - len(payloads)} messages")
        log.unlink()
    elif code in (0, 1):
        problems.append("no log")
    return {**case, "exit": code, "problems": problems}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    failures = []
    cases: Counter = Counter()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.iterations):
            result = one(k, rng, Path(tmp))
            cases[(result["client"], result["signal"] or "-")] += 1
            if result["problems"]:
                failures.append(result)
                print(f"#{k} FAILED {result}", file=sys.stderr, flush=True)
    report = {"iterations": args.iterations, "seed": args.seed, "failed": len(failures), "wall_s": round(time.monotonic() - t0, 1),
              "load_average": os.getloadavg(), "cases": {f"{c}/{s}": n for (c, s), n in sorted(cases.items())}, "failures": failures}
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{args.iterations} runs, {len(failures)} failed, {report['wall_s']} s (load {report['load_average'][0]:.2f})")
        print("cases: " + ", ".join(f"{k} {v}" for k, v in report["cases"].items()))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
