"""HostLink and DeviceLink over a serial byte stream (docs/protocol.md, 'Serial').

Ports come from pyserial's serial_for_url, so a device path, socket://,
rfc2217:// and loop:// all work; the device side can also create a
pseudo-terminal (`pty`) or listen on TCP (`listen:HOST:PORT`) itself.
The links check sequence numbers and count every frame they drop.
"""

from __future__ import annotations

import collections
import math
import os
import select
import socket
import termios
import time

import serial
from serial import serialposix
from serial.urlhandler import protocol_socket

from hil import serial_protocol as sp
from hil.fd_port import FdPort, open_pty, open_tcp_server
from hil.link import (
    HANDSHAKE_RETRY_S,
    PROTOCOL_VERSION,
    STOP_DRAIN_MAX_S,
    STOP_DRAIN_QUIET_S,
    STOP_REPEATS,
    DeviceInfo,
    Fault,
    LinkError,
    StopRequested,
    TimingMode,
)
from firmware_py.records import ActuatorCommand, SensorSample

LINK_COUNTERS = ("frames_tx", "bytes_tx", "unexpected", "lost", "duplicate", "out_of_order", "late", "retransmits")
DEFAULT_BAUD = 460800
READ_CHUNK_BYTES = 4096


def _open_port(url: str, baud: int):
    try:
        port = serial.serial_for_url(url, baudrate=baud, timeout=0, write_timeout=2.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LinkError(f"cannot open serial port {url!r}: {exc}") from None
    return port


def _set_timeout(port, timeout_s: float) -> None:
    """Change the read timeout without pyserial's termios reconfiguration on every read."""
    if isinstance(port, serial.SerialBase):
        port._timeout = timeout_s
    else:
        port.timeout = timeout_s


def _port_fd(port) -> int | None:
    """The descriptor to select/read/write directly, or None where only pyserial's own calls are safe.

    pyserial's socket:// port reports in_waiting as 0 or 1 (not a byte count), so
    going through it reads a frame a byte or two per call; its socket is used
    directly instead, with Nagle off as on the device's accepted socket.
    """
    if isinstance(port, protocol_socket.Serial) and port._socket is not None:
        port._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return port._socket.fileno()
    fd = getattr(port, "fd", None)
    return fd if isinstance(fd, int) and fd >= 0 and isinstance(port, (serialposix.Serial, FdPort)) else None


class _SerialEnd:
    """What both ends share: the port, the stream decoder, pending frames and the counters."""

    def __init__(self, port, name: str):
        self._port = port
        self.name = name
        self._decoder = sp.StreamDecoder()
        self._pending: collections.deque = collections.deque()
        self._counters = dict.fromkeys(LINK_COUNTERS, 0)
        self._closed = False
        self._fd = _port_fd(port)

    def _write(self, frame: sp.Frame) -> bytes:
        wire = sp.encode(frame)
        self._write_raw(wire)
        return wire

    def _write_raw(self, wire: bytes) -> None:
        try:
            if self._fd is not None:
                try:
                    written = os.write(self._fd, wire)
                except BlockingIOError:  # pyserial's fds are non-blocking: let it wait (up to its write timeout)
                    written = 0
                if written != len(wire):
                    self._port.write(wire[written:])
            else:
                self._port.write(wire)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"{self.name}: write failed, the other end closed the port or vanished ({exc})") from None
        self._counters["frames_tx"] += 1
        self._counters["bytes_tx"] += len(wire)

    def _next_frame(self, deadline: float) -> sp.Frame | None:
        """The next valid frame, waiting until `deadline` (time.monotonic) at most."""
        pending = self._pending
        while not pending:
            remaining = deadline - time.monotonic()
            data = self._read(remaining)
            if data:
                pending.extend(self._decoder.feed(data))
            elif remaining <= 0:
                return None
        return pending.popleft()

    def _read(self, timeout_s: float) -> bytes:
        if self._fd is not None:
            return self._read_fd(timeout_s)
        port = self._port
        try:
            waiting = port.in_waiting
            if waiting or timeout_s <= 0:
                return port.read(waiting) if waiting else b""
            _set_timeout(port, timeout_s)
            data = port.read(1)
            if data:
                more = port.in_waiting
                if more:
                    data += port.read(more)
            return data
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"{self.name}: the other end closed the port or vanished ({exc})") from None
        except TypeError as exc:  # pyserial's posix read after the port was closed under it
            raise LinkError(f"{self.name}: the port was closed ({exc})") from None

    def _read_fd(self, timeout_s: float) -> bytes:
        """The fast path for ports on a file descriptor (ttys, ptys, accepted sockets): one select, one read."""
        fd = self._fd
        try:
            ready, _, _ = select.select((fd,), (), (), timeout_s if timeout_s > 0 else 0)
            if not ready:
                return b""
            data = os.read(fd, READ_CHUNK_BYTES)
        except InterruptedError:
            return b""
        except (OSError, ValueError) as exc:
            raise LinkError(f"{self.name}: the other end closed the port or vanished ({exc})") from None
        if not data:
            raise LinkError(f"{self.name}: the other end closed the port or vanished (end of file)")
        return data

    def stats(self) -> dict[str, int]:
        """Decoder counters (frames_rx, crc_errors, ...) and link counters (frames_tx, lost, ...)."""
        return {**self._decoder.counters, **self._counters}

    def close(self) -> None:
        """Release the port; safe to call twice."""
        if not self._closed:
            self._closed = True
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass


