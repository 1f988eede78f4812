"""A pyserial port as the serial links use it: read what has arrived within a timeout, write all, flush, close.

This is the one place that knows pyserial's insides: where a port sits on a
file descriptor (a tty, a pty, an fd:// / pty:// / listen:// port, the socket
of socket://) it is read and written with one select and one os.read/os.write,
far fewer system calls than pyserial's own path; other ports go through
pyserial. Every failure is a LinkError naming the port.
"""

from __future__ import annotations

import fcntl
import os
import select
import socket
import struct
import termios
import time

import serial
from serial import serialposix
from serial.urlhandler import protocol_socket

import hil.fd_port  # noqa: F401 - registers the fd://, pty:// and listen:// URL handlers
from hil.link import LinkError

DEFAULT_BAUD = 460800
READ_CHUNK_BYTES = 4096
FLUSH_POLL_S = 0.001


def open_serial(url: str, baud: int = DEFAULT_BAUD, do_not_open: bool = False) -> serial.SerialBase:
    """The pyserial port for a device path or URL; LinkError with pyserial's reason if it cannot be opened."""
    try:
        return serial.serial_for_url(url, baudrate=baud, timeout=0, write_timeout=2.0, do_not_open=do_not_open)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LinkError(f"cannot open serial port {url!r}: {exc}") from None


def start(port: serial.SerialBase, url: str) -> serial.SerialBase:
    """Open a port made with do_not_open; LinkError with the reason if it cannot be."""
    try:
        port.open()
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LinkError(f"cannot open serial port {url!r}: {exc}") from None
    return port


def _descriptor(port: serial.SerialBase) -> int | None:
    """The descriptor to select/read/write directly, or None where only pyserial's own calls are safe.

    pyserial's socket:// port reports in_waiting as 0 or 1 (not a byte count), so
    going through it reads a frame a byte or two per call; its socket (the private
    `_socket`: pyserial offers no public handle) is used directly instead, with
    Nagle off as on the device's accepted socket.
    """
    if isinstance(port, protocol_socket.Serial) and port._socket is not None:
        port._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return port._socket.fileno()
    fd = getattr(port, "fd", None)
    return fd if isinstance(fd, int) and fd >= 0 and isinstance(port, serialposix.Serial) else None


def _output_queued(fd: int) -> int:
    """Bytes written to `fd` that have not left yet (a tty's output queue, a socket's unsent data); 0 if unknown."""
    try:
        return struct.unpack("i", fcntl.ioctl(fd, termios.TIOCOUTQ, b"\0\0\0\0"))[0]
    except OSError:
        return 0


class BytePort:
    """Bytes in and out of one pyserial port, with LinkError for a port that went away.

    Writes never block (docs/protocol.md, 'Link full'): on a descriptor a
    frame is written at once, or, if the link is full, dropped whole and
    reported so; a frame the kernel took only part of keeps its tail in a
    backlog (at most one frame) that goes out before anything else, so the
    receiver never sees a frame cut short. Every write, read and flush first
    pushes the backlog on.
    """

    def __init__(self, port: serial.SerialBase, name: str):
        self.serial = port
        self.name = name
        self._fd = _descriptor(port)
        self._backlog = b""

    @property
    def nonblocking(self) -> bool:
        """Whether writes go to a descriptor (never wait); else through pyserial's own write."""
        return self._fd is not None

    def write(self, data: bytes) -> bool:
        """Send all of `data` now or later (a partial write's tail), or none of it: False when the link is full."""
        try:
            if self._fd is None:
                self.serial.write(data)
                return True
            if self._backlog and not self._push():
                return False
            try:
                written = os.write(self._fd, data)
            except BlockingIOError:
                return False
            self._backlog = data[written:]
            return True
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"{self.name}: write failed, the other end closed the port or vanished ({exc})") from None

    def _push(self) -> bool:
        """Write what is left of a partly written frame; True when nothing is left. OSError if the port is gone."""
        try:
            written = os.write(self._fd, self._backlog)
        except BlockingIOError:
            return False
        self._backlog = self._backlog[written:]
        return not self._backlog

    def push_backlog(self) -> None:
        """Write on what is left of a partly written frame, if there is room; LinkError if the port is gone."""
        if self._backlog:
            try:
                self._push()
            except OSError as exc:
                raise LinkError(f"{self.name}: write failed, the other end closed the port or vanished ({exc})") from None

    def read(self, timeout_s: float) -> bytes:
        """What has arrived, waiting up to `timeout_s` for the first byte; b"" if nothing came."""
        if self._fd is not None:
            self.push_backlog()
            return self._read_fd(timeout_s)
        port = self.serial
        try:
            waiting = port.in_waiting
            if waiting or timeout_s <= 0:
                return port.read(waiting) if waiting else b""
            port._timeout = timeout_s  # the private field: the public setter reconfigures termios on every read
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

    def flush(self, timeout_s: float) -> None:
        """Wait at most `timeout_s` until what was written has left; a peer that closed or froze is no error here.

        On a descriptor this polls the kernel's output queue (TIOCOUTQ) rather
        than calling tcdrain, which waits for good when the peer stopped reading.
        """
        if self._fd is None:
            try:
                self.serial.flush()
            except (serial.SerialException, OSError, termios.error):
                pass
            return
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                self._push()
                if not self._backlog and _output_queued(self._fd) == 0:
                    return
                if time.monotonic() >= deadline:
                    return
                time.sleep(FLUSH_POLL_S)
        except OSError:
            pass

    def close(self) -> None:
        """Close the port; safe to call twice."""
        try:
            self.serial.close()
        except (serial.SerialException, OSError):
            pass
