"""HostLink and DeviceLink over a serial byte stream (docs/protocol.md, 'Serial'): COBS + CRC-32 framing.

The session rules are hil/session.py's; this module frames them. Ports are
pyserial's (a device path, socket://, rfc2217://, loop://, and hil/fd_port.py's
fd://, pty:// and listen://HOST:PORT), read and written through
hil/serial_port.py.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable

import serial

from core.records import ActuatorCommand, Fault, SensorSample
from hil import serial_protocol as sp
from hil.fd_port import FdSerial
from hil.link import PROTOCOL_VERSION, STOP_DRAIN_MAX_S, DeviceInfo, TimingMode
from hil.serial_port import DEFAULT_BAUD, BytePort, open_serial, start
from hil.session import (
    SESSION_COUNTERS,
    STOP,
    Answer,
    DeviceSession,
    Hello,
    HostSession,
    Sample,
    Welcome,
)

LINK_COUNTERS = (*SESSION_COUNTERS, "bytes_tx", "tx_dropped")


class _SerialFraming:
    """Both ends' framing: frames out as COBS bytes, bytes in through the stream decoder."""

    COUNTERS = LINK_COUNTERS
    _counters: dict[str, int]

    def _attach(self, port: serial.SerialBase, name: str) -> None:
        self._port = BytePort(port, name)
        self._decoder = sp.StreamDecoder()
        self._pending: collections.deque[sp.Frame] = collections.deque()
        self._closed = False

    def _transmit(self, wire: bytes) -> None:
        if not self._port.write(wire):
            self._counters["tx_dropped"] += 1  # the link is full (the peer stopped reading): never wait for it
            return
        self._counters["frames_tx"] += 1
        self._counters["bytes_tx"] += len(wire)

    def _recv_frame(self, deadline: float) -> sp.Frame | None:
        pending = self._pending
        while not pending:
            remaining = deadline - time.monotonic()
            data = self._port.read(remaining)
            if data:
                pending.extend(self._decoder.feed(data))
            elif remaining <= 0:
                return None
        return pending.popleft()

    def stats(self) -> dict[str, int]:
        """Decoder counters (frames_rx, crc_errors, ...) and link counters (frames_tx, lost, ...)."""
        return {**self._decoder.counters, **self._counters}

    def close(self) -> None:
        """Release the port; safe to call twice."""
        if not self._closed:
            self._closed = True
            self._port.close()


class SerialHostLink(_SerialFraming, HostSession[bytes]):
    """The bridge's end: HELLO / HELLO_ACK, SENSOR in, ACTUATOR and STOP out."""

    def __init__(self, port: serial.SerialBase, name: str):
        HostSession.__init__(self, name)
        self._attach(port, name)

    def _begin_handshake(self, mode: TimingMode) -> None:
        self._port.write(sp.DELIMITER)  # the receiver drops any partial frame; not a frame, so not counted as one
        self._counters["bytes_tx"] += len(sp.DELIMITER)

    def _encode_hello(self, mode: TimingMode) -> bytes:
        return sp.encode(sp.Hello(PROTOCOL_VERSION, int(mode)))

    def _encode_actuator(self, seq: int, command: ActuatorCommand) -> bytes:
        return sp.encode(sp.ActuatorFrame(seq, command))

    def _encode_stop(self) -> bytes:
        return sp.encode(sp.StopFrame())

    def _flush(self) -> None:
        self._port.flush(STOP_DRAIN_MAX_S)

    def _welcome(self, frame: sp.Frame) -> Welcome | None:
        if isinstance(frame, sp.HelloAck):
            return Welcome(frame.version, frame.mode, frame.capabilities, frame.device_id)
        return None

    def _decode(self, frame: sp.Frame) -> Sample | Fault | None:
        if isinstance(frame, sp.SensorFrame):
            return Sample(frame.seq, frame.sample)
        if isinstance(frame, sp.FaultFrame):
            return Fault.report(frame.code, frame.detail)
        return None


class SerialDeviceLink(_SerialFraming, DeviceSession[bytes]):
    """The device's end: HELLO answered with HELLO_ACK, SENSOR and FAULT out, ACTUATOR and STOP in."""

    def __init__(self, port: serial.SerialBase, name: str):
        DeviceSession.__init__(self, name)
        self._attach(port, name)

    def _encode_welcome(self, info: DeviceInfo, mode: TimingMode, hello: Hello) -> bytes:
        return sp.encode(sp.HelloAck(info.protocol_version, int(mode), info.capabilities, info.device_id))

    def _session_opened(self) -> None:
        if isinstance(self._port.serial, FdSerial):
            self._port.serial.session_opened()

    def _encode_sample(self, seq: int, sample: SensorSample) -> bytes:
        return sp.encode(sp.SensorFrame(seq, sample))

    def _decode(self, frame: sp.Frame) -> Hello | Answer | object | None:
        if isinstance(frame, sp.ActuatorFrame):
            return Answer(frame.seq, frame.command)
        if isinstance(frame, sp.StopFrame):
            return STOP
        if isinstance(frame, sp.Hello):
            return Hello(frame.version, frame.mode)
        return None

    def send_fault(self, fault: Fault) -> None:
        """Send a FAULT report."""
        self._transmit(sp.encode(sp.FaultFrame(int(fault.code), fault.detail)))


def open_host_link(url: str, baud: int = DEFAULT_BAUD) -> SerialHostLink:
    """The bridge's end of a serial link on any pyserial URL or device path."""
    return SerialHostLink(open_serial(url, baud), f"serial {url}")


def device_url(spec: str) -> str:
    """The pyserial URL for a device-side port: the older spellings `pty` and `listen:[HOST:]PORT` as pty:// and listen://."""
    if spec == "pty":
        return "pty://"
    if spec.startswith("listen:") and not spec.startswith("listen://"):
        return "listen://" + spec[len("listen:"):]
    return spec


def open_device_link(url: str, baud: int = DEFAULT_BAUD, accept_timeout_s: float | None = None,
                     announce: Callable[[str], None] | None = None) -> SerialDeviceLink:
    """The device's end on a pyserial URL or path; pty:// and listen:// tell `announce` where the host finds them
    (default: print it), and listen:// waits at most accept_timeout_s (None: forever) for the host to connect."""
    url = device_url(url)
    port = open_serial(url, baud, do_not_open=True)
    if isinstance(port, FdSerial):
        port.announce = announce or (lambda where: print(f"nxtway device: {where}", flush=True))
        port.accept_timeout_s = accept_timeout_s
    start(port, url)
    return SerialDeviceLink(port, port.label if isinstance(port, FdSerial) else f"serial {url}")


__all__ = ["DEFAULT_BAUD", "SerialDeviceLink", "SerialHostLink", "device_url", "open_device_link", "open_host_link"]
