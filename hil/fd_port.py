"""A minimal pyserial-like port over a raw file descriptor: a pty master or an accepted TCP socket.

pyserial opens only paths and client URLs; the device emulator also needs
to own a pseudo-terminal (and print its slave path) or to listen on TCP.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import socket
import termios
import tty
from typing import Callable


class FdPort:
    """read/write/in_waiting/timeout/close on a file descriptor, the subset of pyserial the links use."""

    def __init__(self, fd: int, name: str, keep: object = None):
        self.fd = fd
        self.name = name
        self.timeout: float | None = 0.0
        self._keep = keep  # an object (the socket) that must outlive the fd
        self._buf = bytearray(4)

    @property
    def in_waiting(self) -> int:
        """Bytes ready to read without blocking."""
        fcntl.ioctl(self.fd, termios.FIONREAD, self._buf)
        return int.from_bytes(self._buf, "little")

    def read(self, size: int = 1) -> bytes:
        """Up to `size` bytes, waiting at most `timeout` seconds for the first one."""
        if size <= 0:
            return b""
        ready, _, _ = select.select([self.fd], [], [], self.timeout)
        if not ready:
            return b""
        try:
            data = os.read(self.fd, size)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EINTR):
                return b""
            raise OSError(exc.errno, f"{self.name}: the other end closed ({exc.strerror})") from None
        if not data:
            raise OSError(errno.EPIPE, f"{self.name}: the other end closed the connection")
        return data

    def write(self, data: bytes) -> int:
        """Write all of `data` (blocking)."""
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        return len(data)

    def flush(self) -> None:
        """Writes are unbuffered; nothing to do."""

    def close(self) -> None:
        """Close the descriptor; safe to call twice."""
        if self.fd >= 0:
            try:
                os.close(self.fd) if self._keep is None else self._keep.close()
            finally:
                self.fd = -1


def open_pty() -> tuple[FdPort, str, int]:
    """A new pseudo-terminal: (port on its master, the slave's path, a raw slave fd to close once the host opened it)."""
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo or line editing before the host's pyserial opens (and configures) it
    tty.setraw(master)
    return FdPort(master, f"pty {os.ttyname(slave)}"), os.ttyname(slave), slave


def open_tcp_server(host: str, port: int, announce: Callable[[str, int], None] | None = None,
                    accept_timeout_s: float | None = None) -> FdPort:
    """Listen on host:port (127.0.0.1 unless asked otherwise), accept one connection (waiting at most
    accept_timeout_s, None: forever), return it as a port."""
    from hil.link import LinkError

    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        server.bind((host, port))
    except OSError as exc:
        server.close()
        raise LinkError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    server.listen(1)
    bound_host, bound_port = server.getsockname()[:2]
    if announce is not None:
        announce(bound_host, bound_port)
    server.settimeout(accept_timeout_s)
    try:
        conn, _ = server.accept()
    except TimeoutError:
        raise LinkError(f"no host connected to {bound_host}:{bound_port} within {accept_timeout_s:g} s") from None
    finally:
        server.close()
    conn.setblocking(True)
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return FdPort(conn.fileno(), f"tcp {host}:{port}", keep=conn)
