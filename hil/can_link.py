"""HostLink and DeviceLink (hil/link.py) over any CAN interface python-can supports: 8-byte E2E-protected frames.

A spec "INTERFACE:CHANNEL" (socketcan:can0, pcan:PCAN_USBBUS1, slcan:/dev/ttyACM0,
virtual:bench, serial:/dev/pts/3, slcan:fd://5) opens a python-can bus
(hil/can_bus.py). The session rules are hil/session.py's; this module frames
them: every received frame passes the E2E CRC and the layout checks of
hil/can_protocol.py, samples and texts are reassembled from their parts, and
whatever is dropped is counted in stats() (docs/protocol.md, "## CAN").
"""

from __future__ import annotations

import secrets

import can

from core.records import ActuatorCommand, Fault, SensorSample
from hil import can_protocol as cp
from hil.can_bus import CanBus, GarbledFrame, error_frame_text, open_bus, parse_spec
from hil.can_e2e import CounterCheck, classify_counter
from hil.link import PROTOCOL_VERSION, DeviceInfo, LinkError, TimingMode
from hil.session import (
    HANDLED,
    SESSION_COUNTERS,
    STOP,
    Answer,
    DeviceSession,
    Hello,
    HostSession,
    Sample,
    Welcome,
)

COUNTERS = (*SESSION_COUNTERS, "frames_rx", "crc_errors", "malformed", "incomplete", "foreign", "error_frames", "tx_dropped")

Frames = tuple[tuple[int, bytes], ...]  # (CAN ID, 8 data bytes) in sending order
Received = tuple[cp.MessageDef, int, tuple[int, ...]]  # (message, counter, signal values) of a checked frame

_SENSOR_PART = {m.can_id: i for i, m in enumerate(cp.SENSOR_PARTS)}
_FROM_DEVICE = frozenset(m.can_id for m in cp.MESSAGES if m.sender == cp.DEVICE)
_FROM_HOST = frozenset(m.can_id for m in cp.MESSAGES if m.sender == cp.HOST)


class _CanFraming:
    """Both ends' framing: checked frames in and out of one bus, with the counters of docs/protocol.md."""

    COUNTERS = COUNTERS
    SEQ_WIRE_MODULO = cp.SEQ_WIRE_MODULO
    _RX_IDS: frozenset[int] = frozenset()
    _counters: dict[str, int]

    def _attach(self, spec: str, bitrate: int | None, bus: can.BusABC | None) -> None:
        self.spec = spec
        self._bus = CanBus(spec, bus if bus is not None else open_bus(spec, bitrate))
        self.last_error = ""

    def close(self) -> None:
        """Shut the bus down; safe to call twice, and when the peer has already gone."""
        self.last_error = self._bus.shutdown() or self.last_error

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _transmit(self, wire: Frames) -> None:
        """Send a message's frames in order; once the interface refuses one (it is full), the rest are dropped too
        (a receiver could not complete the message without it): each counted in tx_dropped, nothing waits."""
        counters = self._counters
        for i, (can_id, data) in enumerate(wire):
            if not self._bus.send(can_id, data):
                counters["tx_dropped"] += len(wire) - i
                return
            counters["frames_tx"] += 1

    def _recv_frame(self, deadline: float) -> Received | None:
        """The next frame of ours that passes the CRC and layout checks, or None at `deadline` (monotonic)."""
        stats = self._counters
        while True:
            try:
                msg = self._bus.recv(deadline)
            except GarbledFrame as exc:
                stats["malformed"] += 1
                self.last_error = str(exc)
                continue
            if msg is None:
                return None
            if msg.is_error_frame:
                self._on_error_frame(msg)
                continue
            can_id = msg.arbitration_id
            if msg.is_extended_id or can_id not in self._RX_IDS:
                stats["foreign"] += 1
                continue
            stats["frames_rx"] += 1
            if msg.is_remote_frame or msg.is_fd:
                stats["malformed"] += 1
                self.last_error = f"0x{can_id:03x} arrived as a {'remote' if msg.is_remote_frame else 'CAN FD'} frame"
                continue
            try:
                return cp.decode(can_id, msg.data)
            except cp.FrameError as exc:
                stats[exc.counter] += 1
                self.last_error = str(exc)

    def _on_error_frame(self, msg: can.Message) -> None:
        self._counters["error_frames"] += 1
        text, bus_off = error_frame_text(msg, self._bus.socketcan)
        self.last_error = f"CAN error frame on {self.spec}: {text}"
        if bus_off:
            raise LinkError(f"CAN bus-off on {self.spec} ({text}): check wiring, termination and bitrate")


