"""The far end of a pty played by a test: raw serial frames written and read, no session rules."""

from __future__ import annotations

import os
import select

from hil import serial_protocol as sp


class RawEnd:
    """The far end of a pty, written and read as raw frames."""

    def __init__(self, fd: int):
        self.fd = fd
        self.decoder = sp.StreamDecoder()

    def send(self, *frames) -> None:
        os.write(self.fd, b"".join(sp.encode(f) for f in frames))

    def frames(self) -> list:
        out = []
        while select.select([self.fd], [], [], 0.05)[0]:
            out += self.decoder.feed(os.read(self.fd, 4096))
        return out
