"""JSON Schemas and fast JSON encoders for the log channels, derived from Record.FIELDS.

Every field's unit and meaning go into its schema "description", so Foxglove
and any reader can label what they plot. The per-tick encoders are compiled
once from the field tables (a dict literal per record, as dataclasses
compiles its __init__), because building dicts generically costs more than
the whole MCAP write of a message.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable
from typing import Any

import orjson

from core.records import (
    ActuatorCommand,
    ControllerState,
    DriveCommand,
    Fault,
    FieldSpec,
    Mode,
    ModeEvent,
    Record,
    SensorSample,
    TaskTiming,
)

INPUT_TOPIC = "/firmware/input"
OUTPUT_TOPIC = "/firmware/output"
TRUTH_TOPIC = "/plant/truth"
MODE_TOPIC = "/firmware/mode"
FAULT_TOPIC = "/faults"
LINK_TOPIC = "/link/stats"
DEVICE_SENSOR_TOPIC = "/device/sensor"
DEVICE_ACTUATOR_TOPIC = "/device/actuator"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/robot/scene"

_JSON_TYPES = {int: "integer", float: "number", bool: "boolean", str: "string"}
_Q_SUFFIX = re.compile(r"_q\d+$")
_MODE_NAMES = {m.value: m.name for m in Mode}
_TICK_SCHEMA = {"type": "integer", "minimum": 0, "description": "4 ms firmware tick number since start [tick]"}


def field_schema(spec: FieldSpec) -> dict[str, Any]:
    """The JSON Schema of one record field; unit, meaning and Q format in its description."""
    desc = spec.doc + (f" [{spec.unit}]" if spec.unit else "")
    if spec.q is not None:
        desc += f"; raw fixed point Q{spec.q}: physical value = raw * 2^-{spec.q}"
    out: dict[str, Any] = {"description": desc}
    if spec.type in _JSON_TYPES:
        out["type"] = _JSON_TYPES[spec.type]
    if spec.type is int:
        if spec.lo is not None:
            out["minimum"] = spec.lo
        if spec.hi is not None:
            out["maximum"] = spec.hi
    return out


def record_schema(cls: type[Record], title: str | None = None) -> dict[str, Any]:
    """The JSON Schema of a record as a flat object of its fields."""
    return {
        "type": "object",
        "title": title or cls.__name__,
        "description": (cls.__doc__ or "").strip(),
        "properties": {f.name: field_schema(f) for f in cls.FIELDS},
        "required": list(cls._NAMES),
    }


def phys_name(spec: FieldSpec) -> str:
    """The key of a fixed-point field's physical value: its name without the _qNN suffix."""
    return _Q_SUFFIX.sub("", spec.name)


def phys_fields(cls: type[Record]) -> tuple[FieldSpec, ...]:
    """The fixed-point fields (those with a Q format) of a record."""
    return tuple(f for f in cls.FIELDS if f.q is not None)


def phys_schema(cls: type[Record]) -> dict[str, Any]:
    """The schema of the physical values of a record's fixed-point fields."""
    props = {}
    for f in phys_fields(cls):
        unit = f" [{f.unit}]" if f.unit else ""
        props[phys_name(f)] = {"type": "number", "description": f"{f.doc}{unit}; physical value of {f.name} (raw * 2^-{f.q})"}
    names = list(props)
    if len(set(names)) != len(names):
        raise ValueError(f"{cls.__name__}: physical value names collide: {names}")
    return {"type": "object", "description": f"physical values of the fixed-point {cls.__name__} fields", "properties": props, "required": names}


def input_schema() -> dict[str, Any]:
    """Schema of /firmware/input: exactly what the firmware read this tick (replay feeds it back)."""
    return {
        "type": "object",
        "title": "nxtway.FirmwareInput",
        "description": "what the firmware read from the HAL this tick: the raw sensor sample and the drive command",
        "properties": {"tick": _TICK_SCHEMA, "sensor": record_schema(SensorSample), "command": record_schema(DriveCommand)},
        "required": ["tick", "sensor", "command"],
    }


def output_schema() -> dict[str, Any]:
    """Schema of /firmware/output: PWM and mode, controller state (raw and physical), task timing."""
    return {
        "type": "object",
        "title": "nxtway.FirmwareOutput",
        "description": "what the firmware wrote this tick and its internal state after the tick",
        "properties": {
            "tick": _TICK_SCHEMA,
            "actuator": record_schema(ActuatorCommand),
            "state": record_schema(ControllerState),
            "phys": phys_schema(ControllerState),
            "timing": record_schema(TaskTiming),
        },
        "required": ["tick", "actuator", "state", "phys", "timing"],
    }


def truth_schema(cls: type[Record]) -> dict[str, Any]:
    """Schema of /plant/truth for any truth record class: tick plus the record's fields."""
    schema = record_schema(cls, title=f"nxtway.{cls.__name__}")
    schema["properties"] = {"tick": _TICK_SCHEMA, **schema["properties"]}
    schema["required"] = ["tick", *schema["required"]]
    return schema


_DEVICE_ENVELOPE = {
    "tick": _TICK_SCHEMA,
    "seq": {"type": "integer", "minimum": 0,
            "description": "sequence number of the sensor sample sent, or of the last one sent before this plant step"},
    "answered": {"type": "integer", "minimum": 0, "maximum": 1,
                 "description": ("1: this command is the host's answer to sample seq; 0: no answer came in this period, "
                                 "the last PWM was held (0 once the motors are off)")},
}
DEVICE_SENSOR_ENVELOPE = ("tick", "seq")
DEVICE_ACTUATOR_ENVELOPE = ("tick", "seq", "answered")


