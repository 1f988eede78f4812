"""A summary of one MCAP log, computed in one streaming pass, and its verdict: what `nxtway info` prints.

A run's ticks are those of its firmware (/firmware/input); a device
emulator's log has no firmware, and its ticks are the samples it sent
(/device/sensor). The verdict (docs/logs.md, "What `nxtway info` says") is
one of VERDICT_EXIT's; a file with nothing of an nxtway log to summarise
(empty, not MCAP, another program's MCAP file, nothing readable after the
magic) is an NxtwayError instead.
"""

from __future__ import annotations

import os
from typing import Any

import orjson

from core.errors import NxtwayError
from core.records import DriveCommand, Mode, SensorSample, out_of_type
from logs.reader import MAGIC, TRUNCATION_SAID, LogReader
from logs.schemas import DEVICE_ACTUATOR_TOPIC, DEVICE_SENSOR_TOPIC, FAULT_TOPIC, INPUT_TOPIC, LINK_TOPIC, MODE_TOPIC, OUTPUT_TOPIC

MAX_LISTED = 100  # events and faults kept for the report (the counts are always complete)
_MODE_NAMES = {m.value: m.name for m in Mode}
# the verdicts of a log with something to summarise -> the exit code of `nxtway info` (2 is for the NxtwayErrors)
VERDICT_EXIT = {"finished": 0, "truncated": 3, "corrupt": 3}
_NXTWAY_TOPICS = {INPUT_TOPIC, OUTPUT_TOPIC, MODE_TOPIC, DEVICE_SENSOR_TOPIC, DEVICE_ACTUATOR_TOPIC}
_NO_FOOTER = "the log has no footer"
_NO_MAGIC = "the closing MCAP magic is damaged (the footer record before it is intact): the file was finished, then corrupted"


def summarize(path: str | os.PathLike) -> dict[str, Any]:
    """Duration, ticks, channels, run and scenario, result, mode timeline, faults, overruns, saturations, problems."""
    with LogReader(path) as reader:
        reader.require_readable()
        meta = reader.metadata()
        counts: dict[str, int] = {c.topic: 0 for c in reader.channels.values()}
        first_tick = last_tick = first_ns = last_ns = None
        mode_events: list[dict] = []
        n_mode_events = 0
        faults: list[dict] = []
        n_faults = 0
        initial_mode = None
        overruns = 0
        overrun_ticks: list[int] = []
        balancing = saturated = 0
        link_stats_payload = None
        misshapen: dict[str, int] = {}
        malformed: list[str] = []  # inputs no device can send (core.records.out_of_type), which replay stops at
        for topic, log_time, _seq, payload in reader.raw_messages():
            counts[topic] = counts.get(topic, 0) + 1
            try:
                if topic == INPUT_TOPIC or topic == DEVICE_SENSOR_TOPIC:
                    if first_ns is None:
                        first_ns = log_time
                    last_ns = log_time
                    if topic == INPUT_TOPIC:
                        problem = _input_problem(payload)
                        if problem is not None:
                            malformed.append(problem)
                elif topic == OUTPUT_TOPIC:
                    out = _loads(payload)
                    if out is None:
                        raise ValueError("not a JSON object")
                    tick = out.get("tick")
                    if first_tick is None:
                        first_tick = tick
                        initial_mode = out.get("actuator", {}).get("mode")
                    last_tick = tick
                    act = out.get("actuator", {})
                    if act.get("mode") == Mode.BALANCING:
                        balancing += 1
                        if abs(act.get("pwm_l", 0)) >= 100 or abs(act.get("pwm_r", 0)) >= 100:
                            saturated += 1
                    n_over = out.get("timing", {}).get("overruns", 0)
                    if n_over > overruns and len(overrun_ticks) < MAX_LISTED:
                        overrun_ticks.append(tick)
                    overruns = max(overruns, n_over)
                elif topic == MODE_TOPIC:
                    n_mode_events += 1
                    ev = _loads(payload)
                    if ev is not None and len(mode_events) < MAX_LISTED:
                        mode_events.append({"tick": ev.get("tick"), "time_s": log_time / 1e9, "from": _name(ev.get("from_mode")),
                                            "to": _name(ev.get("to_mode")), "reason": ev.get("reason", "")})
                elif topic == LINK_TOPIC:
                    link_stats_payload = payload
                elif topic == FAULT_TOPIC:
                    n_faults += 1
                    f = _loads(payload)
                    if f is not None and len(faults) < MAX_LISTED:
                        faults.append({**f, "time_s": log_time / 1e9})
            except (AttributeError, TypeError, ValueError):  # valid JSON of another shape (a chunk without CRC)
                misshapen[topic] = misshapen.get(topic, 0) + 1
        run = meta.get("nxtway.run", {})
        result = meta.get("nxtway.result")
        ranges = meta.get("nxtway.range_report") or {}
        period_s = run.get("tick_period_us", 4000) / 1e6
        ticks = counts.get(INPUT_TOPIC, 0) or counts.get(DEVICE_SENSOR_TOPIC, 0)
        problems = list(reader.problems) + [f"{n} message(s) on {topic} do not have the fields nxtway writes and were skipped"
                                            for topic, n in misshapen.items()]
        if malformed:
            problems.append(f"{len(malformed)} tick(s) on {INPUT_TOPIC} hold inputs no device can send (replay stops there), "
                            f"the first: {malformed[0]}")
        _require_nxtway(reader, meta, path)
        verdict, problems = _verdict(reader, problems)
        return {
            "log": str(path),
            "size_bytes": reader.size,
            "profile": reader.profile,
            "library": reader.library,
            "verdict": verdict,
            "complete": verdict == "finished",
            "finished": reader.finished,
            "run": run,
            "scenario": (meta.get("nxtway.scenario") or {}).get("name", run.get("scenario_name")),
            "passed": result.get("passed") if isinstance(result, dict) else None,
            "ended": result.get("ended") if isinstance(result, dict) else None,
            "criteria": result.get("criteria", []) if isinstance(result, dict) else [],
            "result_summary": result.get("summary", {}) if isinstance(result, dict) else {},
            "aborted": (meta.get("nxtway.aborted") or {}).get("reason"),
            "ticks": ticks,
            "first_tick": first_tick,
            "last_tick": last_tick,
            "start_s": first_ns / 1e9 if first_ns is not None else None,
            "duration_s": (last_ns - first_ns) / 1e9 + period_s if first_ns is not None else 0.0,
            "channels": counts,
            "initial_mode": _name(initial_mode) if initial_mode is not None else None,
            "mode_events": mode_events,
            "mode_event_count": n_mode_events,
            "faults": faults,
            "fault_count": n_faults,
            "overruns": overruns,
            "overrun_ticks": overrun_ticks,
            "pwm_saturation_pct": 100.0 * saturated / balancing if balancing else 0.0,
            "saturations": {k: v.get("saturations", 0) for k, v in ranges.items() if isinstance(v, dict)},
            "link_stats": _loads(link_stats_payload) if link_stats_payload is not None else None,
            "metadata": sorted(meta),
            "problems": problems,
        }


