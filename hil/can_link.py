"""HostLink and DeviceLink (hil/link.py) over any CAN interface python-can supports.

A spec "INTERFACE:CHANNEL" (socketcan:can0, pcan:PCAN_USBBUS1, slcan:/dev/ttyACM0,
virtual:bench, serial:/dev/pts/3, slcan:fd://5) opens a python-can bus. Frames
are those of hil/can_protocol.py; every received frame passes the E2E CRC, the
counter and the sequence rules of docs/protocol.md ("## CAN") before it is
acted upon, and whatever is dropped is counted in stats().
"""

from __future__ import annotations

import logging
import select
import struct
import time
from typing import Any

import can
import serial

from firmware_py.records import ActuatorCommand, SensorSample
from hil import can_protocol as cp
from hil.can_e2e import CounterCheck, classify_counter
from hil.link import (
    HANDSHAKE_RETRY_S,
    PROTOCOL_VERSION,
    STOP_DRAIN_MAX_S,
    STOP_DRAIN_QUIET_S,
    STOP_REPEATS,
    Capability,
    DeviceInfo,
    Fault,
    FaultCode,
    LinkError,
    StopRequested,
    TimingMode,
)

MAX_WAIT_S = 1.0  # the longest single wait on the bus, so that an infinite deadline works everywhere
SEND_TIMEOUT_S = 0.05
MAX_PENDING_FAULTS = 64
SERIAL_FRAME_TIMEOUT_S = 0.05  # python-can serial interface: how long to wait for the rest of a frame once it began

# SocketCAN error frame classes (linux/can/error.h) in the error frame's arbitration ID.
_CAN_ERR_BUSOFF = 0x40
_ERR_CLASSES = ((0x01, "TX timeout"), (0x02, "arbitration lost"), (0x04, "controller problem"),
                (0x08, "protocol violation"), (0x10, "transceiver problem"), (0x20, "no ACK on transmission"),
                (0x40, "bus-off"), (0x80, "bus error"), (0x100, "controller restarted"))

COUNTERS = ("frames_tx", "frames_rx", "crc_errors", "malformed", "lost", "duplicate", "out_of_order", "late",
            "incomplete", "unexpected", "foreign", "retransmits", "error_frames")

_SENSOR_PART = {m.can_id: i for i, m in enumerate(cp.SENSOR_PARTS)}
_FROM_DEVICE = frozenset(m.can_id for m in cp.MESSAGES if m.sender == cp.DEVICE)
_FROM_HOST = frozenset(m.can_id for m in cp.MESSAGES if m.sender == cp.HOST)


def parse_spec(spec: str) -> tuple[str, str]:
    """Split "INTERFACE:CHANNEL" into its parts; LinkError naming the supported interfaces if it is not one."""
    interface, sep, channel = spec.partition(":")
    interface = interface.strip().lower()
    supported = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
    if not sep or not interface or not channel:
        raise LinkError(f"CAN spec {spec!r} is not INTERFACE:CHANNEL (e.g. socketcan:can0, virtual:bench); "
                        f"python-can interfaces: {supported}")
    if interface not in can.interfaces.VALID_INTERFACES:
        raise LinkError(f"unknown CAN interface {interface!r} in {spec!r}; python-can supports: {supported}")
    return interface, channel


def open_bus(spec: str, bitrate: int | None = None) -> can.BusABC:
    """Open the python-can bus named by `spec`; LinkError with python-can's reason if it cannot."""
    interface, channel = parse_spec(spec)
    kwargs: dict[str, Any] = {}
    if bitrate is not None:
        if bitrate <= 0:
            raise LinkError(f"CAN bitrate must be positive, got {bitrate}")
        kwargs["bitrate"] = bitrate
    if interface == "slcan":
        kwargs["sleep_after_open"] = 0
    if channel.startswith("fd://"):
        import hil.can_ptyport  # noqa: F401 - registers the fd:// serial URL handler
    with _CanLogCapture() as said:
        try:
            return can.Bus(interface=interface, channel=channel, **kwargs)
        except can.CanInterfaceNotImplementedError as exc:
            supported = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
            raise LinkError(f"CAN interface {interface!r} is not usable here (driver or library missing: {exc}"
                            f"{said.text()}); python-can supports: {supported}") from None
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
            hint = " (no SocketCAN in this kernel, or the interface is not up?)" if interface == "socketcan" else ""
            raise LinkError(f"cannot open CAN bus {spec!r}: {exc}{hint}{said.text()}") from None
        except Exception as exc:  # some python-can backends fail this way when their vendor library is missing
            raise LinkError(f"cannot open CAN bus {spec!r} (driver or vendor library missing?): "
                            f"{type(exc).__name__}: {exc}{said.text()}") from None


