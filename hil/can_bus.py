"""A python-can bus as the CAN links use it: open by "INTERFACE:CHANNEL", send, receive by deadline, shut down.

This is the one place that knows python-can's insides. Its serial-line
interfaces (slcan, serial) need the pyserial port under them, which python-can
does not expose: slcan keeps it as `serialPortOrig`, serial as the private
`_ser`. Every failure is a LinkError naming the spec; an unparsable frame on a
serial line is a GarbledFrame, which the link counts and goes on.

Sends never block the 4 ms loop (docs/protocol.md, 'Link full'): every
backend is asked with timeout 0, and a frame it cannot take at once is
refused (send returns False, the link counts it in tx_dropped). python-can's
serial-line interfaces would otherwise wait: slcan writes with the port's
write timeout and then drains it (tcdrain, which waits for good on a peer
that stopped reading), serial writes with no timeout at all. So on a serial
line the pyserial port's write goes through hil/serial_port.py's BytePort
(one non-blocking write, a partly written line's tail kept in a one-frame
backlog) and its flush does nothing; its reads go through ReadAhead, which
takes in all that has arrived in one read.
"""

from __future__ import annotations

import errno
import logging
import select
import struct
import time
from typing import Any

import can
import serial

import hil.fd_port  # noqa: F401 - registers the fd:// serial URL handler (slcan:fd://N)
from hil.link import MAX_WAIT_S, LinkError
from hil.serial_port import BytePort

SEND_TIMEOUT_S = 0.0  # never wait for room: a frame the interface cannot take now is dropped and counted
SERIAL_FRAME_TIMEOUT_S = 0.05  # python-can serial interface: how long to wait for the rest of a frame once it began

# SocketCAN error frame classes (linux/can/error.h) in the error frame's arbitration ID.
_CAN_ERR_BUSOFF = 0x40
_ERR_CLASSES = ((0x01, "TX timeout"), (0x02, "arbitration lost"), (0x04, "controller problem"),
                (0x08, "protocol violation"), (0x10, "transceiver problem"), (0x20, "no ACK on transmission"),
                (0x40, "bus-off"), (0x80, "bus error"), (0x100, "controller restarted"))


class GarbledFrame(Exception):
    """A serial-line interface received bytes python-can could not parse as a frame (it resyncs on its own)."""


class _LineFull(Exception):
    """A serial line had no room for a whole frame: python-can's send is abandoned, the frame dropped."""


def _is_full(exc: BaseException) -> bool:
    """Whether a python-can send failed only because the interface had no room now (the frame can be dropped)."""
    cause = exc.__cause__
    if isinstance(exc, _LineFull) or isinstance(cause, _LineFull) or isinstance(exc, can.CanTimeoutError):
        return True
    if isinstance(cause, OSError) and cause.errno in (errno.ENOBUFS, errno.EAGAIN):
        return True  # socketcan: the transmit queue is full
    return isinstance(exc, can.CanOperationError) and "buffer full" in str(exc).lower()  # socketcan's select timed out


def _with_cause(exc: BaseException) -> str:
    """The exception's text, with its cause's when python-can wrapped one ("Could not read from serial device: read failed: ...")."""
    cause = exc.__cause__
    return f"{exc}: {cause}" if cause is not None and str(cause) and str(cause) not in str(exc) else str(exc)


def _supported() -> str:
    return ", ".join(sorted(can.interfaces.VALID_INTERFACES))


def parse_spec(spec: str) -> tuple[str, str]:
    """Split "INTERFACE:CHANNEL" into its parts; LinkError naming the supported interfaces if it is not one."""
    interface, sep, channel = spec.partition(":")
    interface = interface.strip().lower()
    if not sep or not interface or not channel:
        raise LinkError(f"CAN spec {spec!r} is not INTERFACE:CHANNEL (e.g. socketcan:can0, virtual:bench); "
                        f"python-can interfaces: {_supported()}")
    if interface not in can.interfaces.VALID_INTERFACES:
        raise LinkError(f"unknown CAN interface {interface!r} in {spec!r}; python-can supports: {_supported()}")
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
    with _CanLogCapture() as said:
        try:
            return can.Bus(interface=interface, channel=channel, **kwargs)
        except can.CanInterfaceNotImplementedError as exc:
            raise LinkError(f"CAN interface {interface!r} is not usable here (driver or library missing: {exc}"
                            f"{said.text()}); python-can supports: {_supported()}") from None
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

    def __enter__(self) -> _CanLogCapture:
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


class ReadAhead:
    """A pyserial port whose reads take in at once all the kernel holds, and then serve python-can from memory.

    python-can's slcan reads a line one byte per read (each a select and a
    read system call: about 0.8 ms for a sample's 66 bytes here), its serial
    interface a frame in six reads; a host that reads slower than the device
    sends falls behind for good on a loaded machine. Reads here return what
    pyserial's would, in the same order; `in_waiting` counts the bytes held.
    Everything else is the port's.
    """

    def __init__(self, raw: serial.SerialBase):
        self.raw = raw
        self._held = bytearray()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.raw, name)

    @property
    def in_waiting(self) -> int:
        """Bytes held here and in the kernel."""
        return len(self._held) + self.raw.in_waiting

    def read(self, size: int = 1) -> bytes:
        """Up to `size` bytes, waiting at most the port's timeout as pyserial does; all the kernel holds is taken in."""
        held = self._held
        if len(held) < size:
            held += self.raw.read(max(size - len(held), self.raw.in_waiting))
        out = bytes(held[:size])
        del held[:size]
        return out

    def reset_input_buffer(self) -> None:
        """Drop what is held here and in the kernel."""
        self._held.clear()
        self.raw.reset_input_buffer()


