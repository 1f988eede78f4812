"""Live view cost: SIL real-time factor and HIL lockstep speed with and without --live, measured in one run.

SIL (`nxtway sil --speed max`, the default scenario): no --live; --live and no
client; --live and one client reading every topic; --live and a client that
subscribed and then never reads. HIL (lockstep against the device emulator on
a pty): without --live, and with --live and one client reading. Each case runs
--repeat times, interleaved, and the best and median wall times are reported
The cost of an unwatched live view is also measured in-process, where it is
not lost in the noise: the Recorder's per-tick logging with and without it.
(the commands' own wall_time_s, so process start-up is not counted); the cost
per tick is the difference to the run without --live, divided by the ticks.

    python3 bench/live_view.py [--duration 20] [--hil-duration 10] [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.log_write import make_ticks  # noqa: E402
from hil_testing.foxglove_client import FoxgloveClient, live_url  # noqa: E402
from hil_testing.harness import NXTWAY, bridge_result, start_device  # noqa: E402
from logs.live import LiveServer, TeeWriter  # noqa: E402
from logs.mcap_writer import McapFileWriter  # noqa: E402
from logs.recorder import Recorder  # noqa: E402
from logs.schemas import INPUT_TOPIC, MODE_TOPIC, OUTPUT_TOPIC, SCENE_TOPIC, TF_TOPIC, TRUTH_TOPIC  # noqa: E402

SIL_TOPICS = [INPUT_TOPIC, OUTPUT_TOPIC, MODE_TOPIC, TRUTH_TOPIC, TF_TOPIC, SCENE_TOPIC]
HIL_TOPICS = [INPUT_TOPIC, OUTPUT_TOPIC, MODE_TOPIC]


def _client(proc: subprocess.Popen, topics: list[str], reading: bool) -> tuple[threading.Thread, dict]:
    """A client on the command's live view, in a thread: reading everything, or subscribing and then reading nothing."""
    got: dict = {"messages": 0}
    url = live_url(proc)

    def serve() -> None:
        client = FoxgloveClient(url, max_queue=None if reading else 1).connect()
        client.subscribe(topics)
        if reading:
            got["messages"] = len(client.receive_all(timeout_s=600))
        else:
            proc.wait()
        client.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return thread, got


def sil_case(case: str, duration_s: float, out: Path) -> dict:
    """One `nxtway sil --speed max` run in `case`: 'none' (no --live), 'idle' (no client), 'reading', 'stalled'."""
    cmd = [*NXTWAY, "sil", "--duration", str(duration_s), "--speed", "max", "--json", "--out", str(out)]
    if case != "none":
        cmd += ["--live", "127.0.0.1:0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    thread, got = _client(proc, SIL_TOPICS, case == "reading") if case in ("reading", "stalled") else (None, {})
    if case == "idle":
        live_url(proc)
    out_text, err = proc.communicate(timeout=1200)
    if thread is not None:
        thread.join(timeout=60)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"sil {case}: exit {proc.returncode}: {err}")
    result = json.loads(out_text.splitlines()[-1])
    return {"wall_s": result["wall_time_s"], "ticks": result["ticks"], **got}


