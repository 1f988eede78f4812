"""Replay: rerun the firmware on a recorded log's inputs and compare its outputs bit for bit.

The firmware is rebuilt from the log's "nxtway.firmware_config" metadata and
run by the one run layer (sim.run) against a ReplayHal that serves each
recorded tick's SensorSample and DriveCommand (the runner's stop request
included: it is an input like any other), from the very first tick
(calibration included); each tick's ActuatorCommand, ControllerState and
mode events are compared with the recorded ones. With overrides (--set) the
differences are the point: the report gives the max and RMS difference per
output instead.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.errors import NxtwayError, refuse_output_over_input
from core.records import ActuatorCommand, ControllerState, DriveCommand, SensorSample, TickRecord, out_of_type
from firmware_py.config import FIRMWARE_VERSION, FirmwareConfig
from logs.live import LiveServer
from logs.reader import LogReader
from logs.recorder import LOG_FORMAT_VERSION
from sim.live_replay import RecordedChannels
from sim.run import DEFAULT_FIRMWARE, RunEnded, RunSession, run_record

_OUTPUT_FIELDS = tuple(("actuator", f) for f in ActuatorCommand.FIELDS) + tuple(("state", f) for f in ControllerState.FIELDS)
_REPLACED_METADATA = ("nxtway.range_report", "nxtway.result", "nxtway.aborted", "nxtway.firmware_config", "nxtway.run")


class ReplayError(NxtwayError):
    """The log cannot be replayed (missing metadata, other firmware version or log format, no ticks)."""


class ReplayHal:
    """The HAL of a replay: serves one recorded tick's sensor sample and command, exactly once each."""

    def __init__(self) -> None:
        self._sensor: SensorSample | None = None
        self._command: DriveCommand | None = None
        self._time_us = 0
        self._time_ns = 0
        self.written: ActuatorCommand | None = None

    def load(self, sensor: SensorSample, command: DriveCommand, time_us: int, time_ns: int = 0) -> None:
        """Make the next tick's inputs available (the firmware must consume each exactly once), with its log time."""
        if self._sensor is not None:
            raise ReplayError("replay: the firmware did not read the sensors of the previous tick")
        self._sensor, self._command, self._time_us, self._time_ns = sensor, command, time_us, time_ns

    def read_sensors(self) -> SensorSample:
        """The recorded sample of this tick."""
        s = self._sensor
        if s is None:
            raise ReplayError("replay: the firmware read the sensors twice in one tick")
        self._sensor = None
        return s

    def read_command(self) -> DriveCommand:
        """The recorded drive command of this tick."""
        return self._command

    def write_actuators(self, command: ActuatorCommand) -> None:
        """Keep what the firmware wrote (compared by the replay loop)."""
        self.written = command

    def now_us(self) -> int:
        """The recorded time base at the start of the tick (constant within the tick: replayed task times are 0)."""
        return self._time_us

    def tick_time_ns(self) -> int:
        """The recorded log time of the tick being replayed."""
        return self._time_ns