def _require_nxtway(reader: LogReader, meta: dict, path: str | os.PathLike) -> None:
    """NxtwayError unless the file holds something of an nxtway log: its profile, an nxtway.* metadata record or a firmware/device channel."""
    if reader.profile == "nxtway" or any(name.startswith("nxtway.") for name in meta):
        return
    if any(c.topic in _NXTWAY_TOPICS for c in reader.channels.values()):
        return
    if reader.profile is None and not reader.channels:
        what = "it ends before its first record (truncated)" if reader.size <= len(MAGIC) + 9 else "no valid MCAP record follows (corrupt)"
        raise NxtwayError(f"{path}: nothing readable: the file starts with the MCAP magic but {what}")
    topics = ", ".join(sorted(c.topic for c in reader.channels.values())[:5]) or "none"
    raise NxtwayError(f"{path}: not an nxtway log: an MCAP file with profile {reader.profile or '(none)'!r}, "
                      f"no nxtway metadata and no nxtway channel (channels: {topics})")


def _verdict(reader: LogReader, problems: list[str]) -> tuple[str, list[str]]:
    """finished, truncated or corrupt, and the problems in those terms.

    A file that ends with its footer record and closing magic was finished by its writer: whatever cannot be read in it
    is corruption, even where the reader's scan ran off the end (a bit-flipped length). A file without them is
    truncated if the only damage is where it stops, corrupt if there is damage before that."""
    if not problems:
        return "finished", problems
    if reader.closed_by_writer:
        return "corrupt", [_NO_MAGIC if p.startswith(_NO_FOOTER) else p for p in problems]
    truncation_only = all(p.startswith(_NO_FOOTER) or TRUNCATION_SAID in p for p in problems)
    return ("truncated" if truncation_only else "corrupt"), problems