def device_schema(cls: type[Record], what: str, envelope: tuple[str, ...]) -> dict[str, Any]:
    """Schema of a device emulator's /device/sensor or /device/actuator: the envelope's fields (plant tick, sample seq, ...), then the record."""
    schema = record_schema(cls, title=f"nxtway.Device{cls.__name__}")
    schema["description"] = what
    schema["properties"] = {**{name: _DEVICE_ENVELOPE[name] for name in envelope}, **schema["properties"]}
    schema["required"] = [*envelope, *schema["required"]]
    return schema


def mode_schema() -> dict[str, Any]:
    """Schema of /firmware/mode: one ModeEvent per mode transition, with the modes' names beside their numbers."""
    schema = record_schema(ModeEvent, title="nxtway.ModeEvent")
    schema["properties"]["from_name"] = {"type": "string", "description": "name of the Mode before"}
    schema["properties"]["to_name"] = {"type": "string", "description": "name of the Mode after"}
    return schema


def fault_schema() -> dict[str, Any]:
    """Schema of /faults: one Fault record per fault reported by the runner, the link or the device."""
    return record_schema(Fault, title="nxtway.Fault")


def link_schema() -> dict[str, Any]:
    """Schema of /link/stats: counters of the HIL link (names vary with the transport)."""
    return {
        "type": "object",
        "title": "nxtway.LinkStats",
        "description": "periodic counters of the host-device link (frames, errors, latency)",
        "properties": {"tick": _TICK_SCHEMA},
        "required": ["tick"],
        "additionalProperties": {"type": "number"},
    }


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """A schema as the bytes stored in the MCAP Schema record."""
    return orjson.dumps(schema, option=orjson.OPT_INDENT_2)


def _value_source(cls: type[Record], var: str, name: str, rows: bool) -> str:
    """How an encoder reads field `name` of `var`: an attribute of a record, or (rows) an item of its fields in their order."""
    return f"{var}[{cls._NAMES.index(name)}]" if rows else f"{var}.{name}"


def _fields_source(cls: type[Record], var: str, rows: bool = False) -> str:
    for name in cls._NAMES:
        if not name.isidentifier():
            raise ValueError(f"{cls.__name__}: field name {name!r} is not an identifier")
    return "{" + ", ".join(f"{n!r}: {_value_source(cls, var, n, rows)}" for n in cls._NAMES) + "}"


def _phys_source(cls: type[Record], var: str, rows: bool = False) -> str:
    return "{" + ", ".join(f"{phys_name(f)!r}: {_value_source(cls, var, f.name, rows)} * {2.0 ** -f.q!r}" for f in phys_fields(cls)) + "}"


def _compile(params: str, body: str) -> Callable[..., bytes]:
    namespace = {"_dumps": orjson.dumps, "_OPT": orjson.OPT_SERIALIZE_NUMPY, "_MODE": _MODE_NAMES}
    return eval(f"lambda {params}: _dumps({body}, option=_OPT)", namespace)  # noqa: S307 - source built from identifiers only


@functools.cache  # an encoder is compiled once per process (a sweep's logged members open many recorders)
def input_encoder(rows: bool = False) -> Callable[[int, SensorSample, DriveCommand], bytes]:
    """encode(tick, sensor, command) -> JSON bytes of a /firmware/input message (rows: the records given as sequences of
    their fields in order, the same bytes)."""
    return _compile("tick, s, c", "{'tick': tick, 'sensor': " + _fields_source(SensorSample, "s", rows) + ", 'command': "
                    + _fields_source(DriveCommand, "c", rows) + "}")


@functools.cache
def output_encoder(rows: bool = False) -> Callable[[int, ActuatorCommand, ControllerState, TaskTiming], bytes]:
    """encode(tick, actuator, state, timing) -> JSON bytes of a /firmware/output message (rows: as input_encoder's)."""
    return _compile("tick, a, s, t", "{'tick': tick, 'actuator': " + _fields_source(ActuatorCommand, "a", rows) + ", 'state': "
                    + _fields_source(ControllerState, "s", rows) + ", 'phys': " + _phys_source(ControllerState, "s", rows)
                    + ", 'timing': " + _fields_source(TaskTiming, "t", rows) + "}")


@functools.cache
def device_encoder(cls: type[Record], envelope: tuple[str, ...]) -> Callable[..., bytes]:
    """encode(*envelope, rec) -> JSON bytes of {envelope..., **fields}: a device emulator's sample sent or command applied."""
    head = "".join(f"{name!r}: {name}, " for name in envelope)
    return _compile(", ".join((*envelope, "r")), "{" + head + _fields_source(cls, "r")[1:])


@functools.cache
def mode_encoder() -> Callable[[ModeEvent], bytes]:
    """encode(event) -> JSON bytes of a /firmware/mode message: the ModeEvent's fields, then the modes' names."""
    names = "'from_name': _MODE.get(e.from_mode, str(e.from_mode)), 'to_name': _MODE.get(e.to_mode, str(e.to_mode))"
    return _compile("e", _fields_source(ModeEvent, "e")[:-1] + ", " + names + "}")


@functools.cache
def fault_encoder() -> Callable[[Fault], bytes]:
    """encode(fault) -> JSON bytes of a /faults message."""
    return _compile("f", _fields_source(Fault, "f"))


@functools.cache
def record_encoder(cls: type[Record], rows: bool = False) -> Callable[[int, Record], bytes]:
    """encode(tick, rec) -> JSON bytes of {tick, **fields} for any record class (rows: as input_encoder's)."""
    fields = _fields_source(cls, "r", rows)
    return _compile("tick, r", "{'tick': tick, " + fields[1:])
