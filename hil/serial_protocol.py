"""The serial wire protocol (docs/protocol.md): frame codec and a stream decoder that counts what it drops.

A frame on the wire is COBS(body) followed by one 0x00 delimiter, where
body = type byte + payload + CRC-32 (little-endian) over type and payload.
The sensor and actuator payload layouts are derived from the records'
FIELDS (each field's lo/hi picks its integer type), so no field is defined
twice. Nothing here touches a port: hil/serial_link.py does the I/O.
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass

from cobs import cobs

from core.records import ActuatorCommand, FieldSpec, SensorSample
from hil.link import INT_CODE_RANGES, SEQ_MODULO, Capability, FaultCode, int_code  # noqa: F401 - shared by every transport, re-exported

DEVICE_ID_BYTES = 16
FAULT_DETAIL_MAX_BYTES = 64
CRC_BYTES = 4
MAX_BODY_BYTES = 96
# COBS adds one byte per 254 data bytes (plus one); the delimiter is not counted.
MAX_ENCODED_BYTES = MAX_BODY_BYTES + (MAX_BODY_BYTES // 254) + 1
DELIMITER = b"\x00"


class FrameType(enum.IntEnum):
    """The type byte of a frame; bit 7 set means device -> host."""

    HELLO = 0x01
    ACTUATOR = 0x02
    STOP = 0x03
    HELLO_ACK = 0x81
    SENSOR = 0x82
    FAULT = 0x83




def struct_code(spec: FieldSpec) -> str:
    """The smallest little-endian integer struct code that holds the field's lo..hi range."""
    if spec.type is not int or spec.lo is None or spec.hi is None:
        raise TypeError(f"field {spec.name} has no integer range, it cannot go on the wire")
    try:
        return int_code(spec.lo, spec.hi)
    except TypeError:
        raise TypeError(f"field {spec.name} range {spec.lo}..{spec.hi} exceeds 64 bits") from None


@dataclass(frozen=True, slots=True)
class WireField:
    """One field of a payload layout: name, struct code, byte offset in the payload, allowed range."""

    name: str
    code: str
    offset: int
    lo: int
    hi: int
    unit: str


def _layout(prefix: tuple[WireField, ...], record_type) -> tuple[WireField, ...]:
    fields = list(prefix)
    offset = sum(struct.calcsize("<" + f.code) for f in prefix)
    for spec in record_type.FIELDS:
        code = struct_code(spec)
        fields.append(WireField(spec.name, code, offset, spec.lo, spec.hi, spec.unit))
        offset += struct.calcsize("<" + code)
    return tuple(fields)


_SEQ = WireField("seq", "I", 0, 0, SEQ_MODULO - 1, "count")
SENSOR_LAYOUT = _layout((_SEQ,), SensorSample)
ACTUATOR_LAYOUT = _layout((_SEQ,), ActuatorCommand)
_SENSOR_STRUCT = struct.Struct("<" + "".join(f.code for f in SENSOR_LAYOUT))
_ACTUATOR_STRUCT = struct.Struct("<" + "".join(f.code for f in ACTUATOR_LAYOUT))
_HELLO_STRUCT = struct.Struct("<BB")
_HELLO_ACK_STRUCT = struct.Struct(f"<BBH{DEVICE_ID_BYTES}s")
_FAULT_HEAD_STRUCT = struct.Struct("<H")
_CRC_STRUCT = struct.Struct("<I")
SENSOR_PAYLOAD_BYTES = _SENSOR_STRUCT.size
ACTUATOR_PAYLOAD_BYTES = _ACTUATOR_STRUCT.size


@dataclass(frozen=True, slots=True)
class Hello:
    """Host -> device: open a session with this protocol version and timing mode."""

    version: int
    mode: int


@dataclass(frozen=True, slots=True)
class HelloAck:
    """Device -> host: the session is open; the device's version, accepted mode, capabilities and id."""

    version: int
    mode: int
    capabilities: int
    device_id: str


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """Device -> host: one sensor sample with its sequence number."""

    seq: int
    sample: SensorSample


@dataclass(frozen=True, slots=True)
class ActuatorFrame:
    """Host -> device: the answer to sensor frame `seq`."""

    seq: int
    command: ActuatorCommand


