"""The nxtway CAN protocol (docs/protocol.md, "## CAN"): message table and frame codec.

Classic CAN, 11-bit IDs, every frame 8 data bytes: byte 0 the E2E CRC-8,
byte 1 the rolling counter, bytes 2..7 the signals (little-endian). Sensor
and actuator signals take their unit, meaning and range from the records'
FIELDS; the DBC (hil/nxtway.dbc, built by hil/can_dbc.py) is generated from
this table. Nothing here touches a bus: hil/can_link.py does the I/O.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from core.records import ActuatorCommand, FieldSpec, SensorSample
from hil.can_e2e import frame_crc
from hil.link import INT_CODE_RANGES, int_code

FRAME_BYTES = 8
HEADER_BYTES = 2  # CRC, counter
TEXT_CHARS_PER_FRAME = 5
TEXT_MAX_BYTES = 64
SEQ_WIRE_MODULO = 2**16
NONCE_MODULO = 2**32  # protocol version 2: 8 bits let a restarted host draw the running session's nonce 1 time in 256
HOST = "HOST"
DEVICE = "DEVICE"



@dataclass(frozen=True, slots=True)
class Signal:
    """One signal of a message: byte offset in the frame, struct code, allowed range, unit, meaning."""

    name: str
    offset: int
    code: str
    lo: int
    hi: int
    unit: str
    doc: str

    @property
    def signed(self) -> bool:
        """True for two's complement signals."""
        return self.code.islower()

    @property
    def bits(self) -> int:
        """Width on the wire."""
        return 8 * struct.calcsize("<" + self.code)


@dataclass(frozen=True, slots=True)
class MessageDef:
    """One CAN message: ID, E2E data ID, sending node, signals (bytes 2..7; unused bytes are reserved, 0)."""

    name: str
    can_id: int
    data_id: int
    sender: str
    doc: str
    signals: tuple[Signal, ...]

    @property
    def names(self) -> tuple[str, ...]:
        """The signal names, in layout order."""
        return tuple(s.name for s in self.signals)


def _field(spec: FieldSpec, offset: int) -> Signal:
    return Signal(spec.name, offset, int_code(spec.lo, spec.hi, max_bytes=4), spec.lo, spec.hi, spec.unit, spec.doc)


def _sig(name: str, offset: int, code: str, lo: int, hi: int, unit: str, doc: str) -> Signal:
    return Signal(name, offset, code, lo, hi, unit, doc)