class _CanLogCapture(logging.Handler):
    """Holds python-can's log warnings while a bus opens, so a failure is reported in one line, with them."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []
        self._logger = logging.getLogger("can")

    def emit(self, record: logging.LogRecord) -> None:
        """Keep the message."""
        self.messages.append(record.getMessage().strip())

    def text(self) -> str:
        """'; python-can: ...' or ''."""
        return f"; python-can: {' '.join(self.messages)}" if self.messages else ""

    def __enter__(self) -> "_CanLogCapture":
        self._saved = (self._logger.propagate, self._logger.level)
        self._logger.addHandler(self)
        self._logger.propagate = False
        if self._logger.level == logging.NOTSET or self._logger.level > logging.WARNING:
            self._logger.setLevel(logging.WARNING)
        return self

    def __exit__(self, *exc: object) -> None:
        self._logger.removeHandler(self)
        self._logger.propagate, level = self._saved
        self._logger.setLevel(level)


def _serial_line(bus: can.BusABC):
    """The pyserial port under python-can's slcan or serial interface (None for other interfaces)."""
    kind = type(bus).__name__
    if kind == "slcanBus":
        return bus.serialPortOrig
    if kind == "SerialBus":
        bus._ser.timeout = SERIAL_FRAME_TIMEOUT_S  # its recv reads a frame with the port's timeout
        return bus._ser
    return None