class CanHostLink(_CanFraming, HostSession[Frames]):
    """The bridge's end over CAN (HostLink)."""

    _RX_IDS = _FROM_DEVICE

    def __init__(self, spec: str, bitrate: int | None = None, bus: can.BusABC | None = None):
        HostSession.__init__(self, f"CAN {spec}")
        self._attach(spec, bitrate, bus)
        self._tx_counter = self._stop_counter = 0xFF
        self._hello_counter = self._nonce = 0
        self._assembler = cp.SensorAssembler()
        self._answer_head: tuple[int, ...] | None = None
        self._answer_counter = -1
        self._caps = 0
        self._ident: cp.TextAssembler | None = None
        self._fault_text: cp.TextAssembler | None = None
        self._fault_code = 0
        self._fault_counter = -1

    def _begin_handshake(self, mode: TimingMode) -> None:
        self._nonce = secrets.randbits(32)  # 32 bits: a restarted host is told from the running session (1 in 2**32 is not)
        self._hello_counter = 0
        self._assembler = cp.SensorAssembler()
        self._answer_head, self._ident = None, None

    def _encode_hello(self, mode: TimingMode) -> Frames:
        frame = cp.encode(cp.HELLO, self._hello_counter, (PROTOCOL_VERSION, int(mode), self._nonce))
        self._hello_counter = (self._hello_counter + 1) & 0xFF
        return ((cp.HELLO.can_id, frame),)

    def _encode_actuator(self, seq: int, command: ActuatorCommand) -> Frames:
        self._tx_counter = (self._tx_counter + 1) & 0xFF
        try:
            return ((cp.ACTUATOR.can_id, cp.encode_actuator(self._tx_counter, seq, command)),)
        except ValueError as exc:
            raise LinkError(f"actuator command not sendable: {exc}") from None

    def _encode_stop(self) -> Frames:
        self._stop_counter = (self._stop_counter + 1) & 0xFF
        return ((cp.STOP.can_id, cp.encode(cp.STOP, self._stop_counter, ())),)

    def _welcome(self, frame: Received) -> Welcome | object | None:
        msg, counter, values = frame
        if msg is cp.ANSWER:
            if values[2] != self._nonce or self._answer_head is not None:
                self._counters["unexpected"] += 1
                return HANDLED
            self._answer_head, self._answer_counter, self._caps, self._ident = values, counter, None, None
        elif msg is cp.DEVICE_INFO:
            if self._answer_head is None or counter != self._answer_counter:
                self._counters["incomplete"] += 1  # its ANSWER was lost, or it belongs to another one
                return HANDLED
            if self._ident is not None:
                self._counters["duplicate"] += 1
                return HANDLED
            self._caps, self._ident = values[1], cp.TextAssembler(counter, values[0])
        elif msg is cp.DEVICE_ID:
            dropped = self._ident.feed(counter, values) if self._ident is not None else "incomplete"  # no header: lost
            if dropped:
                self._counters[dropped] += 1
        else:
            return None
        if self._answer_head is None or self._ident is None or not self._ident.complete():
            return HANDLED
        device_id = self._ident.text()
        if device_id is None:
            self._counters["malformed"] += 1
            self._answer_head, self._ident = None, None  # wait for the answer to the next HELLO
            return HANDLED
        version, timing_mode, _ = self._answer_head
        return Welcome(version, timing_mode, self._caps, device_id)

    def _decode(self, frame: Received) -> Sample | Fault | object | None:
        msg, counter, values = frame
        part = _SENSOR_PART.get(msg.can_id)
        if part is not None:
            if not self._in_session:
                return None
            done = self._assembler.feed(part, counter, values)
            if self._assembler.dropped:
                self._counters[self._assembler.dropped] += 1
            return HANDLED if done is None else Sample(*done)
        if msg is cp.FAULT or msg is cp.FAULT_TEXT:
            return self._on_fault_frame(msg, counter, values)
        return None

    def _on_fault_frame(self, msg: cp.MessageDef, counter: int, values: tuple[int, ...]) -> Fault | object:
        """The fault once its text is complete; a fault whose text a new FAULT cut short is queued at once."""
        stats = self._counters
        if msg is cp.FAULT:
            if counter == self._fault_counter:
                stats["duplicate"] += 1
                return HANDLED
            if self._fault_text is not None:
                stats["incomplete"] += 1
                self._push_fault(Fault.report(self._fault_code, "(detail lost)"))
            self._fault_counter, self._fault_code = counter, values[0]
            self._fault_text = cp.TextAssembler(counter, values[1])
        elif self._fault_text is None:
            stats["duplicate" if counter == self._fault_counter else "incomplete"] += 1
            return HANDLED
        else:
            dropped = self._fault_text.feed(counter, values)
            if dropped:
                stats[dropped] += 1
                return HANDLED
        if not self._fault_text.complete():
            return HANDLED
        text = self._fault_text.text()
        if text is None:
            stats["malformed"] += 1
            text = "(detail not valid UTF-8)"
        self._fault_text = None
        return Fault.report(self._fault_code, text)


