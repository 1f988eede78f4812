"""Replay: rerun the firmware on a recorded log's inputs and compare its outputs bit for bit.

The firmware is rebuilt from the log's "nxtway.firmware_config" metadata and
driven through a ReplayHal that serves each recorded tick's SensorSample and
DriveCommand, from the very first tick (calibration included); each tick's
ActuatorCommand and ControllerState are compared with the recorded ones. A
stop the runner requested (firmware.request_stop()) is requested again
before the same tick. With overrides (--set) the differences are the point:
the report gives the max and RMS difference per output instead.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from firmware_py.config import FIRMWARE_VERSION, FirmwareConfig
from firmware_py.errors import NxtwayError
from firmware_py.firmware import STOP_REQUESTED_REASON, Firmware
from firmware_py.records import ActuatorCommand, ControllerState, DriveCommand, Mode, SensorSample, TickRecord
from logs.reader import LogReader
from logs.recorder import Recorder

_OUTPUT_FIELDS = tuple(("actuator", f) for f in ActuatorCommand.FIELDS) + tuple(("state", f) for f in ControllerState.FIELDS)


class ReplayError(NxtwayError):
    """The log cannot be replayed (missing metadata, other firmware version, no ticks)."""


class ReplayHal:
    """The HAL of a replay: serves one recorded tick's sensor sample and command, exactly once each."""

    def __init__(self) -> None:
        self._sensor: SensorSample | None = None
        self._command: DriveCommand | None = None
        self._time_us = 0
        self.written: ActuatorCommand | None = None

    def load(self, sensor: SensorSample, command: DriveCommand, time_us: int) -> None:
        """Make the next tick's inputs available (the firmware must consume each exactly once)."""
        if self._sensor is not None:
            raise ReplayError("replay: the firmware did not read the sensors of the previous tick")
        self._sensor, self._command, self._time_us = sensor, command, time_us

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
    """KEY=VALUE strings (from --set) as a dict; a clear error for anything else."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise NxtwayError(f"--set {item!r}: expected KEY=VALUE, e.g. --set k_i=-0.5 or --set k_f.1=-30")
        out[key.strip()] = value.strip()
    return out


def replay_log(path: str | os.PathLike, out: str | os.PathLike | None = None, overrides: Mapping[str, str] | None = None) -> ReplayReport:
    """Replay a log; with `overrides` (a what-if run) measure the differences instead of failing on them."""
    log = str(path)
    overrides = dict(overrides or {})
    with LogReader(path) as reader:
        reader.require_readable()
        metadata = reader.metadata()
        config = config_from_log(metadata, log)
        if overrides:
            config = config.with_overrides(overrides)
        recorder = _open_out(out, metadata, config, log, overrides) if out is not None else None
        try:
            firmware = Firmware(config)
            report = _run(reader, firmware, recorder, log, bool(overrides))
            report.overrides = overrides
            report.out = str(out) if out is not None else None
            if recorder is not None:
                recorder.add_metadata("nxtway.range_report", firmware.range_report())
                recorder.add_metadata("nxtway.result", {
                    "passed": report.identical,
                    "criteria": [{"name": "identical_to_recording", "passed": report.identical, "value": report.diverged_ticks, "limit": 0}],
                    "replay": {k: v for k, v in report.to_json().items() if k != "out"}})
        finally:
            if recorder is not None:
                recorder.close()
    return report


def _open_out(out, metadata: Mapping[str, dict], config: FirmwareConfig, log: str, overrides: dict[str, str]) -> Recorder:
    if Path(out).resolve() == Path(log).resolve():
        raise NxtwayError(f"--out {out}: that is the log being replayed; choose another file")
    keep = {k: v for k, v in metadata.items() if k not in ("nxtway.range_report", "nxtway.result", "nxtway.aborted", "nxtway.firmware_config", "nxtway.run")}
    run = dict(metadata.get("nxtway.run", {}))
    run.update({"kind": "replay", "replay_of": log, "overrides": overrides, "firmware_version": FIRMWARE_VERSION, "command_line": " ".join(sys.argv)})
    return Recorder(out, {"nxtway.run": run, "nxtway.firmware_config": config.to_dict(), **keep})


def _run(reader: LogReader, fw: Firmware, recorder: Recorder | None, log: str, what_if: bool) -> ReplayReport:
    hal = ReplayHal()
    tick_fw, load = fw.tick, hal.load
    act_names, state_names = ActuatorCommand._NAMES, ControllerState._NAMES
    commands: dict[tuple, DriveCommand] = {}
    first: dict[str, Any] | None = None
    diverged = 0
    n = 0
    expected = 0
    stopped_early = None
    stats = {f"{part}.{f.name}": [0.0, 0.0] for part, f in _OUTPUT_FIELDS} if what_if else None
    record_tick = recorder.record_tick if recorder is not None else None
    for tick, time_ns, inp, out, events in reader.tick_payloads():
        if tick != expected:
            if n == 0:
                raise ReplayError(f"{log}: cannot replay: the first readable tick is {tick}, not 0 (replay needs every tick from the start)"
                                  + _problems_suffix(reader))
            stopped_early = f"ticks {expected}..{tick - 1} are missing from the log; replay stopped at tick {expected}"
            break
        try:
            s, c, a, st = inp["sensor"], inp["command"], out["actuator"], out["state"]
            sensor = SensorSample(*s.values()) if tuple(s) == SensorSample._NAMES else SensorSample.from_dict(s)
            ckey = tuple(c.values())
            command = commands.get(ckey)
            if command is None:
                if len(commands) >= 4096:
                    commands.clear()
                command = commands[ckey] = DriveCommand.from_dict(c)
            rec_act = tuple(a.values()) if tuple(a) == act_names else ActuatorCommand.from_dict(a).values()
            rec_state = tuple(st.values()) if tuple(st) == state_names else ControllerState.from_dict(st).values()
            time_us = out["timing"]["time_us"]
        except (KeyError, TypeError, AttributeError) as exc:
            stopped_early = f"tick {tick}: the recorded messages do not hold the expected fields ({exc}); replay stopped there"
            break
        for ev in events:
            if ev.get("to_mode") == Mode.STOPPED and ev.get("reason") == STOP_REQUESTED_REASON and ev.get("tick") == tick:
                fw.request_stop()
        load(sensor, command, time_us)
        rec: TickRecord = tick_fw(hal)
        got_act, got_state = rec.actuator.values(), rec.state.values()
        if got_act != rec_act or got_state != rec_state:
            diverged += 1
            if first is None:
                first = _first_difference(tick, time_ns, rec_act, got_act, rec_state, got_state)
            if stats is not None:
                _accumulate(stats, rec_act, got_act, rec_state, got_state)
        if record_tick is not None:
            record_tick(rec, time_ns)
        n += 1
        expected = tick + 1
    if n == 0:
        raise ReplayError(f"{log}: cannot replay: no complete tick could be read" + _problems_suffix(reader))
    differences = _differences(stats, n) if stats is not None else None
    return ReplayReport(log=log, ticks=n, identical=diverged == 0, first_divergence=first, diverged_ticks=diverged,
                        differences=differences, problems=list(reader.problems), stopped_early=stopped_early)


def _first_difference(tick: int, time_ns: int, rec_act: tuple, got_act: tuple, rec_state: tuple, got_state: tuple) -> dict[str, Any]:
    for part, recorded, replayed, names in (("actuator", rec_act, got_act, ActuatorCommand._NAMES), ("state", rec_state, got_state, ControllerState._NAMES)):
        for name, r, p in zip(names, recorded, replayed):
            if r != p:
                return {"tick": tick, "time_s": time_ns / 1e9, "field": f"{part}.{name}", "recorded": r, "replayed": p}
    raise AssertionError("no differing field")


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