class SerialHostLink(_SerialEnd):
    """The bridge's end: handshake, in-sequence sensor frames, actuator answers, stop."""

    def __init__(self, port, name: str):
        super().__init__(port, name)
        self._last_seq: int | None = None
        self._answer: tuple[int, bytes] | None = None
        self._faults: list[Fault] = []

    def handshake(self, mode: TimingMode, timeout_s: float) -> DeviceInfo:
        """Send HELLO every 100 ms until the device answers; LinkError on refusal or silence."""
        deadline = time.monotonic() + timeout_s
        self._write_raw(sp.DELIMITER)
        self._counters["frames_tx"] -= 1  # the lone delimiter is not a frame
        while time.monotonic() < deadline:
            self._write(sp.Hello(PROTOCOL_VERSION, int(mode)))
            retry = min(deadline, time.monotonic() + HANDSHAKE_RETRY_S)
            while (frame := self._next_frame(retry)) is not None:
                if isinstance(frame, sp.HelloAck):
                    if frame.version != PROTOCOL_VERSION or frame.mode != mode:
                        raise LinkError(f"{self.name}: device answered version {frame.version} mode {frame.mode}, "
                                        f"expected version {PROTOCOL_VERSION} mode {int(mode)}")
                    self._last_seq, self._answer = None, None  # frames after the ACK stay pending
                    return DeviceInfo(frame.version, frame.device_id, frame.capabilities, TimingMode(frame.mode))
                if isinstance(frame, sp.FaultFrame) and frame.code in (sp.FaultCode.UNSUPPORTED_VERSION, sp.FaultCode.UNSUPPORTED_MODE):
                    raise LinkError(f"{self.name}: device refused the session: {sp.FaultCode(frame.code).name} ({frame.detail})")
                self._counters["unexpected"] += 1
        raise LinkError(f"{self.name}: no answer from a device within {timeout_s:g} s (is the device running on the other end?)")

    def recv_sensor(self, timeout_s: float) -> tuple[int, SensorSample] | None:
        """The next sensor frame newer than the last one taken, or None on timeout."""
        deadline = time.monotonic() + timeout_s
        counters = self._counters
        while (frame := self._next_frame(deadline)) is not None:
            if isinstance(frame, sp.SensorFrame):
                if self._last_seq is None:
                    self._last_seq = frame.seq
                    return frame.seq, frame.sample
                d = sp.seq_diff(frame.seq, self._last_seq)
                if d > 0:
                    counters["lost"] += d - 1
                    self._last_seq = frame.seq
                    return frame.seq, frame.sample
                if d == 0:
                    counters["duplicate"] += 1
                    if self._answer is not None and self._answer[0] == frame.seq:
                        self._write_raw(self._answer[1])
                        counters["retransmits"] += 1
                else:
                    counters["out_of_order"] += 1
            elif isinstance(frame, sp.FaultFrame):
                self._faults.append(Fault.report(frame.code, frame.detail))
            else:
                counters["unexpected"] += 1
        return None

    def send_actuator(self, seq: int, command: ActuatorCommand) -> None:
        """Answer sensor frame `seq`; the answer is kept to re-send if the device re-sends that frame."""
        self._answer = (seq, self._write(sp.ActuatorFrame(seq, command)))

    def send_stop(self) -> None:
        """Send STOP three times (it has no answer), then take in what was still in flight so the counters are complete."""
        wire = sp.encode(sp.StopFrame())
        self._write_raw(wire)  # a failure here means the device is gone without its STOP: the caller hears of it
        try:
            for _ in range(STOP_REPEATS - 1):
                self._write_raw(wire)
        except LinkError:
            return  # the device took the first STOP and closed its end
        try:
            self._port.flush()
        except (serial.SerialException, OSError, termios.error):
            pass  # the device already closed its end: STOP was still written
        quiet_until = time.monotonic() + STOP_DRAIN_QUIET_S
        give_up = time.monotonic() + STOP_DRAIN_MAX_S
        try:
            while (now := time.monotonic()) < min(quiet_until, give_up):
                data = self._read(min(quiet_until, give_up) - now)
                if data:
                    self._pending.extend(self._decoder.feed(data))
                    quiet_until = time.monotonic() + STOP_DRAIN_QUIET_S
        except LinkError:
            pass  # the device closed the port on STOP, as it may
        for frame in self._pending:
            if isinstance(frame, sp.FaultFrame):
                self._faults.append(Fault.report(frame.code, frame.detail))
        self._pending.clear()

    def poll_faults(self) -> list[Fault]:
        """Fault reports received since the last call."""
        faults, self._faults = self._faults, []
        return faults