@dataclass(frozen=True, slots=True)
class StopFrame:
    """Host -> device: stop the motors and end the session."""


@dataclass(frozen=True, slots=True)
class FaultFrame:
    """Device -> host: a fault report (code and a short UTF-8 text)."""

    code: int
    detail: str


Frame = Hello | HelloAck | SensorFrame | ActuatorFrame | StopFrame | FaultFrame


class DecodeError(Exception):
    """A frame was rejected; `counter` names the statistic it is counted under."""

    def __init__(self, counter: str, detail: str):
        super().__init__(detail)
        self.counter = counter


def _check_range(layout: tuple[WireField, ...], values: tuple, what: str) -> None:
    for f, v in zip(layout, values):
        if not f.lo <= v <= f.hi:
            raise ValueError(f"{what}.{f.name}={v} is outside {f.lo}..{f.hi}")


def encode_body(frame: Frame) -> bytes:
    """The frame's body: type byte, payload and CRC-32 (before COBS)."""
    if isinstance(frame, SensorFrame):
        values = (frame.seq, *frame.sample.values())
        _check_range(SENSOR_LAYOUT, values, "sensor")
        head = bytes((FrameType.SENSOR,)) + _SENSOR_STRUCT.pack(*values)
    elif isinstance(frame, ActuatorFrame):
        values = (frame.seq, *frame.command.values())
        _check_range(ACTUATOR_LAYOUT, values, "actuator")
        head = bytes((FrameType.ACTUATOR,)) + _ACTUATOR_STRUCT.pack(*values)
    elif isinstance(frame, Hello):
        head = bytes((FrameType.HELLO,)) + _HELLO_STRUCT.pack(frame.version, frame.mode)
    elif isinstance(frame, HelloAck):
        ident = frame.device_id.encode("ascii")
        if len(ident) > DEVICE_ID_BYTES or b"\x00" in ident:
            raise ValueError(f"device_id {frame.device_id!r} must be at most {DEVICE_ID_BYTES} ASCII characters")
        head = bytes((FrameType.HELLO_ACK,)) + _HELLO_ACK_STRUCT.pack(frame.version, frame.mode, frame.capabilities, ident)
    elif isinstance(frame, StopFrame):
        head = bytes((FrameType.STOP,))
    elif isinstance(frame, FaultFrame):
        detail = frame.detail.encode("utf-8")[:FAULT_DETAIL_MAX_BYTES]
        detail = detail.decode("utf-8", "ignore").encode("utf-8")  # never cut a character in half
        head = bytes((FrameType.FAULT,)) + _FAULT_HEAD_STRUCT.pack(frame.code) + detail
    else:
        raise TypeError(f"not a frame: {frame!r}")
    return head + _CRC_STRUCT.pack(zlib.crc32(head))


def encode(frame: Frame) -> bytes:
    """The frame as it goes on the wire: COBS-encoded body and the 0x00 delimiter."""
    return cobs.encode(encode_body(frame)) + DELIMITER


def decode_body(body: bytes) -> Frame:
    """Check and parse one body (after COBS decoding); DecodeError says why it was rejected."""
    if len(body) < 1 + CRC_BYTES:
        raise DecodeError("truncated", f"{len(body)} bytes is shorter than type + CRC")
    head, (crc,) = body[:-CRC_BYTES], _CRC_STRUCT.unpack_from(body, len(body) - CRC_BYTES)
    if zlib.crc32(head) != crc:
        raise DecodeError("crc_errors", "CRC-32 mismatch")
    ftype, payload = head[0], head[1:]
    try:
        if ftype == FrameType.SENSOR:
            values = _unpack(_SENSOR_STRUCT, payload, _SENSOR_CHECKS, "sensor")
            return SensorFrame(values[0], SensorSample(*values[1:]))
        if ftype == FrameType.ACTUATOR:
            values = _unpack(_ACTUATOR_STRUCT, payload, _ACTUATOR_CHECKS, "actuator")
            return ActuatorFrame(values[0], ActuatorCommand(*values[1:]))
        if ftype == FrameType.HELLO:
            return Hello(*_HELLO_STRUCT.unpack(payload))
        if ftype == FrameType.HELLO_ACK:
            version, mode, caps, ident = _HELLO_ACK_STRUCT.unpack(payload)
            ident = ident.rstrip(b"\x00")
            if b"\x00" in ident:
                raise DecodeError("malformed", "HELLO_ACK device id has a NUL before its end")
            return HelloAck(version, mode, caps, ident.decode("ascii"))
        if ftype == FrameType.STOP:
            if payload:
                raise DecodeError("malformed", "STOP has no payload")
            return StopFrame()
        if ftype == FrameType.FAULT:
            if len(payload) > _FAULT_HEAD_STRUCT.size + FAULT_DETAIL_MAX_BYTES:
                raise DecodeError("malformed", "FAULT detail longer than 64 bytes")
            (code,) = _FAULT_HEAD_STRUCT.unpack_from(payload)
            return FaultFrame(code, payload[_FAULT_HEAD_STRUCT.size:].decode("utf-8"))
    except (struct.error, UnicodeDecodeError) as exc:
        raise DecodeError("malformed", f"type 0x{ftype:02x}: {exc}") from None
    raise DecodeError("unknown_type", f"unknown frame type 0x{ftype:02x}")


