"""Recorder: writes one MCAP log of a run as it goes (SIL, HIL or replay).

Channels (JSON messages, JSON Schema schemas from Record.FIELDS, log time =
simulated or wall-clock time in ns, every message carries "tick"):
/firmware/input and /firmware/output at the full 4 ms rate, /plant/truth in
SIL, /firmware/mode and /faults on change, /link/stats periodically, and
/tf + /robot/scene (Foxglove 3D) decimated from the truth. docs/logs.md
describes them.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import mcap
import orjson

from core import interrupts
from core.errors import NxtwayError
from core.records import ActuatorCommand, Fault, ModeEvent, Record, SensorSample, TickRecord
from logs import schemas
from logs.foxglove3d import FRAMES_SCHEMA_NAME, SCENE_SCHEMA_NAME, TRUTH_FIELDS, FrameEncoder, frames_schema, robot_size_m, scene_schema
from logs.live import ChannelSpec, LiveServer, LiveWriter, TeeWriter
from logs.mcap_writer import McapFileWriter

PROFILE = "nxtway"
LOG_FORMAT_VERSION = 2  # 2: the stop request is a logged input (DriveCommand.stop); 1 had it only as a mode event
INTERRUPTED = "interrupted (Ctrl-C or SIGTERM)"
TF_DECIMATION = 10  # one 3D frame every 10 ticks: 25 Hz at 4 ms
SCENE_DECIMATION = 250  # the robot's shape again every second, so seeking in Foxglove keeps it


def library_string() -> str:
    """The MCAP header's library field: our version and the mcap records we build on."""
    from core.version import software_version

    return f"nxtway {software_version()} (logs.mcap_writer on mcap-python {getattr(mcap, '__version__', '?')})"


def encode_metadata(data: dict[str, Any]) -> dict[str, str]:
    """MCAP metadata is str -> str: every value is stored JSON-encoded (strings too; paths and other objects as text)."""
    opt = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS
    return {str(k): orjson.dumps(v, option=opt, default=str).decode() for k, v in data.items()}


def _atomic(method):
    """Run a logging method with Ctrl-C/SIGTERM held off (unless the caller already holds them, as the run loop does)."""
    held, is_held = interrupts.held, interrupts.is_held

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if is_held():
            return method(self, *args, **kwargs)
        with held():
            return method(self, *args, **kwargs)
    return wrapper