def format_summary(s: dict[str, Any]) -> list[str]:
    """The human-readable `nxtway info` lines."""
    run = s["run"]
    verdict = _VERDICT_TEXT[s["verdict"]] + (", the run aborted" if s["aborted"] and s["verdict"] == "finished" else "")
    lines = [f"log: {s['log']} ({s['size_bytes'] / 1e6:.2f} MB, {verdict})"]
    if run:
        firmware = ("no firmware" if run.get("kind") == "device"
                    else f"firmware {run.get('firmware_version', '?')} ({run.get('firmware_implementation', 'py')})")
        lines.append(f"run: {run.get('kind', '?')}, software {run.get('software_version', '?')}, {firmware}, seed {run.get('seed', '?')}")
        if run.get("command_line"):
            lines.append(f"command: {run['command_line']}")
    else:
        lines.append("run: no sim.run metadata")
    if s["scenario"] is not None:
        verdict = {True: "PASSED", False: "FAILED", None: "no result recorded (the run did not finish)"}[s["passed"]]
        if run.get("kind") == "device" and s["ended"] is not None:
            verdict = f"device session ended ({s['ended']})"
        lines.append(f"scenario: {s['scenario']}: {verdict}")
        for c in s["criteria"]:
            lines.append(f"  {'ok  ' if c.get('passed') else 'FAIL'} {c.get('name')}: {c.get('value')} (limit {c.get('limit')})")
    if s["aborted"]:
        lines.append(f"aborted: {s['aborted']}")
    first = f", ticks {s['first_tick']}..{s['last_tick']}" if s["first_tick"] is not None else ""
    lines.append(f"duration: {s['duration_s']:.3f} s, {s['ticks']} ticks{first}")
    lines.append("channels:")
    for topic, n in s["channels"].items():
        lines.append(f"  {topic:<20} {n:>9} messages")
    if s["first_tick"] is None:
        lines.append("firmware: no firmware output in this log, so no modes, overruns or saturations to report"
                     + (" (a device emulator's log: the bridge's log holds them)" if (run or {}).get("kind") == "device" else ""))
        if s["fault_count"]:
            _report_faults(lines, s)
        _report_link_and_problems(lines, s)
        return lines
    lines.append(f"modes: starts {s['initial_mode'] or '?'}, {s['mode_event_count']} transition(s)")
    for ev in s["mode_events"]:
        change = ev["to"] if ev["from"] == ev["to"] else f"{ev['from']} -> {ev['to']}"
        lines.append(f"  t={ev['time_s']:9.3f} s  tick {str(ev['tick']):>7}  {change}: {ev['reason']}")
    _more(lines, s["mode_event_count"], len(s["mode_events"]), "transitions")
    _report_faults(lines, s)
    over = f" (first at tick {s['overrun_ticks'][0]})" if s["overrun_ticks"] else ""
    lines.append(f"task overruns: {s['overruns']}{over}")
    lines.append(f"PWM saturated: {s['pwm_saturation_pct']:.2f}% of balancing ticks")
    sat = {k: v for k, v in s["saturations"].items() if v}
    if s["saturations"]:
        lines.append("fixed-point saturations: " + (", ".join(f"{k} {v}" for k, v in sat.items()) if sat else "none"))
    else:
        lines.append("fixed-point saturations: no range report in the log")
    _report_link_and_problems(lines, s)
    return lines


def _report_faults(lines: list[str], s: dict[str, Any]) -> None:
    lines.append(f"faults: {s['fault_count']}")
    for f in s["faults"]:
        lines.append(f"  t={f['time_s']:9.3f} s  tick {str(f.get('tick')):>7}  {f.get('source')} code {f.get('code')}: {f.get('detail')}")
    _more(lines, s["fault_count"], len(s["faults"]), "faults")


def _report_link_and_problems(lines: list[str], s: dict[str, Any]) -> None:
    if s["link_stats"]:
        lines.append("link (last stats): " + ", ".join(f"{k} {v}" for k, v in s["link_stats"].items() if k != "tick"))
    for p in s["problems"]:
        lines.append(f"problem: {p}")


_VERDICT_TEXT = {
    "finished": "finished",
    "truncated": "TRUNCATED: the recording did not finish; what was written before the cut is summarised",
    "corrupt": "CORRUPT: damaged after it was written; what can be read is summarised",
}


def _more(lines: list[str], total: int, shown: int, what: str) -> None:
    if total > shown:
        lines.append(f"  ... and {total - shown} more {what}")


def _name(mode: Any) -> str:
    return _MODE_NAMES.get(mode, str(mode))


def _input_problem(payload: bytes) -> str | None:
    """Why a /firmware/input message is not a tick a device could have sent (ValueError: not of the shape nxtway writes)."""
    msg = _loads(payload)
    if msg is None or not isinstance(msg.get("sensor"), dict) or not isinstance(msg.get("command"), dict):
        raise ValueError("not a tick's input")
    sensor, command = SensorSample(**msg["sensor"]), DriveCommand(**msg["command"])  # TypeError: missing or unknown fields
    problem = out_of_type(sensor) or out_of_type(command)
    return None if problem is None else f"tick {msg.get('tick')}: {problem}"


def _loads(payload: bytes) -> dict | None:
    try:
        data = orjson.loads(payload)
    except orjson.JSONDecodeError:
        return None
    return data if isinstance(data, dict) else None