def _narrower_than_struct(layout: tuple[WireField, ...]) -> tuple[tuple[int, WireField], ...]:
    """The fields whose allowed range is narrower than their integer type's: only these need a check."""
    return tuple((i, f) for i, f in enumerate(layout) if INT_CODE_RANGES[f.code] != (f.lo, f.hi))


_SENSOR_CHECKS = _narrower_than_struct(SENSOR_LAYOUT)
_ACTUATOR_CHECKS = _narrower_than_struct(ACTUATOR_LAYOUT)


def _unpack(st: struct.Struct, payload: bytes, checks: tuple[tuple[int, WireField], ...], what: str) -> tuple:
    if len(payload) != st.size:
        raise DecodeError("malformed", f"{what} payload is {len(payload)} bytes, expected {st.size}")
    values = st.unpack(payload)
    for i, f in checks:
        if not f.lo <= values[i] <= f.hi:
            raise DecodeError("malformed", f"{what}.{f.name}={values[i]} outside {f.lo}..{f.hi}")
    return values


DECODER_COUNTERS = ("frames_rx", "bytes_rx", "crc_errors", "malformed", "truncated", "oversized", "unknown_type")


class StreamDecoder:
    """Splits a byte stream at 0x00 delimiters into checked frames, dropping and counting bad ones.

    Memory is bounded: a run of bytes longer than MAX_ENCODED_BYTES without a
    delimiter is discarded (counted once as oversized) up to the next delimiter.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False
        self.counters: dict[str, int] = dict.fromkeys(DECODER_COUNTERS, 0)
        self.last_error = ""

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the valid frames they completed, in order."""
        self.counters["bytes_rx"] += len(data)
        frames: list[Frame] = []
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._append(data[start:])
                return frames
            self._append(data[start:end])
            start = end + 1
            if self._discarding:
                self._discarding = False
            elif self._buf:
                frame = self._decode(bytes(self._buf))
                if frame is not None:
                    frames.append(frame)
            self._buf.clear()

    def _append(self, chunk: bytes) -> None:
        if self._discarding or not chunk:
            return
        if len(self._buf) + len(chunk) > MAX_ENCODED_BYTES:
            self._buf.clear()
            self._discarding = True
            self.counters["oversized"] += 1
            self.last_error = f"more than {MAX_ENCODED_BYTES} bytes without a delimiter"
            return
        self._buf += chunk

    def _decode(self, encoded: bytes) -> Frame | None:
        try:
            body = cobs.decode(encoded)
        except cobs.DecodeError as exc:
            self.counters["malformed"] += 1
            self.last_error = f"COBS: {exc}"
            return None
        try:
            frame = decode_body(body)
        except DecodeError as exc:
            self.counters[exc.counter] += 1
            self.last_error = str(exc)
            return None
        self.counters["frames_rx"] += 1
        return frame


def seq_diff(new: int, old: int) -> int:
    """new - old on the 32-bit sequence circle, in -2**31 .. 2**31-1."""
    return ((new - old + 2**31) % SEQ_MODULO) - 2**31