class SerialDeviceLink(_SerialEnd):
    """The device's end: answer the handshake, send samples, take the answer to the latest one."""

    def __init__(self, port, name: str, on_session=None):
        super().__init__(port, name)
        self._info: DeviceInfo | None = None
        self._awaited: int | None = None
        self._answered = False
        self._any_answer = False
        self._pending_hello: sp.Hello | None = None
        self._on_session = on_session

    def wait_handshake(self, info: DeviceInfo, timeout_s: float) -> TimingMode:
        """Wait for a good HELLO (math.inf: forever), answer HELLO_ACK, return the mode asked for."""
        deadline = time.monotonic() + timeout_s if math.isfinite(timeout_s) else math.inf
        not_ready_sent = False
        while True:
            frame, self._pending_hello = self._pending_hello, None
            if frame is None:
                frame = self._next_frame(min(deadline, time.monotonic() + 1.0))
            if frame is None:
                if time.monotonic() >= deadline:
                    raise LinkError(f"{self.name}: no host said HELLO within {timeout_s:g} s")
                continue
            if isinstance(frame, sp.Hello):
                mode = self._check_hello(frame, info)
                if mode is not None:
                    self._info = DeviceInfo(info.protocol_version, info.device_id, info.capabilities, mode)
                    self._send_ack()
                    self._awaited, self._answered, self._any_answer = None, False, False
                    if self._on_session is not None:
                        self._on_session()
                    return mode
            else:
                self._counters["unexpected"] += 1
                if isinstance(frame, sp.ActuatorFrame) and not not_ready_sent:
                    not_ready_sent = True
                    self.send_fault(Fault.report(sp.FaultCode.NOT_READY, "ACTUATOR outside a session"))

    def _check_hello(self, hello: sp.Hello, info: DeviceInfo) -> TimingMode | None:
        if hello.version != info.protocol_version:
            self.send_fault(Fault.report(sp.FaultCode.UNSUPPORTED_VERSION, f"device speaks version {info.protocol_version}"))
            return None
        needed = {TimingMode.REALTIME: sp.Capability.REALTIME, TimingMode.LOCKSTEP: sp.Capability.LOCKSTEP}
        if hello.mode not in (0, 1) or not info.capabilities & needed[TimingMode(hello.mode)]:
            self.send_fault(Fault.report(sp.FaultCode.UNSUPPORTED_MODE, f"timing mode {hello.mode} not supported"))
            return None
        return TimingMode(hello.mode)

    def _send_ack(self) -> None:
        info = self._info
        self._write(sp.HelloAck(info.protocol_version, int(info.timing_mode), info.capabilities, info.device_id))

    def send_sensor(self, seq: int, sample: SensorSample) -> None:
        """Send a sample; from now on only the answer to `seq` is taken."""
        self._write(sp.SensorFrame(seq, sample))
        if seq != self._awaited:
            self._awaited, self._answered = seq, False

    def recv_actuator(self, timeout_s: float) -> tuple[int, ActuatorCommand] | None:
        """The answer to the latest sample (once), or None on timeout; StopRequested on STOP or a new HELLO."""
        deadline = time.monotonic() + timeout_s
        counters = self._counters
        while (frame := self._next_frame(deadline)) is not None:
            if isinstance(frame, sp.ActuatorFrame):
                if self._awaited is None:
                    counters["unexpected"] += 1
                    continue
                d = sp.seq_diff(frame.seq, self._awaited)
                if d == 0 and not self._answered:
                    self._answered = self._any_answer = True
                    return frame.seq, frame.command
                counters["duplicate" if d == 0 else "late" if d < 0 else "out_of_order"] += 1
            elif isinstance(frame, sp.StopFrame):
                raise StopRequested("the host sent STOP")
            elif isinstance(frame, sp.Hello):
                if not self._any_answer and self._info is not None and frame.mode == self._info.timing_mode:
                    self._send_ack()  # our first HELLO_ACK may have been lost
                else:
                    self._pending_hello = frame
                    raise StopRequested("the host opened a new session")
            else:
                counters["unexpected"] += 1
        return None

    def send_fault(self, fault: Fault) -> None:
        """Send a FAULT report."""
        self._write(sp.FaultFrame(int(fault.code), fault.detail))