def hil_case(with_live: bool, duration_s: float, out: Path) -> dict:
    """One lockstep HIL run against the device emulator, with or without --live and a reading client."""
    device = start_device(hold_port=True)
    try:
        cmd = [*NXTWAY, "hil", "--serial", device.port, "--json", "--handshake-timeout", "60", "--duration", str(duration_s), "--out", str(out)]
        if with_live:
            cmd += ["--live", "127.0.0.1:0"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        thread, got = _client(proc, HIL_TOPICS, True) if with_live else (None, {})
        code, result, err = bridge_result(proc, timeout_s=1200)
        if thread is not None:
            thread.join(timeout=60)
    finally:
        device.release_port()
        device.proc.kill()
        device.proc.communicate()
    if code not in (0, 1):
        raise SystemExit(f"hil: exit {code}: {err}")
    return {"wall_s": result["wall_time_s"], "ticks": result["ticks"], **got}


def recorder_cost(ticks: int, repeat: int, tmp: Path) -> dict:
    """In-process, interleaved: us per tick of Recorder.record_tick + record_truth without --live and with a live view nobody watches."""
    samples = make_ticks(1000)
    best = {"without_live": float("inf"), "live_no_client": float("inf")}
    with LiveServer("127.0.0.1", 0) as live:
        for _ in range(repeat):
            for case in best:
                t0 = time.perf_counter()
                with Recorder(tmp / f"rec-{case}.mcap", {"nxtway.run": {"kind": "sil"}}, live=live if case == "live_no_client" else None) as rec:
                    for k in range(ticks):
                        tick_rec, truth = samples[k % 1000]
                        rec.record_tick(tick_rec, k * 4_000_000)
                        rec.record_truth(truth, k, k * 4_000_000)
                best[case] = min(best[case], time.perf_counter() - t0)
    out = {case: round(s / ticks * 1e6, 3) for case, s in best.items()}
    out["extra_us_per_tick"] = round(out["live_no_client"] - out["without_live"], 3)
    return out


def tee_cost(messages: int, repeat: int, tmp: Path) -> dict:
    """In-process, interleaved: us per message written to the MCAP file alone, and through the TeeWriter with a live view nobody watches."""
    payload = b'{"a":' + b"1" * 600 + b"}"
    best = {"file": float("inf"), "tee_no_client": float("inf")}
    with LiveServer("127.0.0.1", 0) as live:
        for rep in range(repeat):
            for case in best:
                writer = McapFileWriter(tmp / f"tee-{case}-{rep}.mcap")
                if case == "tee_no_client":
                    writer = TeeWriter(writer, live.writer())
                channel = writer.register_channel(f"/bench{rep}", "json", writer.register_schema("Bench", "jsonschema", b"{}"))
                add = writer.add_message
                t0 = time.perf_counter()
                for k in range(messages):
                    add(channel, k, payload, k)
                best[case] = min(best[case], time.perf_counter() - t0)
                writer.finish()
    out = {case: round(s / messages * 1e6, 3) for case, s in best.items()}
    out["extra_us_per_message"] = round(out["tee_no_client"] - out["file"], 3)
    return out


def _summary(runs: list[dict]) -> dict:
    walls = [r["wall_s"] for r in runs]
    ticks = runs[0]["ticks"]
    best = min(walls)
    out = {"ticks": ticks, "best_wall_s": best, "median_wall_s": statistics.median(walls), "best_realtime_factor": round(ticks * 0.004 / best, 1),
           "best_us_per_tick": round(best / ticks * 1e6, 2)}
    if "messages" in runs[0]:
        out["messages_received"] = [r["messages"] for r in runs]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per SIL run")
    ap.add_argument("--hil-duration", type=float, default=10.0, help="run seconds per HIL run (0: skip HIL)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sil_cases = ("none", "idle", "reading", "stalled")
    sil: dict[str, list[dict]] = {c: [] for c in sil_cases}
    hil: dict[str, list[dict]] = {"without": [], "with_client": []}
    with tempfile.TemporaryDirectory() as tmp:
        logging = recorder_cost(30_000, max(args.repeat, 5), Path(tmp))
        tee = tee_cost(200_000, max(args.repeat, 5), Path(tmp))
        for k in range(args.repeat):
            for case in sil_cases:
                sil[case].append(sil_case(case, args.duration, Path(tmp) / f"sil-{case}-{k}.mcap"))
            if args.hil_duration > 0:
                hil["without"].append(hil_case(False, args.hil_duration, Path(tmp) / f"hil-{k}.mcap"))
                hil["with_client"].append(hil_case(True, args.hil_duration, Path(tmp) / f"hil-live-{k}.mcap"))
    report = {"load_average": os.getloadavg(), "recorder_us_per_tick": logging, "message_us": tee, "sil": {c: _summary(r) for c, r in sil.items()}}
    base = report["sil"]["none"]["best_us_per_tick"]
    for case in sil_cases[1:]:
        report["sil"][case]["extra_us_per_tick"] = round(report["sil"][case]["best_us_per_tick"] - base, 2)
    if args.hil_duration > 0:
        report["hil_lockstep"] = {c: _summary(r) for c, r in hil.items()}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"load average {report['load_average'][0]:.2f}; best of {args.repeat}, SIL {args.duration:g} s simulated, --speed max")
    print(f"  logging one SIL tick in-process (Recorder, 30000 ticks, best of {max(args.repeat, 5)}): {logging['without_live']} us without --live, "
          f"{logging['live_no_client']} us with a live view and no client (+{logging['extra_us_per_tick']} us/tick)")
    print(f"  one message in-process (200000 messages, best of {max(args.repeat, 5)}): {tee['file']} us to the file alone, "
          f"{tee['tee_no_client']} us through the tee with a live view and no client (+{tee['extra_us_per_message']} us/message)")
    for case, s in report["sil"].items():
        extra = f", +{s['extra_us_per_tick']} us/tick" if "extra_us_per_tick" in s else ""
        got = f", messages received {s['messages_received']}" if "messages_received" in s else ""
        print(f"  sil live={case:<8} {s['best_realtime_factor']:>7}x real time ({s['best_us_per_tick']} us/tick{extra}; "
              f"median wall {s['median_wall_s']:.2f} s){got}")
    for case, s in report.get("hil_lockstep", {}).items():
        got = f", messages received {s['messages_received']}" if "messages_received" in s else ""
        print(f"  hil lockstep {case:<12} {s['best_us_per_tick']} us/tick ({s['best_realtime_factor']}x real time; "
              f"median wall {s['median_wall_s']:.2f} s){got}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