_S = {f.name: f for f in SensorSample.FIELDS}
_A = {f.name: f for f in ActuatorCommand.FIELDS}
_TEXT_SIGNALS = (_sig("segment", 2, "B", 0, (TEXT_MAX_BYTES - 1) // TEXT_CHARS_PER_FRAME, "", "segment index, 0 first"),
                 *(_sig(f"text{i}", 3 + i, "B", 0, 255, "", f"text byte {i} of the segment (UTF-8, 0 after the end)")
                   for i in range(TEXT_CHARS_PER_FRAME)))

HELLO = MessageDef("HELLO", 0x7E0, 0x1001, HOST, "open a session (host -> device), repeated until answered", (
    _sig("protocol_version", 2, "B", 0, 255, "", "protocol version the host speaks (another than the device's: FAULT 2)"),
    _sig("timing_mode", 3, "B", 0, 255, "enum", "requested TimingMode: 0 realtime, 1 lockstep (any other: FAULT 3)"),
    _sig("nonce", 4, "I", 0, NONCE_MODULO - 1, "", "session nonce, new for each session: tells a new session from a repeat"),
))
ANSWER = MessageDef("ANSWER", 0x7E8, 0x1002, DEVICE, "answer to HELLO; followed by DEVICE_INFO and DEVICE_ID segments with the same counter", (
    _sig("protocol_version", 2, "B", 1, 255, "", "protocol version the device speaks"),
    _sig("timing_mode", 3, "B", 0, 1, "enum", "accepted TimingMode"),
    _sig("nonce", 4, "I", 0, NONCE_MODULO - 1, "", "the nonce of the HELLO answered"),
))
DEVICE_INFO = MessageDef("DEVICE_INFO", 0x7E9, 0x1004, DEVICE, "the answer's second frame: device id length and capabilities", (
    _sig("id_len", 2, "B", 0, 16, "B", "length of the device id text in bytes"),
    _sig("capabilities", 3, "H", 0, 65535, "flags", "capability bits (as in the serial protocol)"),
))
DEVICE_ID = MessageDef("DEVICE_ID", 0x7EA, 0x1003, DEVICE, "one segment of the device id text (ASCII)", _TEXT_SIGNALS)
STOP = MessageDef("STOP", 0x080, 0x1010, HOST, "stop the motors and end the session (highest priority)", ())
FAULT = MessageDef("FAULT", 0x081, 0x1011, DEVICE, "fault report; followed by FAULT_TEXT segments with the same counter", (
    _sig("code", 2, "H", 0, 65535, "enum", "fault code (as in the serial protocol)"),
    _sig("detail_len", 4, "B", 0, TEXT_MAX_BYTES, "B", "length of the detail text in bytes"),
))
FAULT_TEXT = MessageDef("FAULT_TEXT", 0x082, 0x1012, DEVICE, "one segment of the fault detail text (UTF-8)", _TEXT_SIGNALS)
ACTUATOR = MessageDef("ACTUATOR", 0x110, 0x1020, HOST, "the firmware's answer to one sensor sample", (
    _field(_A["pwm_l"], 2),
    _field(_A["pwm_r"], 3),
    _field(_A["mode"], 4),
    _sig("seq", 5, "H", 0, SEQ_WIRE_MODULO - 1, "count", "low 16 bits of the sequence number of the sample answered"),
))
SENSOR_A = MessageDef("SENSOR_A", 0x120, 0x1030, DEVICE, "sensor sample part 1 of 3; counter = seq bits 0..7", (
    _field(_S["device_time_us"], 2),
    _field(_S["battery_mv"], 6),
))
SENSOR_B = MessageDef("SENSOR_B", 0x121, 0x1031, DEVICE, "sensor sample part 2 of 3; counter = seq bits 0..7", (
    _field(_S["enc_l_deg"], 2),
    _field(_S["gyro_adc"], 6),
))
SENSOR_C = MessageDef("SENSOR_C", 0x122, 0x1032, DEVICE, "sensor sample part 3 of 3; counter = seq bits 0..7", (
    _field(_S["enc_r_deg"], 2),
    _field(_S["status"], 6),
    _sig("seq_hi", 7, "B", 0, 255, "count", "sequence number bits 8..15"),
))

MESSAGES: tuple[MessageDef, ...] = (HELLO, ANSWER, DEVICE_INFO, DEVICE_ID, STOP, FAULT, FAULT_TEXT, ACTUATOR, SENSOR_A, SENSOR_B, SENSOR_C)
BY_ID: dict[int, MessageDef] = {m.can_id: m for m in MESSAGES}
SENSOR_PARTS: tuple[MessageDef, ...] = (SENSOR_A, SENSOR_B, SENSOR_C)


class FrameError(Exception):
    """A frame was rejected; `counter` names the statistic it is counted under (crc_errors, malformed)."""

    def __init__(self, counter: str, detail: str):
        super().__init__(detail)
        self.counter = counter


@dataclass(frozen=True, slots=True)
class _Layout:
    struct: struct.Struct
    reserved: tuple[int, ...]
    checks: tuple[tuple[int, int, int], ...]  # (value index, lo, hi) for signals narrower than their code


def _build_layout(msg: MessageDef) -> _Layout:
    fmt, used, pos = "<BB", set(), HEADER_BYTES
    for sig in msg.signals:
        if sig.offset < pos:
            raise TypeError(f"{msg.name}.{sig.name} overlaps the previous signal")
        fmt += "x" * (sig.offset - pos) + sig.code
        size = struct.calcsize("<" + sig.code)
        used.update(range(sig.offset, sig.offset + size))
        pos = sig.offset + size
    if pos > FRAME_BYTES:
        raise TypeError(f"{msg.name} does not fit in {FRAME_BYTES} bytes")
    fmt += "x" * (FRAME_BYTES - pos)
    checks = tuple((i, s.lo, s.hi) for i, s in enumerate(msg.signals) if INT_CODE_RANGES[s.code] != (s.lo, s.hi))
    reserved = tuple(b for b in range(HEADER_BYTES, FRAME_BYTES) if b not in used)
    return _Layout(struct.Struct(fmt), reserved, checks)


_LAYOUTS: dict[int, _Layout] = {m.can_id: _build_layout(m) for m in MESSAGES}
_PART_NAMES = tuple(n for p in SENSOR_PARTS for n in p.names)
if sorted(_PART_NAMES) != sorted((*SensorSample._NAMES, "seq_hi")) or sorted(ACTUATOR.names) != sorted((*ActuatorCommand._NAMES, "seq")):
    raise TypeError("the CAN layouts must carry every SensorSample / ActuatorCommand field exactly once")
_SAMPLE_INDEX = tuple(_PART_NAMES.index(n) for n in SensorSample._NAMES)
_SEQ_HI_INDEX = _PART_NAMES.index("seq_hi")


def encode(msg: MessageDef, counter: int, values: tuple[int, ...]) -> bytes:
    """The 8 data bytes of `msg` with E2E CRC and counter; ValueError if a value is out of range."""
    layout = _LAYOUTS[msg.can_id]
    if len(values) != len(msg.signals):
        raise ValueError(f"{msg.name} takes {len(msg.signals)} values, got {len(values)}")
    for sig, v in zip(msg.signals, values):
        if not sig.lo <= v <= sig.hi:
            raise ValueError(f"{msg.name}.{sig.name}={v} is outside {sig.lo}..{sig.hi}")
    frame = bytearray(layout.struct.pack(0, counter & 0xFF, *values))
    frame[0] = frame_crc(msg.data_id, frame)
    return bytes(frame)


def decode(can_id: int, data: bytes | bytearray) -> tuple[MessageDef, int, tuple[int, ...]]:
    """Check and parse one frame of ours: (message, counter, signal values); FrameError says why not.

    KeyError if `can_id` is not one of ours (a foreign frame on a shared bus).
    """
    msg = BY_ID[can_id]
    if len(data) != FRAME_BYTES:
        raise FrameError("malformed", f"{msg.name} has {len(data)} data bytes, expected {FRAME_BYTES}")
    if data[0] != frame_crc(msg.data_id, data):
        raise FrameError("crc_errors", f"{msg.name} E2E CRC mismatch")
    layout = _LAYOUTS[can_id]
    for b in layout.reserved:
        if data[b]:
            raise FrameError("malformed", f"{msg.name} reserved byte {b} is 0x{data[b]:02x}, not 0")
    fields = layout.struct.unpack(data)
    values = fields[2:]
    for i, lo, hi in layout.checks:
        if not lo <= values[i] <= hi:
            raise FrameError("malformed", f"{msg.name}.{msg.signals[i].name}={values[i]} is outside {lo}..{hi}")
    return msg, fields[1], values


def encode_sensor(seq: int, sample: SensorSample) -> tuple[tuple[int, bytes], ...]:
    """The three frames (can_id, data) of one sensor sample; all share counter = seq & 0xFF."""
    d = dict(zip(SensorSample._NAMES, sample.values()))
    d["seq_hi"] = (seq >> 8) & 0xFF
    return tuple((p.can_id, encode(p, seq & 0xFF, tuple(d[n] for n in p.names))) for p in SENSOR_PARTS)


def encode_actuator(counter: int, seq: int, command: ActuatorCommand) -> bytes:
    """The ACTUATOR frame answering sample `seq` (its low 16 bits go on the wire)."""
    return encode(ACTUATOR, counter, (*command.values(), seq % SEQ_WIRE_MODULO))


def text_bytes(text: str, max_bytes: int) -> bytes:
    """`text` as UTF-8, NULs removed, cut to `max_bytes` without splitting a character."""
    raw = text.replace("\x00", "").encode("utf-8")[:max_bytes]
    return raw.decode("utf-8", "ignore").encode("utf-8")


def encode_text(msg: MessageDef, counter: int, raw: bytes) -> tuple[bytes, ...]:
    """The segments of `raw` as `msg` frames (DEVICE_ID or FAULT_TEXT), all with the header's counter."""
    n = TEXT_CHARS_PER_FRAME
    return tuple(encode(msg, counter, (i // n, *raw[i:i + n].ljust(n, b"\x00"))) for i in range(0, len(raw), n))


class TextAssembler:
    """Collects the text segments that follow a header frame (ANSWER, FAULT) and share its counter."""

    __slots__ = ("counter", "length", "parts")

    def __init__(self, counter: int, length: int):
        self.counter = counter
        self.length = length
        self.parts: list[bytes] = []

    def complete(self) -> bool:
        """True when every segment has arrived."""
        return len(self.parts) * TEXT_CHARS_PER_FRAME >= self.length

    def feed(self, counter: int, values: tuple[int, ...]) -> str:
        """Add one segment; returns '' on success or the statistic to count ('incomplete', 'duplicate')."""
        if counter != self.counter:
            return "incomplete"
        index = values[0]
        if index < len(self.parts):
            return "duplicate"
        if index > len(self.parts) or self.complete():
            return "incomplete"
        self.parts.append(bytes(values[1:]))
        return ""

    def text(self) -> str | None:
        """The reassembled text, or None if its padding is not zero or it is not valid UTF-8."""
        raw = b"".join(self.parts)
        body, pad = raw[:self.length], raw[self.length:]
        if pad.strip(b"\x00") or b"\x00" in body:
            return None
        try:
            return body.decode("utf-8")
        except UnicodeDecodeError:
            return None


class SensorAssembler:
    """Rebuilds sensor samples from SENSOR_A, _B, _C frames: all three, in order, with the same counter.

    `feed` returns the completed (seq16, sample) or None, and names what it
    dropped in `dropped` (a statistic name) so the link can count it.
    """

    __slots__ = ("counter", "parts", "values", "last_counter", "dropped")

    def __init__(self) -> None:
        self.counter = -1
        self.parts = 0  # how many parts of the sample `counter` have arrived
        self.values: list[int] = []
        self.last_counter = -1  # counter of the last completed sample
        self.dropped = ""

    def feed(self, part: int, counter: int, values: tuple[int, ...]) -> tuple[int, SensorSample] | None:
        """Add one valid (CRC-checked) part; the sample when it is complete."""
        self.dropped = ""
        if part == 0:
            if 0 < self.parts < len(SENSOR_PARTS) and counter == self.counter:
                self.dropped = "duplicate"  # a repeated first part; a whole re-sent sample (after C) starts anew
                return None
            if 0 < self.parts < len(SENSOR_PARTS):
                self.dropped = "incomplete"  # the previous sample never finished; this frame starts a new one
            self.counter, self.parts, self.values = counter, 1, list(values)
            return None
        if counter == self.counter and part < self.parts:
            self.dropped = "duplicate"
            return None
        if counter != self.counter or part != self.parts:
            self.dropped = "incomplete"  # a part is missing or out of order: the sample is abandoned
            self.parts = 0
            return None
        self.values.extend(values)
        self.parts += 1
        if self.parts < len(SENSOR_PARTS):
            return None
        self.last_counter = counter
        self.parts = len(SENSOR_PARTS) + 1  # finished: repeats of any part are duplicates
        v = self.values
        return (v[_SEQ_HI_INDEX] << 8) | counter, SensorSample(*(v[i] for i in _SAMPLE_INDEX))