@dataclass
class ReplayReport:
    """The outcome of a replay."""

    log: str
    ticks: int
    identical: bool
    first_divergence: dict[str, Any] | None
    diverged_ticks: int
    overrides: dict[str, str] = field(default_factory=dict)
    differences: dict[str, dict[str, Any]] | None = None
    problems: list[str] = field(default_factory=list)
    stopped_early: str | None = None
    out: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The --json object."""
        return {
            "log": self.log, "ticks": self.ticks, "identical": self.identical, "first_divergence": self.first_divergence,
            "diverged_ticks": self.diverged_ticks, "overrides": self.overrides, "differences": self.differences,
            "complete": not self.problems and self.stopped_early is None, "stopped_early": self.stopped_early,
            "problems": self.problems, "out": self.out,
        }


def config_from_log(metadata: Mapping[str, dict], log: str) -> FirmwareConfig:
    """The firmware configuration of the recorded run; a clear ReplayError if the log cannot give it."""
    run = metadata.get("nxtway.run")
    if run is None:
        raise ReplayError(f"{log}: cannot replay: the log has no 'nxtway.run' metadata (firmware version, kind of run); "
                          "it was not written by nxtway, or its first bytes are damaged")
    if run.get("kind") == "device":
        raise ReplayError(f"{log}: cannot replay: this is a device emulator's log (plant truth, samples sent, commands applied); "
                          "no firmware ran in it: replay the bridge's log of the same session")
    log_format = run.get("log_format_version", 1)
    if log_format != LOG_FORMAT_VERSION:
        raise ReplayError(f"{log}: cannot replay: the log is in log format {log_format}, this nxtway replays log format {LOG_FORMAT_VERSION}"
                          + (" (format 1 logged the runner's stop request only as a mode event, not as an input)" if log_format == 1 else "")
                          + "; replay it with the nxtway version that recorded it")
    version = run.get("firmware_version")
    if version is None:
        raise ReplayError(f"{log}: cannot replay: 'nxtway.run' metadata has no firmware_version")
    if version != FIRMWARE_VERSION:
        raise ReplayError(f"{log}: cannot replay: recorded with firmware {version}, this is firmware {FIRMWARE_VERSION}; "
                          "the outputs would not be bit-exact (replay it with the nxtway version that recorded it)")
    table = metadata.get("nxtway.firmware_config")
    if table is None:
        raise ReplayError(f"{log}: cannot replay: the log has no 'nxtway.firmware_config' metadata (the firmware settings of the run)")
    return FirmwareConfig.from_mapping(table, source=f"{log}: nxtway.firmware_config")


def parse_overrides(items: list[str] | None) -> dict[str, str]:
    """KEY=VALUE strings (from --set) as a dict of firmware settings; a clear error for anything else. KEY is spelled as a
    sweep's and `nxtway sil --set`'s keys (firmware.k_i, firmware.k_f.1) or, short, as the setting alone (k_i); a replay
    feeds the firmware the recorded inputs, so no other table of the scenario can change."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or not value.strip():
            raise NxtwayError(f"--set {item!r}: expected KEY=VALUE, e.g. --set firmware.k_i=-0.5 or --set firmware.k_f.1=-30")
        table, dot, rest = key.partition(".")
        if dot and table == "firmware":
            key = rest
        elif dot and table != "k_f" or key in SCENARIO_KEYS:
            raise NxtwayError(f"--set {key}: a replay feeds the firmware the recorded inputs: only its settings can change "
                              f"(firmware.KEY=VALUE, e.g. firmware.k_i=-0.5), not {key!r}")
        out[key] = value.strip()
    return out


SCENARIO_KEYS = ("seed", "duration_s", "name", "description")  # top-level scenario keys, which a replay cannot change


def replay_log(path: str | os.PathLike, out: str | os.PathLike | None = None, overrides: Mapping[str, str] | None = None,
               implementation: str = DEFAULT_FIRMWARE, live: LiveServer | None = None, speed: float | None = None) -> ReplayReport:
    """Replay a log; with `overrides` (a what-if run) measure the differences instead of failing on them.

    With `live`, the replay and the recording's other channels go to that live view; `speed` paces it (1: the recorded pace).
    """
    log = str(path)
    overrides = dict(overrides or {})
    with LogReader(path) as reader:
        reader.require_readable()
        metadata = reader.metadata()
        config = config_from_log(metadata, log)
        if overrides:
            config = config.with_overrides(overrides)
        if out is not None:
            refuse_output_over_input(out, {log: "the log being replayed"}, "--out")
        out_metadata = _out_metadata(metadata, config, log, overrides, implementation)
        with RunSession("replay", config, None if out is None else Path(out), out_metadata, implementation, live=live, speed=speed) as run:
            hal = ReplayHal()
            replayer = _Replayer(hal, reader, log, bool(overrides))
            run.observe(replayer)
            recorded = RecordedChannels(path, live) if live is not None else None
            if recorded is not None:
                run.observe(recorded)
            try:
                if replayer.load_first():
                    run.run(hal, sys.maxsize)
            finally:
                if recorded is not None:
                    recorded.close()
            report = replayer.report()
            report.overrides = overrides
            report.out = str(out) if out is not None else None
            run.finish({"passed": report.identical,
                        "criteria": [{"name": "identical_to_recording", "passed": report.identical, "value": report.diverged_ticks, "limit": 0}],
                        "replay": {k: v for k, v in report.to_json().items() if k != "out"}})
    return report


def _out_metadata(metadata: Mapping[str, dict], config: FirmwareConfig, log: str, overrides: dict[str, str], implementation: str) -> dict[str, dict]:
    """The replayed log's metadata: the recording's, with a new run record and the configuration replayed."""
    keep = {k: v for k, v in metadata.items() if k not in _REPLACED_METADATA}
    recorded = metadata.get("nxtway.run", {})
    run = {**recorded, **run_record("replay", recorded.get("seed"), recorded.get("scenario_name", ""), implementation),
           "replay_of": log, "overrides": overrides}
    return {"nxtway.run": run, "nxtway.firmware_config": config.to_dict(), **keep}