class _CanEnd:
    """What both ends share: the bus, the counters, checked send and receive."""

    _RX_IDS: frozenset[int] = frozenset()

    def __init__(self, spec: str, bitrate: int | None = None, bus: can.BusABC | None = None):
        self.spec = spec
        self._socketcan = spec.lower().startswith("socketcan:")
        self._bus = bus if bus is not None else open_bus(spec, bitrate)
        self._closed = False
        self._stats: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.last_error = ""
        self._serial_port = _serial_line(self._bus)

    def stats(self) -> dict[str, int]:
        """A copy of the counters (see COUNTERS and docs/protocol.md, '## CAN')."""
        return dict(self._stats)

    def close(self) -> None:
        """Shut the bus down; safe to call twice, and when the peer has already gone."""
        if self._closed:
            return
        self._closed = True
        try:
            self._bus.shutdown()
        except (can.CanError, OSError, ValueError) as exc:
            # slcan writes "C\r" on shutdown, which fails when the other end of the line has closed
            self.last_error = f"shutdown: {exc}"
            port = getattr(self._bus, "serialPortOrig", None)
            if port is not None:
                try:
                    port.close()
                except (OSError, ValueError):
                    pass

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _send(self, can_id: int, data: bytes) -> None:
        if self._closed:
            raise LinkError(f"CAN link {self.spec} is closed")
        # timestamp stays 0: python-can's serial interface packs it as 32-bit milliseconds
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
        try:
            self._bus.send(msg, timeout=SEND_TIMEOUT_S)
        except (can.CanError, serial.SerialException, OSError) as exc:
            raise LinkError(f"CAN send failed on {self.spec}: {exc} (bus-off, no other node acknowledging, "
                            "or the adapter disappeared?)") from None
        self._stats["frames_tx"] += 1

    def _recv(self, deadline: float) -> tuple[cp.MessageDef, int, tuple[int, ...]] | None:
        """The next frame of ours that passes the CRC and layout checks, or None at `deadline` (monotonic)."""
        if self._closed:
            raise LinkError(f"CAN link {self.spec} is closed")
        stats = self._stats
        port = self._serial_port
        while True:
            remaining = deadline - time.monotonic()
            wait = min(remaining, MAX_WAIT_S) if remaining > 0 else 0  # bounded: the deadline may be infinite
            try:
                if port is None:
                    msg = self._bus.recv(timeout=wait)
                    if msg is None:
                        if remaining > MAX_WAIT_S:
                            continue
                        return None
                else:
                    # serial-line interfaces: python-can's serial ignores recv's timeout and slcan's recv(0) still
                    # blocks 1 ms on an idle line, so wait for bytes here and let python-can parse what is there
                    if not port.in_waiting:
                        if remaining <= 0:
                            return None
                        if not select.select([port], [], [], wait)[0]:
                            if remaining > MAX_WAIT_S:
                                continue
                            return None
                    msg = self._bus.recv(timeout=0)
                    if msg is None:
                        continue  # part of a line or frame so far
            except can.CanOperationError as exc:
                if isinstance(exc.__cause__, (serial.SerialException, OSError)) or port is None:
                    raise LinkError(f"CAN receive failed on {self.spec}: {exc} (the adapter or the line went away?)") from None
                stats["malformed"] += 1  # python-can's serial framing lost sync (bad delimiter): it resyncs on its own
                self.last_error = f"serial-line framing: {exc}"
                continue
            except (can.CanError, serial.SerialException, OSError) as exc:
                raise LinkError(f"CAN receive failed on {self.spec}: {exc} (the adapter or the line went away?)") from None
            except (ValueError, TypeError, IndexError, struct.error) as exc:
                stats["malformed"] += 1  # garbage or a cut frame on a serial-line interface (slcan, serial)
                self.last_error = f"unparsable frame from {self.spec}: {exc}"
                continue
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
        self._stats["error_frames"] += 1
        if not self._socketcan:
            self.last_error = f"CAN error frame on {self.spec}: {msg}"
            return
        classes = msg.arbitration_id & 0x1FFFFFFF
        names = ", ".join(name for bit, name in _ERR_CLASSES if classes & bit) or f"class 0x{classes:x}"
        self.last_error = f"CAN error frame on {self.spec}: {names}"
        if classes & _CAN_ERR_BUSOFF:
            raise LinkError(f"CAN bus-off on {self.spec} ({names}): check wiring, termination and bitrate")