class Recorder:
    """Context manager writing one MCAP log; finalizes it on close, exceptions and Ctrl-C."""

    def __init__(self, path: str | os.PathLike | None, metadata: dict[str, dict] | None = None, *, chunk_size: int = 1 << 20,
                 live: LiveServer | None = None) -> None:
        """Open the log and write its channels and `metadata`; an interrupt meanwhile still leaves a finished log, marked aborted.

        With `live`, every message also goes to that live view; with `live` and no `path`, only there.
        """
        if path is None and live is None:
            raise TypeError("a Recorder needs a log path, a live view or both")
        self.path = None if path is None else Path(path)
        self._closed = True
        self._aborted = False
        try:
            with interrupts.held():
                self._writer = self._open_writer(chunk_size, live)
                self._closed = False
                _OPEN.add(self)
                self._open_channels(metadata)
        except BaseException as exc:
            self.__exit__(type(exc), exc, exc.__traceback__)
            raise

    def _open_writer(self, chunk_size: int, live: LiveServer | None) -> McapFileWriter | LiveWriter | TeeWriter:
        if self.path is None:
            return live.writer()
        file_writer = McapFileWriter(self.path, profile=PROFILE, library=library_string(), chunk_size=chunk_size)
        return file_writer if live is None else TeeWriter(file_writer, live.writer())

    def _open_channels(self, metadata: dict[str, dict] | None) -> None:
        w = self._writer
        self._ch_input, self._ch_output, self._ch_mode, self._ch_fault = (self._channel(*d) for d in _firmware_channels())
        self._ch_link: int | None = None
        self._ch_device: dict[str, tuple[int, Any]] = {}
        self._ch_truth: int | None = None
        self._ch_tf: int | None = None
        self._ch_scene: int | None = None
        self._truth_cls: type | None = None
        self._encode_input = schemas.input_encoder()
        self._encode_output = schemas.output_encoder()
        self._encode_input_rows = schemas.input_encoder(rows=True)
        self._encode_output_rows = schemas.output_encoder(rows=True)
        self._encode_mode = schemas.mode_encoder()
        self._encode_fault = schemas.fault_encoder()
        self._encode_truth = None
        self._encode_truth_row = None
        self._frames: FrameEncoder | None = None
        self._robot_params: dict | None = None
        self._add = w.add_message
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)

    def __enter__(self) -> Recorder:
        return self

    @_atomic
    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if exc_type is not None and not self._closed:
            try:
                self.mark_aborted(INTERRUPTED if issubclass(exc_type, KeyboardInterrupt) else f"{exc_type.__name__}: {exc}")
            except Exception:  # noqa: BLE001 - never mask the original exception; close() below still finalizes
                pass
        self.close()

    def mark_aborted(self, reason: str) -> None:
        """Say in the log why the run ended early (`nxtway.aborted`); the first reason given is the one kept."""
        if not self._aborted:
            self._aborted = True
            self.add_metadata("nxtway.aborted", {"reason": reason})

    @property
    def closed(self) -> bool:
        """True once the log has been finalized."""
        return self._closed

    @_atomic
    def record_tick(self, rec: TickRecord, time_ns: int) -> None:
        """Log one firmware tick: its inputs, its outputs and any mode transitions."""
        tick = rec.timing.tick
        seq = tick & 0xFFFFFFFF
        self._add(self._ch_input, time_ns, self._encode_input(tick, rec.sensor, rec.command), seq)
        self._add(self._ch_output, time_ns, self._encode_output(tick, rec.actuator, rec.state, rec.timing), seq)
        for event in rec.events:
            self.record_mode(event, time_ns)

    @_atomic
    def record_tick_rows(self, tick: int, sensor: Sequence, command: Sequence, actuator: Sequence, state: Sequence,
                         timing: Sequence, events: Sequence[ModeEvent], time_ns: int) -> None:
        """record_tick() of a tick whose records come as rows of their fields in order (SIL in the C kernels: no objects
        built); the same messages, byte for byte."""
        seq = tick & 0xFFFFFFFF
        self._add(self._ch_input, time_ns, self._encode_input_rows(tick, sensor, command), seq)
        self._add(self._ch_output, time_ns, self._encode_output_rows(tick, actuator, state, timing), seq)
        for event in events:
            self.record_mode(event, time_ns)

    @_atomic
    def record_mode(self, event: ModeEvent, time_ns: int) -> None:
        """Log one mode transition (record_tick does this for the events of a tick)."""
        self._add(self._ch_mode, time_ns, self._encode_mode(event), event.tick & 0xFFFFFFFF)

    @_atomic
    def record_truth(self, truth: Record, tick: int, time_ns: int) -> None:
        """Log the plant's true state (SIL); any Record class, fixed at the first call."""
        if self._truth_cls is not type(truth):
            self._start_truth(type(truth))
        seq = tick & 0xFFFFFFFF
        self._add(self._ch_truth, time_ns, self._encode_truth(tick, truth), seq)
        if self._frames is not None and tick % TF_DECIMATION == 0:
            self._add_frames(truth, tick, time_ns)

    @_atomic
    def record_truth_row(self, cls: type[Record], row: Sequence, tick: int, time_ns: int) -> None:
        """record_truth() of a `cls` record given as the row of its fields in order; the same messages, byte for byte."""
        if self._truth_cls is not cls:
            self._start_truth(cls)
        seq = tick & 0xFFFFFFFF
        self._add(self._ch_truth, time_ns, self._encode_truth_row(tick, row), seq)
        if self._frames is not None and tick % TF_DECIMATION == 0:
            self._add_frames(cls(*row), tick, time_ns)

    def _add_frames(self, truth: Record, tick: int, time_ns: int) -> None:
        """The 3D robot's /tf of a truth, and every SCENE_DECIMATION ticks its scene."""
        seq = tick & 0xFFFFFFFF
        self._add(self._ch_tf, time_ns, self._frames.frames(truth, time_ns), seq)
        if tick % SCENE_DECIMATION == 0:
            self._add(self._ch_scene, time_ns, self._frames.scene(time_ns), seq)

    @_atomic
    def record_sent_sample(self, tick: int, seq: int, sample: SensorSample, time_ns: int) -> None:
        """Log a sensor sample a device sent (the device emulator's log)."""
        encode = self._device_channel(schemas.DEVICE_SENSOR_TOPIC, SensorSample, "a sensor sample the device sent", schemas.DEVICE_SENSOR_ENVELOPE)
        self._add(encode[0], time_ns, encode[1](tick, seq, sample), tick & 0xFFFFFFFF)

    @_atomic
    def record_applied_command(self, tick: int, seq: int, answered: bool, command: ActuatorCommand, time_ns: int) -> None:
        """Log the actuator command a device applied for one plant step: the answer to sample `seq`, or (not answered) the PWM held."""
        encode = self._device_channel(schemas.DEVICE_ACTUATOR_TOPIC, ActuatorCommand,
                                      "the actuator command the device applied for one 4 ms plant step", schemas.DEVICE_ACTUATOR_ENVELOPE)
        self._add(encode[0], time_ns, encode[1](tick, seq, int(answered), command), tick & 0xFFFFFFFF)

    def _device_channel(self, topic: str, cls: type[Record], what: str, envelope: tuple[str, ...]) -> tuple[int, Any]:
        channel = self._ch_device.get(topic)
        if channel is None:
            schema = schemas.device_schema(cls, what, envelope)
            channel = self._ch_device[topic] = (self._channel(topic, f"nxtway.Device{cls.__name__}", schema), schemas.device_encoder(cls, envelope))
        return channel

    @_atomic
    def record_link_stats(self, stats: dict[str, int | float], tick: int, time_ns: int) -> None:
        """Log the link's counters (HIL), typically once a second."""
        if self._ch_link is None:
            self._ch_link = self._channel(*_link_channel())
        self._add(self._ch_link, time_ns, orjson.dumps({"tick": tick, **stats}, option=orjson.OPT_SERIALIZE_NUMPY), tick & 0xFFFFFFFF)

    @_atomic
    def record_fault(self, fault: Fault, time_ns: int) -> None:
        """Log a fault reported by the runner, the link or the device."""
        self._add(self._ch_fault, time_ns, self._encode_fault(fault), fault.tick & 0xFFFFFFFF)

    @_atomic
    def add_metadata(self, name: str, data: dict) -> None:
        """Write a metadata record now; values are JSON-encoded into MCAP's str -> str map."""
        if self._closed:
            raise NxtwayError(f"log {self.path} is already closed; cannot add metadata {name!r}")
        if not isinstance(data, dict):
            raise TypeError(f"metadata {name!r} must be a dict, not {type(data).__name__}")
        if name == "nxtway.robot_params":
            self._robot_params = data
        self._writer.add_metadata(name, encode_metadata(data))

    @_atomic
    def flush(self) -> None:
        """Write the chunk in progress now (it is readable even if the process dies later)."""
        if not self._closed:
            self._writer.flush()

    @_atomic
    def close(self) -> None:
        """Finalize the file (last chunk, summary, indexes, footer); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        _OPEN.discard(self)
        self._add = _closed_add
        self._writer.finish()

    def _channel(self, topic: str, schema_name: str, schema: dict) -> int:
        sid = self._writer.register_schema(schema_name, "jsonschema", schemas.schema_bytes(schema))
        return self._writer.register_channel(topic, "json", sid)

    def _start_truth(self, cls: type) -> None:
        if self._truth_cls is not None:
            raise TypeError(f"record_truth got a {cls.__name__} after {self._truth_cls.__name__}; one truth record class per log")
        self._truth_cls = cls
        self._encode_truth = schemas.record_encoder(cls)
        self._encode_truth_row = schemas.record_encoder(cls, rows=True)
        truth, *robot = _truth_channels(cls)
        self._ch_truth = self._channel(*truth)
        if robot:
            self._frames = FrameEncoder(robot_size_m(self._robot_params))
            self._ch_tf, self._ch_scene = (self._channel(*d) for d in robot)


ChannelDef = tuple[str, str, dict]  # (topic, schema name, JSON schema) of one of the Recorder's channels


def _firmware_channels() -> list[ChannelDef]:
    """The firmware's input, output, mode event and fault channels, in that order (every log has them)."""
    return [(schemas.INPUT_TOPIC, "nxtway.FirmwareInput", schemas.input_schema()),
            (schemas.OUTPUT_TOPIC, "nxtway.FirmwareOutput", schemas.output_schema()),
            (schemas.MODE_TOPIC, "nxtway.ModeEvent", schemas.mode_schema()),
            (schemas.FAULT_TOPIC, "nxtway.Fault", schemas.fault_schema())]