def open_host_link(url: str, baud: int = DEFAULT_BAUD) -> SerialHostLink:
    """The bridge's end of a serial link on any pyserial URL or device path."""
    return SerialHostLink(_open_port(url, baud), f"serial {url}")


def open_device_link(url: str, baud: int = DEFAULT_BAUD, accept_timeout_s: float | None = None) -> SerialDeviceLink:
    """The device's end: a pyserial URL or path, `pty` (a new pseudo-terminal) or `listen:[HOST:]PORT` (a TCP server
    that waits at most accept_timeout_s for the host to connect; None: forever)."""
    if url == "pty":
        port, slave_path, slave_fd = open_pty()
        print(f"nxtway device: serial port {slave_path}", flush=True)
        link = SerialDeviceLink(port, f"pty {slave_path}", on_session=lambda: _close_fd(slave_fd))
        return link
    if url.startswith("listen:"):
        host, port_no = _host_port(url[len("listen:"):])
        port = open_tcp_server(host, port_no, announce=lambda h, p: print(f"nxtway device: listening on socket://{h}:{p}", flush=True),
                               accept_timeout_s=accept_timeout_s)
        return SerialDeviceLink(port, f"tcp {host}:{port_no}")
    return SerialDeviceLink(_open_port(url, baud), f"serial {url}")


def _close_fd(fd: int) -> None:
    try:
        os.close(fd)
    except OSError:
        pass


def _host_port(spec: str) -> tuple[str, int]:
    host, _, port = spec.rpartition(":")
    try:
        port_no = int(port)
    except ValueError:
        raise LinkError(f"listen address {spec!r} must be [HOST:]PORT") from None
    if not 0 <= port_no <= 65535:
        raise LinkError(f"listen port {port_no} is outside 0..65535")
    return host or "127.0.0.1", port_no


__all__ = ["FdPort", "SerialDeviceLink", "SerialHostLink", "open_device_link", "open_host_link", "DEFAULT_BAUD"]