class CanHostLink(_CanEnd):
    """The bridge's end over CAN (HostLink)."""

    _RX_IDS = _FROM_DEVICE

    def __init__(self, spec: str, bitrate: int | None = None, bus: can.BusABC | None = None):
        super().__init__(spec, bitrate, bus)
        self._in_session = False
        self._tx_counter = 0xFF
        self._stop_counter = 0xFF
        self._assembler = cp.SensorAssembler()
        self._last_seq = -1  # the last accepted sample's full seq, -1 before the first
        self._answered_seq = -1
        self._last_actuator = b""
        self._fault_text: cp.TextAssembler | None = None
        self._fault_code = 0
        self._fault_counter = -1
        self._faults: list[Fault] = []

    def handshake(self, mode: TimingMode, timeout_s: float) -> DeviceInfo:
        """Send HELLO every 100 ms until the device's ANSWER (and id) for this nonce arrives; LinkError if none."""
        nonce = (time.monotonic_ns() >> 10) & 0xFF
        self._in_session = False
        self._assembler = cp.SensorAssembler()
        self._last_seq = self._answered_seq = -1
        self._last_actuator = b""
        deadline = time.monotonic() + timeout_s
        hello_counter, next_hello = 0, 0.0
        answer: tuple[int, ...] | None = None
        ident: cp.TextAssembler | None = None
        while True:
            now = time.monotonic()
            if now >= deadline:
                faults = "; ".join(f"fault {f.code}: {f.detail}" for f in self._faults)
                raise LinkError(f"no answer to HELLO from the CAN device on {self.spec} within {timeout_s:g} s"
                                + (f" (it reported {faults})" if faults else ""))
            if now >= next_hello:
                self._send(cp.HELLO.can_id, cp.encode(cp.HELLO, hello_counter, (PROTOCOL_VERSION, int(mode), nonce)))
                hello_counter = (hello_counter + 1) & 0xFF
                next_hello = now + HANDSHAKE_RETRY_S
            got = self._recv(min(deadline, next_hello))
            if got is None:
                continue
            msg, counter, values = got
            if msg is cp.ANSWER:
                if values[2] != nonce or answer is not None:
                    self._stats["unexpected"] += 1
                    continue
                answer = values
                ident = cp.TextAssembler(counter, values[3])
            elif msg is cp.DEVICE_ID:
                dropped = ident.feed(counter, values) if ident is not None else "incomplete"  # no header: lost
                if dropped:
                    self._stats[dropped] += 1
            elif msg is cp.FAULT or msg is cp.FAULT_TEXT:
                self._on_fault_frame(msg, counter, values)
                continue
            else:
                self._stats["unexpected"] += 1
                continue
            if answer is not None and ident is not None and ident.complete():
                device_id = ident.text()
                if device_id is None:
                    self._stats["malformed"] += 1
                    answer, ident = None, None  # wait for the answer to the next HELLO
                    continue
                version, timing_mode, _, _, capabilities = answer
                if version != PROTOCOL_VERSION:
                    raise LinkError(f"the CAN device speaks protocol version {version}, this host {PROTOCOL_VERSION}")
                if timing_mode != int(mode):
                    raise LinkError(f"the CAN device answered timing mode {TimingMode(timing_mode).name.lower()}, "
                                    f"the host asked for {mode.name.lower()}")
                self._in_session = True
                return DeviceInfo(version, device_id, capabilities, TimingMode(timing_mode))

    def recv_sensor(self, timeout_s: float) -> tuple[int, SensorSample] | None:
        """The next complete, newer sample as (seq, sample); re-sends the last answer when its sample comes again."""
        deadline = time.monotonic() + timeout_s
        stats = self._stats
        while True:
            got = self._recv(deadline)
            if got is None:
                return None
            msg, counter, values = got
            part = _SENSOR_PART.get(msg.can_id)
            if part is None:
                if msg is cp.FAULT or msg is cp.FAULT_TEXT:
                    self._on_fault_frame(msg, counter, values)
                else:
                    stats["unexpected"] += 1
                continue
            if not self._in_session:
                stats["unexpected"] += 1
                continue
            done = self._assembler.feed(part, counter, values)
            if self._assembler.dropped:
                stats[self._assembler.dropped] += 1
            if done is None:
                continue
            seq16, sample = done
            if self._last_seq < 0:
                self._last_seq = seq16
                return seq16, sample
            status, lost = classify_counter(self._last_seq, seq16, cp.SEQ_WIRE_MODULO)
            if status is CounterCheck.REPEATED:
                stats["duplicate"] += 1
                if self._answered_seq == self._last_seq and self._last_actuator:
                    self._send(cp.ACTUATOR.can_id, self._last_actuator)  # byte for byte: the device may have missed it
                    stats["retransmits"] += 1
                continue
            if status is CounterCheck.STALE:
                stats["out_of_order"] += 1
                continue
            stats["lost"] += lost
            self._last_seq += lost + 1
            return self._last_seq, sample

    def send_actuator(self, seq: int, command: ActuatorCommand) -> None:
        """Send the ACTUATOR frame answering sample `seq`."""
        self._tx_counter = (self._tx_counter + 1) & 0xFF
        try:
            data = cp.encode_actuator(self._tx_counter, seq, command)
        except ValueError as exc:
            raise LinkError(f"actuator command not sendable: {exc}") from None
        self._send(cp.ACTUATOR.can_id, data)
        self._answered_seq, self._last_actuator = seq, data

    def send_stop(self) -> None:
        """Send STOP three times (it has no answer), then take in what was still in flight so the counters are complete."""
        self._stop_counter = (self._stop_counter + 1) & 0xFF
        frame = cp.encode(cp.STOP, self._stop_counter, ())
        self._send(cp.STOP.can_id, frame)  # a failure here means the device is gone without its STOP: the caller hears of it
        self._in_session = False
        try:
            for _ in range(STOP_REPEATS - 1):
                self._send(cp.STOP.can_id, frame)  # the same frame: a device that already stopped drops the repeats
            now = time.monotonic()
            quiet_until, give_up = now + STOP_DRAIN_QUIET_S, now + STOP_DRAIN_MAX_S
            while (got := self._recv(min(quiet_until, give_up))) is not None:
                quiet_until = time.monotonic() + STOP_DRAIN_QUIET_S
                msg, counter, values = got
                if msg is cp.FAULT or msg is cp.FAULT_TEXT:
                    self._on_fault_frame(msg, counter, values)
        except LinkError:
            pass  # the device took the first STOP and went away, as it may

    def poll_faults(self) -> list[Fault]:
        """Fault reports (complete: header and text) received since the last call."""
        faults, self._faults = self._faults, []
        return faults

    def _on_fault_frame(self, msg: cp.MessageDef, counter: int, values: tuple[int, ...]) -> None:
        stats = self._stats
        if msg is cp.FAULT:
            if counter == self._fault_counter:
                stats["duplicate"] += 1
                return
            if self._fault_text is not None:
                stats["incomplete"] += 1
                self._push_fault(Fault.report(self._fault_code, "(detail lost)"))
            self._fault_counter, self._fault_code = counter, values[0]
            self._fault_text = cp.TextAssembler(counter, values[1])
        elif self._fault_text is None:
            stats["duplicate" if counter == self._fault_counter else "incomplete"] += 1
            return
        else:
            dropped = self._fault_text.feed(counter, values)
            if dropped:
                stats[dropped] += 1
                return
        if self._fault_text.complete():
            text = self._fault_text.text()
            if text is None:
                stats["malformed"] += 1
                text = "(detail not valid UTF-8)"
            self._push_fault(Fault.report(self._fault_code, text))
            self._fault_text = None

    def _push_fault(self, fault: Fault) -> None:
        if len(self._faults) >= MAX_PENDING_FAULTS:
            del self._faults[0]  # nobody polls: keep memory flat, keep the newest
        self._faults.append(fault)