def _serial_line(bus: can.BusABC) -> tuple[serial.SerialBase, ReadAhead] | None:
    """The pyserial port under python-can's slcan or serial interface, and the ReadAhead python-can now reads through
    (None for other interfaces)."""
    from can.interfaces.serial.serial_can import SerialBus
    from can.interfaces.slcan import slcanBus

    if isinstance(bus, slcanBus):
        port = bus.serialPortOrig
        bus.serialPortOrig = line = ReadAhead(port)
        return port, line
    if isinstance(bus, SerialBus):
        port = bus._ser
        port.timeout = SERIAL_FRAME_TIMEOUT_S  # its recv reads a frame with the port's timeout
        bus._ser = line = ReadAhead(port)
        return port, line
    return None


def error_frame_text(msg: can.Message, socketcan: bool) -> tuple[str, bool]:
    """What an error frame says (SocketCAN's class bits decoded), and whether it reports bus-off."""
    if not socketcan:
        return str(msg), False
    classes = msg.arbitration_id & 0x1FFFFFFF
    names = ", ".join(name for bit, name in _ERR_CLASSES if classes & bit) or f"class 0x{classes:x}"
    return names, bool(classes & _CAN_ERR_BUSOFF)


class CanBus:
    """One python-can bus: send a classic frame, receive the next message by a deadline, shut down once."""

    def __init__(self, spec: str, bus: can.BusABC):
        self.spec = spec
        self.socketcan = spec.lower().startswith("socketcan:")
        self._bus = bus
        serial_line = _serial_line(bus)
        self._line: ReadAhead | None = None
        self._writer: BytePort | None = None
        if serial_line is not None:
            port, self._line = serial_line
            self._writer = BytePort(port, f"CAN {spec}")
            if self._writer.nonblocking:
                self._line.write = self._write_line  # python-can's send ends in port.write (and slcan's in flush)
                self._line.flush = lambda: None
            else:  # a port with no descriptor (e.g. socket://): pyserial's own write, with no wait
                port.write_timeout = 0
        self.closed = False

    def _write_line(self, data: bytes) -> int:
        """python-can's serial-line write: the whole line now (or its tail in the backlog), else _LineFull."""
        if not self._writer.write(bytes(data)):
            raise _LineFull(f"{self.spec}: the line is full (the peer stopped reading)")
        return len(data)

    def send(self, can_id: int, data: bytes) -> bool:
        """Send one classic frame now; False if the interface has no room for it (never waits); LinkError if it cannot go out."""
        if self.closed:
            raise LinkError(f"CAN link {self.spec} is closed")
        # timestamp stays 0: python-can's serial interface packs it as 32-bit milliseconds
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
        try:
            self._bus.send(msg, timeout=SEND_TIMEOUT_S)
        except (can.CanError, serial.SerialException, OSError, _LineFull, LinkError) as exc:
            if _is_full(exc):
                return False
            reason = exc.__cause__ if isinstance(exc.__cause__, LinkError) else exc  # the line's writer found the port gone
            raise LinkError(f"CAN send failed on {self.spec}: {reason} (bus-off, no other node acknowledging, "
                            "or the adapter disappeared?)") from None
        return True

    def recv(self, deadline: float) -> can.Message | None:
        """The next message, or None at `deadline` (monotonic); GarbledFrame for line noise, LinkError if the bus went away."""
        if self.closed:
            raise LinkError(f"CAN link {self.spec} is closed")
        line = self._line
        if self._writer is not None:
            try:
                self._writer.push_backlog()  # a partly written line goes on as room frees
            except LinkError as exc:
                raise LinkError(f"CAN send failed on {self.spec}: {exc}") from None
        while True:
            remaining = deadline - time.monotonic()
            wait = min(remaining, MAX_WAIT_S) if remaining > 0 else 0  # bounded: the deadline may be infinite
            try:
                if line is None:
                    msg = self._bus.recv(timeout=wait)
                    if msg is None and remaining > MAX_WAIT_S:
                        continue
                    return msg
                # serial-line interfaces: python-can's serial ignores recv's timeout and slcan's recv(0) still
                # blocks 1 ms on an idle line, so wait for bytes here and let python-can parse what is there
                if not line.in_waiting:
                    if remaining <= 0:
                        return None
                    if not select.select([line], [], [], wait)[0]:
                        if remaining > MAX_WAIT_S:
                            continue
                        return None
                msg = self._bus.recv(timeout=0)
                if msg is not None:
                    return msg  # else: part of a line or frame so far
            except can.CanOperationError as exc:
                if isinstance(exc.__cause__, (serial.SerialException, OSError)) or line is None:
                    raise LinkError(f"CAN receive failed on {self.spec}: {_with_cause(exc)} (the adapter or the line went away?)") from None
                raise GarbledFrame(f"serial-line framing: {exc}") from None  # a bad delimiter: python-can resyncs
            except (can.CanError, serial.SerialException, OSError) as exc:
                raise LinkError(f"CAN receive failed on {self.spec}: {_with_cause(exc)} (the adapter or the line went away?)") from None
            except (ValueError, TypeError, IndexError, struct.error) as exc:
                raise GarbledFrame(f"unparsable frame from {self.spec}: {exc}") from None

    def shutdown(self) -> str:
        """Shut the bus down once; '' or what went wrong (slcan's closing "C\\r" fails when the peer has gone)."""
        if self.closed:
            return ""
        self.closed = True
        try:
            self._bus.shutdown()
        except (can.CanError, OSError, ValueError) as exc:
            if self._line is not None:
                try:
                    self._line.close()
                except (OSError, ValueError):
                    pass
            return f"shutdown: {exc}"
        return ""