class CanDeviceLink(_CanFraming, DeviceSession[Frames]):
    """The device's (emulator's) end over CAN (DeviceLink)."""

    _RX_IDS = _FROM_HOST

    def __init__(self, spec: str, bitrate: int | None = None, bus: can.BusABC | None = None):
        DeviceSession.__init__(self, f"CAN {spec}")
        self._attach(spec, bitrate, bus)
        self._nonce = -1
        self._answer_counter = self._fault_counter = 0xFF
        self._last_actuator_counter = -1

    def _encode_welcome(self, info: DeviceInfo, mode: TimingMode, hello: Hello) -> Frames:
        ident = cp.text_bytes(info.device_id, cp.DEVICE_INFO.signals[0].hi)
        self._answer_counter = c = (self._answer_counter + 1) & 0xFF
        self._nonce = hello.nonce
        self._last_actuator_counter = -1
        head = cp.encode(cp.ANSWER, c, (info.protocol_version, int(mode), hello.nonce))
        caps = cp.encode(cp.DEVICE_INFO, c, (len(ident), info.capabilities))
        return ((cp.ANSWER.can_id, head), (cp.DEVICE_INFO.can_id, caps),
                *((cp.DEVICE_ID.can_id, f) for f in cp.encode_text(cp.DEVICE_ID, c, ident)))

    def _same_session(self, hello: Hello) -> bool:
        return hello == self._opening  # the identical HELLO: nonce, version and mode (a repeat is dropped once answers came)

    def _encode_sample(self, seq: int, sample: SensorSample) -> Frames:
        try:
            return cp.encode_sensor(seq, sample)
        except ValueError as exc:
            raise LinkError(f"sensor sample not sendable: {exc}") from None

    def _decode(self, frame: Received) -> Hello | Answer | object | None:
        msg, counter, values = frame
        if msg is cp.STOP:
            return STOP
        if msg is cp.HELLO:
            return Hello(*values)
        if msg is not cp.ACTUATOR:
            return None
        if self._in_session and self._last_actuator_counter >= 0:
            status, lost = classify_counter(self._last_actuator_counter, counter)
            if status is CounterCheck.REPEATED or status is CounterCheck.STALE:
                self._counters["duplicate" if status is CounterCheck.REPEATED else "out_of_order"] += 1
                return HANDLED
            self._counters["lost"] += lost
        if self._in_session:
            self._last_actuator_counter = counter
        pwm_l, pwm_r, mode, seq16 = values
        return Answer(seq16, ActuatorCommand(pwm_l, pwm_r, mode))

    def send_fault(self, fault: Fault) -> None:
        """Send FAULT and its FAULT_TEXT segments (detail cut to 64 bytes of UTF-8)."""
        detail = cp.text_bytes(fault.detail, cp.TEXT_MAX_BYTES)
        self._fault_counter = c = (self._fault_counter + 1) & 0xFF
        try:
            head = cp.encode(cp.FAULT, c, (fault.code, len(detail)))
        except ValueError as exc:
            raise LinkError(f"fault not sendable: {exc}") from None
        self._transmit(((cp.FAULT.can_id, head), *((cp.FAULT_TEXT.can_id, f) for f in cp.encode_text(cp.FAULT_TEXT, c, detail))))


def open_host_link(spec: str, bitrate: int | None = None) -> CanHostLink:
    """The bridge's CAN link on `spec` ("INTERFACE:CHANNEL"); LinkError if the bus cannot be opened."""
    return CanHostLink(spec, bitrate)


def open_device_link(spec: str, bitrate: int | None = None) -> CanDeviceLink:
    """The device emulator's CAN link on `spec` ("INTERFACE:CHANNEL"); LinkError if the bus cannot be opened."""
    return CanDeviceLink(spec, bitrate)


__all__ = ["COUNTERS", "CanDeviceLink", "CanHostLink", "open_bus", "open_device_link",
           "open_host_link", "parse_spec"]