class CanDeviceLink(_CanEnd):
    """The device's (emulator's) end over CAN (DeviceLink)."""

    _RX_IDS = _FROM_HOST

    def __init__(self, spec: str, bitrate: int | None = None, bus: can.BusABC | None = None):
        super().__init__(spec, bitrate, bus)
        self._answer_frames: tuple[bytes, ...] = ()
        self._nonce = -1
        self._answer_counter = 0xFF
        self._fault_counter = 0xFF
        self._pending_hello: tuple[int, int, tuple[int, ...]] | None = None
        self._acted = False  # an ACTUATOR was accepted in this session
        self._last_actuator_counter = -1
        self._last_sent_seq = -1
        self._answered_seq = -1

    def wait_handshake(self, info: DeviceInfo, timeout_s: float) -> TimingMode:
        """Wait for a HELLO this device can serve, answer it with ANSWER + DEVICE_ID, return the mode asked for."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self._pending_hello is not None:
                got, self._pending_hello = self._pending_hello, None
            else:
                got = self._recv(deadline)
            if got is None:
                raise LinkError(f"no HELLO from the host on CAN {self.spec} within {timeout_s:g} s")
            msg, counter, values = got
            if msg is not cp.HELLO:
                self._stats["unexpected"] += 1
                continue
            version, mode, nonce = values
            if version != info.protocol_version:
                self.send_fault(Fault.report(FaultCode.UNSUPPORTED_VERSION, f"host speaks version {version}, device {info.protocol_version}"))
                continue
            mode_bit = Capability.LOCKSTEP if mode == TimingMode.LOCKSTEP else Capability.REALTIME
            if not info.capabilities & mode_bit:
                self.send_fault(Fault.report(FaultCode.UNSUPPORTED_MODE, f"timing mode {TimingMode(mode).name.lower()} not supported"))
                continue
            self._answer(info, mode, nonce)
            return TimingMode(mode)

    def _answer(self, info: DeviceInfo, mode: int, nonce: int) -> None:
        ident = cp.text_bytes(info.device_id, cp.ANSWER.signals[3].hi)
        self._answer_counter = (self._answer_counter + 1) & 0xFF
        c = self._answer_counter
        self._answer_frames = (cp.encode(cp.ANSWER, c, (info.protocol_version, mode, nonce, len(ident), info.capabilities)),
                               *cp.encode_text(cp.DEVICE_ID, c, ident))
        self._nonce = nonce
        self._acted = False
        self._last_actuator_counter = -1
        self._last_sent_seq = -1
        self._answered_seq = -1
        self._send_answer()

    def _send_answer(self) -> None:
        self._send(cp.ANSWER.can_id, self._answer_frames[0])
        for frame in self._answer_frames[1:]:
            self._send(cp.DEVICE_ID.can_id, frame)

    def send_sensor(self, seq: int, sample: SensorSample) -> None:
        """Send the three frames of sample `seq` (a re-send of the same seq is byte-identical)."""
        try:
            frames = cp.encode_sensor(seq, sample)
        except ValueError as exc:
            raise LinkError(f"sensor sample not sendable: {exc}") from None
        for can_id, data in frames:
            self._send(can_id, data)
        self._last_sent_seq = seq

    def recv_actuator(self, timeout_s: float) -> tuple[int, ActuatorCommand] | None:
        """The answer to the latest sample sent, once, as (seq, command); StopRequested on STOP."""
        deadline = time.monotonic() + timeout_s
        stats = self._stats
        while True:
            got = self._recv(deadline)
            if got is None:
                return None
            msg, counter, values = got
            if msg is cp.STOP:
                raise StopRequested("the host sent STOP")
            if msg is cp.HELLO:
                if values[2] != self._nonce:
                    self._pending_hello = got  # a new session: the next wait_handshake answers it
                    raise StopRequested("the host opened a new session")
                if self._acted:
                    stats["unexpected"] += 1
                else:
                    self._send_answer()  # our answer may have been lost
                continue
            if msg is not cp.ACTUATOR or self._nonce < 0:
                stats["unexpected"] += 1
                continue
            if self._last_actuator_counter >= 0:
                status, lost = classify_counter(self._last_actuator_counter, counter)
                if status is CounterCheck.REPEATED:
                    stats["duplicate"] += 1
                    continue
                if status is CounterCheck.STALE:
                    stats["out_of_order"] += 1
                    continue
                stats["lost"] += lost
            self._last_actuator_counter = counter
            pwm_l, pwm_r, mode, seq16 = values
            if self._last_sent_seq < 0:
                stats["out_of_order"] += 1
                continue
            half = cp.SEQ_WIRE_MODULO // 2
            ahead = (seq16 - self._last_sent_seq + half) % cp.SEQ_WIRE_MODULO - half  # signed 16-bit difference
            if ahead:
                stats["late" if ahead < 0 else "out_of_order"] += 1  # an older sample's answer, or a never-sent one's
                continue
            seq = self._last_sent_seq
            if seq == self._answered_seq:
                stats["duplicate"] += 1
                continue
            self._answered_seq = seq
            self._acted = True
            return seq, ActuatorCommand(pwm_l, pwm_r, mode)

    def send_fault(self, fault: Fault) -> None:
        """Send FAULT and its FAULT_TEXT segments (detail cut to 64 bytes of UTF-8)."""
        detail = cp.text_bytes(fault.detail, cp.TEXT_MAX_BYTES)
        self._fault_counter = (self._fault_counter + 1) & 0xFF
        c = self._fault_counter
        try:
            head = cp.encode(cp.FAULT, c, (fault.code, len(detail)))
        except ValueError as exc:
            raise LinkError(f"fault not sendable: {exc}") from None
        self._send(cp.FAULT.can_id, head)
        for frame in cp.encode_text(cp.FAULT_TEXT, c, detail):
            self._send(cp.FAULT_TEXT.can_id, frame)


def open_host_link(spec: str, bitrate: int | None = None) -> CanHostLink:
    """The bridge's CAN link on `spec` ("INTERFACE:CHANNEL"); LinkError if the bus cannot be opened."""
    return CanHostLink(spec, bitrate)


def open_device_link(spec: str, bitrate: int | None = None) -> CanDeviceLink:
    """The device emulator's CAN link on `spec` ("INTERFACE:CHANNEL"); LinkError if the bus cannot be opened."""
    return CanDeviceLink(spec, bitrate)