class _Replayer:
    """Replay's own observer: compares each replayed tick with the recorded one, then serves the next recorded tick."""

    def __init__(self, hal: ReplayHal, reader: LogReader, log: str, what_if: bool):
        self._hal = hal
        self._reader = reader
        self._log = log
        self._source: Iterator[tuple[int, TickRecord]] = reader.timed_ticks()
        self._recorded: TickRecord | None = None
        self._stats = {f"{part}.{f.name}": [0.0, 0.0] for part, f in _OUTPUT_FIELDS} if what_if else None
        self.ticks = 0
        self.diverged = 0
        self.first: dict[str, Any] | None = None
        self.stopped_early: str | None = None

    def load_first(self) -> bool:
        """Serve the log's first tick, which must be tick 0 (a ReplayError if there is none); False if it is malformed."""
        got = next(self._source, None)
        if got is None:
            raise ReplayError(f"{self._log}: cannot replay: no complete tick could be read" + _problems_suffix(self._reader))
        if got[1].timing.tick != 0:
            raise ReplayError(f"{self._log}: cannot replay: the first readable tick is {got[1].timing.tick}, not 0 "
                              "(replay needs every tick from the start)" + _problems_suffix(self._reader))
        return self._serve(*got)

    def _serve(self, time_ns: int, recorded: TickRecord) -> bool:
        """Make the recorded tick the firmware's next one; False (and why, in stopped_early) if its inputs are of a kind no
        device can send: the replay stops there, as at a damaged part of the log, for either firmware alike."""
        problem = out_of_type(recorded.sensor) or out_of_type(recorded.command)
        if problem is not None:
            tick = recorded.timing.tick
            self.stopped_early = f"tick {tick}: {problem} (a malformed tick: no device can send it); replay stopped at tick {tick}"
            return False
        self._recorded = recorded
        self._hal.load(recorded.sensor, recorded.command, recorded.timing.time_us, time_ns)
        return True

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """Compare one replayed tick; raises RunEnded at the end of the log or before a missing tick."""
        recorded = self._recorded
        got_act, got_state = rec.actuator.values(), rec.state.values()
        rec_act, rec_state = recorded.actuator.values(), recorded.state.values()
        if got_act != rec_act or got_state != rec_state or rec.events != recorded.events:
            self.diverged += 1
            if self.first is None:
                self.first = _first_difference(recorded, rec, time_ns)
            if self._stats is not None:
                _accumulate(self._stats, rec_act, got_act, rec_state, got_state)
        self.ticks += 1
        got = next(self._source, None)
        if got is None:
            raise RunEnded("end of the log")
        expected = recorded.timing.tick + 1
        if got[1].timing.tick != expected:
            self.stopped_early = f"ticks {expected}..{got[1].timing.tick - 1} are missing from the log; replay stopped at tick {expected}"
            raise RunEnded(self.stopped_early)
        if not self._serve(*got):
            raise RunEnded(self.stopped_early)

    def report(self) -> ReplayReport:
        """The outcome so far."""
        differences = _differences(self._stats, self.ticks) if self._stats is not None else None
        return ReplayReport(log=self._log, ticks=self.ticks, identical=self.diverged == 0, first_divergence=self.first,
                            diverged_ticks=self.diverged, differences=differences, problems=list(self._reader.problems),
                            stopped_early=self.stopped_early)


def _first_difference(recorded: TickRecord, replayed: TickRecord, time_ns: int) -> dict[str, Any]:
    tick = recorded.timing.tick
    for part in ("actuator", "state"):
        rec_part, got_part = getattr(recorded, part), getattr(replayed, part)
        for name, r, p in zip(rec_part._NAMES, rec_part.values(), got_part.values()):
            if r != p:
                return {"tick": tick, "time_s": time_ns / 1e9, "field": f"{part}.{name}", "recorded": r, "replayed": p}
    return {"tick": tick, "time_s": time_ns / 1e9, "field": "events",
            "recorded": [e.reason for e in recorded.events], "replayed": [e.reason for e in replayed.events]}


def _accumulate(stats: dict[str, list[float]], rec_act: tuple, got_act: tuple, rec_state: tuple, got_state: tuple) -> None:
    for (part, f), r, p in zip(_OUTPUT_FIELDS, rec_act + rec_state, got_act + got_state):
        if r != p:
            d = (p - r) * (2.0 ** -f.q if f.q is not None else 1.0)
            s = stats[f"{part}.{f.name}"]
            if abs(d) > s[0]:
                s[0] = abs(d)
            s[1] += d * d


def _differences(stats: dict[str, list[float]], n: int) -> dict[str, dict[str, Any]]:
    units = {f"{part}.{f.name}": f.unit for part, f in _OUTPUT_FIELDS}
    return {name: {"max_abs": mx, "rms": math.sqrt(sq / n), "unit": units[name]} for name, (mx, sq) in stats.items()}


def _problems_suffix(reader: LogReader) -> str:
    return (" (" + "; ".join(reader.problems[:3]) + ")") if reader.problems else ""