def _truth_channels(cls: type[Record]) -> list[ChannelDef]:
    """The plant truth's channel for records of `cls`, then, if they hold the robot's pose, the 3D robot's /tf and scene."""
    defs = [(schemas.TRUTH_TOPIC, f"nxtway.{cls.__name__}", schemas.truth_schema(cls))]
    if all(name in cls._NAMES for name in TRUTH_FIELDS):
        defs += [(schemas.TF_TOPIC, FRAMES_SCHEMA_NAME, frames_schema()), (schemas.SCENE_TOPIC, SCENE_SCHEMA_NAME, scene_schema())]
    return defs


def _link_channel() -> ChannelDef:
    return schemas.LINK_TOPIC, "nxtway.LinkStats", schemas.link_schema()


def run_channels(truth: type[Record] | None = None, link: bool = False) -> list[ChannelSpec]:
    """The channels a Recorder opens for a run, as a live view declares them before it listens (logs.live.LiveServer):
    the firmware's input, output, mode and faults; with `truth` (its Record class, SIL), the plant truth and the 3D
    robot; with `link` (HIL), the link counters. Same topics, schema names and schemas as the Recorder's own channels."""
    defs = _firmware_channels() + (_truth_channels(truth) if truth is not None else []) + ([_link_channel()] if link else [])
    return [(topic, name, "jsonschema", schemas.schema_bytes(schema), "json") for topic, name, schema in defs]


_OPEN: set[Recorder] = set()


def close_open_logs(reason: str) -> None:
    """Finish every log still open, marked aborted for `reason`: the last net before the process ends,
    so a live process never leaves a partial log."""
    for recorder in list(_OPEN):
        try:
            recorder.mark_aborted(reason)
        except NxtwayError:
            pass
        recorder.close()


def _closed_add(*_args) -> None:
    raise NxtwayError("the log is already closed")
