"""The record types that cross the firmware's boundary, defined once.

Each record is a slotted dataclass (a value: never mutated) whose fields carry their unit and, for
fixed-point values, their number of fractional bits (``q``). The MCAP
logger, the HIL link codecs and replay all derive what they need (JSON
schema, wire layout, physical values) from these definitions, so a field
is never defined twice.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any, ClassVar


def spec(unit: str, doc: str, q: int | None = None, lo: int | None = None, hi: int | None = None, default: Any = dataclasses.MISSING) -> Any:
    """Declare a record field with its unit, one-line meaning, Q format, range and (for fields added later) a default."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "q": q, "lo": lo, "hi": hi})


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """What the rest of the system knows about one record field."""

    name: str
    type: type
    unit: str
    doc: str
    q: int | None
    lo: int | None
    hi: int | None


class Mode(enum.IntEnum):
    """The firmware's operating mode (also sent on the wire as one byte)."""

    CALIBRATING = 0
    BALANCING = 1
    FALLEN = 2
    STOPPED = 3


class Record:
    """Mixin giving every record fast, generic conversion to and from plain dicts."""

    __slots__ = ()
    FIELDS: ClassVar[tuple[FieldSpec, ...]]
    _NAMES: ClassVar[tuple[str, ...]]
    _GETTER: ClassVar[Any]
    _DEFAULTS: ClassVar[frozenset[str]]

    def to_dict(self) -> dict[str, Any]:
        """The record as a flat dict of its fields, in declaration order."""
        return dict(zip(self._NAMES, self._GETTER(self)))

    def values(self) -> tuple:
        """The field values in declaration order."""
        return self._GETTER(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        """Rebuild a record from a dict (a logged message, a decoded frame).

        Positional when the keys are exactly the fields in order (what our
        encoders write: the fast path of replay), else by name: extra keys
        (physical values, tick) are ignored, and a field with a default may be absent.
        """
        if tuple(data) == cls._NAMES:
            return cls(*data.values())
        missing = [n for n in cls._NAMES if n not in data and n not in cls._DEFAULTS]
        if missing:
            raise KeyError(f"{cls.__name__} is missing field(s): {', '.join(missing)}")
        return cls(**{n: data[n] for n in cls._NAMES if n in data})


_TYPES = {"int": int, "float": float, "bool": bool, "str": str}


def record(cls):
    """Class decorator: a slotted dataclass with its FieldSpec table attached.

    Records are treated as values and never mutated after construction; they
    are not declared frozen because a frozen dataclass costs ~0.8 us more to
    build, and several are built every 4 ms tick.
    """
    dc = dataclass(slots=True)(cls)
    specs = []
    for f in dataclasses.fields(dc):
        md = f.metadata
        ftype = _TYPES[f.type] if isinstance(f.type, str) else f.type
        specs.append(FieldSpec(f.name, ftype, md.get("unit", ""), md.get("doc", ""), md.get("q"), md.get("lo"), md.get("hi")))
    dc.FIELDS = tuple(specs)
    dc._NAMES = tuple(s.name for s in specs)
    dc._DEFAULTS = frozenset(f.name for f in dataclasses.fields(dc) if f.default is not dataclasses.MISSING)
    dc._GETTER = attrgetter(*dc._NAMES) if len(dc._NAMES) > 1 else (lambda o, _n=dc._NAMES[0]: (getattr(o, _n),))
    return dc


@record
class SensorSample(Record):
    """The raw sensor values the firmware reads from the HAL once per tick."""

    device_time_us: int = spec("us", "time stamp of the sample on the device's clock", lo=0, hi=2**32 - 1)
    gyro_adc: int = spec("count", "raw gyro ADC value, 10-bit", lo=0, hi=1023)
    enc_l_deg: int = spec("deg", "left motor encoder count, signed 32-bit", lo=-(2**31), hi=2**31 - 1)
    enc_r_deg: int = spec("deg", "right motor encoder count, signed 32-bit", lo=-(2**31), hi=2**31 - 1)
    battery_mv: int = spec("mV", "battery voltage reading", lo=0, hi=65535)
    status: int = spec("flags", "device status bits (StatusFlag)", lo=0, hi=255)


class StatusFlag(enum.IntFlag):
    """Bits of SensorSample.status, set by the device (or the SIL HAL)."""

    NONE = 0
    GYRO_FAULT = 1
    ENCODER_FAULT = 2
    BATTERY_LOW = 4
    MOTORS_DISABLED = 8
    LINK_STALE = 16  # host side: no fresh sample this tick, the values are the last good ones


@record
class DriveCommand(Record):
    """The operator's drive command, read from the HAL once per tick."""

    forward: int = spec("%", "forward command, -100 full back .. 100 full forward", lo=-100, hi=100)
    turn: int = spec("%", "turn command, -100 full left .. 100 full right", lo=-100, hi=100)
    stop: int = spec("flag", "1: the runner asks the firmware to stop (STOPPED, motors off) from this tick on", lo=0, hi=1, default=0)


@record
class ActuatorCommand(Record):
    """What the firmware writes to the HAL once per tick."""

    pwm_l: int = spec("%", "left motor PWM duty", lo=-100, hi=100)
    pwm_r: int = spec("%", "right motor PWM duty", lo=-100, hi=100)
    mode: int = spec("enum", "firmware Mode after this tick", lo=0, hi=3)


@record
class TaskTiming(Record):
    """The scheduler's view of one tick: what ran and how long it took."""

    tick: int = spec("tick", "4 ms tick number since start", lo=0)
    time_us: int = spec("us", "firmware time base at the start of the tick", lo=0)
    balance_exec_us: int = spec("us", "execution time of the balance task this tick", lo=0)
    supervisor_exec_us: int = spec("us", "execution time of the supervisor task this tick (0 if it did not run)", lo=0)
    overruns: int = spec("count", "task deadline overruns since start", lo=0)


@record
class ModeEvent(Record):
    """A mode transition (or a firmware fault); logged when it happens."""

    tick: int = spec("tick", "tick at which the transition happened", lo=0)
    from_mode: int = spec("enum", "Mode before", lo=0, hi=3)
    to_mode: int = spec("enum", "Mode after", lo=0, hi=3)
    reason: str = spec("", "why the transition happened")


@record
class Fault(Record):
    """A fault reported by the runner, the link or the device; logged on /faults when it is seen."""

    tick: int = spec("tick", "tick at which the fault was seen (0 until the runner stamps it)", lo=0)
    source: str = spec("", "who reported it: sil, link or device")
    code: int = spec("enum", "fault code (hil.link.FaultCode: device codes below 0x100, the host's own link faults from 0x100)", lo=0, hi=0xFFFF)
    detail: str = spec("", "human-readable description")

    @classmethod
    def report(cls, code: int, detail: str, source: str = "device") -> Fault:
        """A fault as a link or a device reports it, before the runner stamps the tick it was seen at."""
        return cls(0, source, int(code), detail)


# ControllerState is owned by the firmware (firmware_py/): it lists every
# fixed-point variable the balancer and the sensor processing keep between
# ticks, each with its Q format (q = number of fractional bits) and unit.
@record
class ControllerState(Record):
    """The firmware's internal fixed-point state after a tick (raw integers)."""

    gyro_offset_q20: int = spec("count", "gyro offset estimate, ADC counts", q=20)
    gyro_drift_q50: int = spec("count/tick", "learned gyro offset drift rate (int64)", q=50)
    psi_q24: int = spec("rad", "estimated body pitch psi[k]", q=24)
    psi_dot_q16: int = spec("rad/s", "pitch rate from the gyro", q=16)
    theta_q16: int = spec("rad", "average wheel angle (motor angle + pitch)", q=16)
    theta_lpf_q16: int = spec("rad", "low-passed wheel angle", q=16)
    theta_dot_q16: int = spec("rad/s", "wheel speed from the low-passed angle", q=16)
    theta_ref_q32: int = spec("rad", "wheel angle reference (int64)", q=32)
    r_dot_q28: int = spec("rad/s", "filtered wheel speed reference", q=28)
    e_q32: int = spec("rad*s", "integral of the wheel angle error (int64)", q=32)
    battery_mv_q16: int = spec("mV", "filtered battery voltage used for PWM compensation", q=16)
    u_q16: int = spec("%", "balancing PWM demand before the turn term and saturation", q=16)
    saturations: int = spec("count", "fixed-point saturations since start, all variables")


@dataclass(slots=True)
class TickRecord:
    """Everything one firmware tick read and produced, handed to observers (the logger)."""

    timing: TaskTiming
    sensor: SensorSample
    command: DriveCommand
    actuator: ActuatorCommand
    state: ControllerState
    events: tuple[ModeEvent, ...] = ()

    @property
    def tick(self) -> int:
        """The tick number (timing.tick)."""
        return self.timing.tick


def out_of_type(record: Record) -> str | None:
    """Why a sensor sample or drive command is one that no device can send (a field that is not an integer within its
    declared wire range: int32 counts, the gyro's 10-bit ADC, battery mV, status bits), or None. Checked once where
    inputs come from outside (a log being replayed), so that both firmwares see only what a device can deliver."""
    for f in type(record).FIELDS:
        value = getattr(record, f.name)
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{type(record).__name__}.{f.name} = {value!r} is not an integer"
        if (f.lo is not None and value < f.lo) or (f.hi is not None and value > f.hi):
            return f"{type(record).__name__}.{f.name} = {value} is outside its type {f.lo}..{f.hi}"
    return None
