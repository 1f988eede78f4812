"""pyserial URL handlers for ports on a file descriptor: `fd://N`, `pty://` and `listen://HOST:PORT`.

pyserial opens device paths and client URLs only. The device side also needs
an inherited descriptor (a pty master handed to a child process: `fd://N`),
a pseudo-terminal of its own whose slave path it announces (`pty://`), and a
TCP server that takes one connection (`listen://HOST:PORT`, port 0 picks one).
All three are one pyserial posix port on a descriptor, so python-can's slcan
and serial interfaces and the serial links use them like any tty. Importing
this module registers the handlers.
"""

from __future__ import annotations

import os
import socket
import sys
import tty
import types
from collections.abc import Callable

import serial
from serial.serialposix import Serial as _PosixSerial


class FdSerial(_PosixSerial):
    """A pyserial port on a duplicate of descriptor N (`fd://N`); closing it leaves N open."""

    announce: Callable[[str], None] | None = None  # told where the port can be reached, before open() waits
    accept_timeout_s: float | None = None  # listen://: how long open() waits for the connection (None: forever)
    _tty = False

    @property
    def label(self) -> str:
        """What the port is, for messages."""
        return f"serial {self.portstr}"

    def session_opened(self) -> None:
        """The peer has opened its end and a session is up (the pty drops the slave it held until then)."""

    def _take_fd(self) -> int:
        try:
            return os.dup(int(str(self.portstr).split("://", 1)[1]))
        except (ValueError, IndexError, OSError) as exc:
            raise serial.SerialException(f"{self.portstr!r} is not an open file descriptor (fd://N): {exc}") from None

    def open(self) -> None:
        """Take the descriptor and, if it is a tty, configure it as pyserial would."""
        if self.is_open:
            raise serial.SerialException("port already open")
        self.fd = self._take_fd()
        self._tty = os.isatty(self.fd)
        os.set_blocking(self.fd, False)
        try:
            self._reconfigure_port(force_update=True)
            self.pipe_abort_read_r, self.pipe_abort_read_w = os.pipe()
            self.pipe_abort_write_r, self.pipe_abort_write_w = os.pipe()
            os.set_blocking(self.pipe_abort_read_r, False)
            os.set_blocking(self.pipe_abort_write_r, False)
        except BaseException:
            os.close(self.fd)
            self.fd = None
            raise
        self.is_open = True
        self.reset_input_buffer()

    def _reconfigure_port(self, force_update: bool = False) -> None:
        if self._tty:
            super()._reconfigure_port(force_update)

    def _reset_input_buffer(self) -> None:
        if self._tty:
            super()._reset_input_buffer()

    def flush(self) -> None:
        """Wait until everything written has gone (a socket sends at once)."""
        if self._tty:
            super().flush()


class PtySerial(FdSerial):
    """`pty://`: the master of a new pseudo-terminal; its slave path is announced for the host to open."""

    slave_path = ""
    _slave = -1

    @property
    def label(self) -> str:
        """What the port is, for messages."""
        return f"pty {self.slave_path}"

    def _take_fd(self) -> int:
        master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo or line editing before the host's pyserial opens (and configures) it
        tty.setraw(master)
        self.slave_path = os.ttyname(self._slave)
        if self.announce is not None:
            self.announce(f"serial port {self.slave_path}")
        return master

    def session_opened(self) -> None:
        """Close the slave held so far: until the host opened it, the master would read EIO."""
        if self._slave >= 0:
            try:
                os.close(self._slave)
            except OSError:
                pass
            self._slave = -1

    def close(self) -> None:
        """Close the master (and the slave, if still held)."""
        self.session_opened()
        super().close()


class ListenSerial(FdSerial):
    """`listen://HOST:PORT`: listen on TCP (HOST empty: 127.0.0.1), announce the address, take one connection."""

    _where = ""

    @property
    def label(self) -> str:
        """What the port is, for messages."""
        return f"tcp {self._where}"

    def _take_fd(self) -> int:
        host, port = parse_host_port(str(self.portstr).split("://", 1)[1])
        self._where = f"{host}:{port}"
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            server.bind((host, port))
            server.listen(1)
        except OSError as exc:
            server.close()
            raise serial.SerialException(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        bound_host, bound_port = server.getsockname()[:2]
        try:
            if self.announce is not None:
                self.announce(f"listening on socket://{bound_host}:{bound_port}")
            server.settimeout(self.accept_timeout_s)
            conn, _ = server.accept()
        except TimeoutError:
            raise serial.SerialException(f"no host connected to {bound_host}:{bound_port} "
                                         f"within {self.accept_timeout_s:g} s") from None
        finally:
            server.close()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return conn.detach()


def parse_host_port(spec: str) -> tuple[str, int]:
    """`[HOST:]PORT` as (host, port), host 127.0.0.1 unless given; ValueError if it is not one."""
    host, _, port = spec.rpartition(":")
    try:
        port_no = int(port)
    except ValueError:
        raise ValueError(f"listen address {spec!r} must be [HOST:]PORT") from None
    if not 0 <= port_no <= 65535:
        raise ValueError(f"listen port {port_no} is outside 0..65535")
    return host or "127.0.0.1", port_no


def _register(scheme: str, cls: type[FdSerial]) -> None:
    """pyserial imports `<package>.protocol_<scheme>` from each handler package: stand one in for it."""
    handler = types.ModuleType(f"{__name__}.protocol_{scheme}")
    handler.serial_class_for_url = lambda url: (url, cls)
    sys.modules[handler.__name__] = handler


for _scheme, _cls in (("fd", FdSerial), ("pty", PtySerial), ("listen", ListenSerial)):
    _register(_scheme, _cls)
if __name__ not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(__name__)
