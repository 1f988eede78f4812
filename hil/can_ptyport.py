"""A pyserial URL handler `fd://N` for a serial line that is already open as file descriptor N.

The master end of a pseudo-terminal pair (os.openpty) has no path to open,
so a process that inherits it (the device emulator in the two-process test)
hands python-can's slcan or serial interface the channel `fd://N`. Importing
this module registers the handler with pyserial.
"""

from __future__ import annotations

import os
import sys

import serial
from serial.serialposix import Serial as _PosixSerial

SCHEME = "fd"


class FdSerial(_PosixSerial):
    """A pyserial port on a duplicate of an inherited descriptor; closing it leaves the original open."""

    def open(self) -> None:
        """Take over a dup of the descriptor named by the port `fd://N` and configure it like a tty."""
        if self.is_open:
            raise serial.SerialException("port already open")
        try:
            fd_number = int(str(self.portstr).split("://", 1)[1])
            self.fd = os.dup(fd_number)
        except (ValueError, IndexError, OSError) as exc:
            raise serial.SerialException(f"{self.portstr!r} is not an open file descriptor (fd://N): {exc}") from None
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


def serial_class_for_url(url: str) -> tuple[str, type]:
    """pyserial's handler hook: the URL unchanged and the class that opens it."""
    return url, FdSerial


# pyserial imports `<package>.protocol_<scheme>`; this module stands in for that name.
sys.modules[f"{__name__}.protocol_{SCHEME}"] = sys.modules[__name__]
__path__: list[str] = []  # lets the import system treat this module as the handler package
if __name__ not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(__name__)
