"""The far end of a pty played by a test: raw serial frames written and read, no session rules.

Two ways to read, for the two things a test means:
- expect(): wait for something to arrive (a number of frames, or the first frame
  that matches), bounded by a generous timeout, returning as soon as it has;
- frames(): whatever comes until the line has been quiet for `quiet_s` -- only
  to assert that nothing (more) arrives, never as "everything has arrived",
  since a stalled writer or pty worker can be later than any short window.
Frames read past what expect() asked for are kept, in order, for the next read.
"""

from __future__ import annotations

import contextlib
import os
import select
import time
import tty
from collections.abc import Callable, Iterator

from hil import serial_protocol as sp

EXPECT_TIMEOUT_S = 5.0


@contextlib.contextmanager
def raw_pty_pair() -> Iterator[tuple[int, int]]:
    """A new pty's (master, slave) fds, both in raw mode; whichever the test has not closed is closed afterwards."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    try:
        yield master, slave
    finally:
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass


def _any(frame: sp.Frame) -> bool:
    return True


class RawEnd:
    """The far end of a pty, written and read as raw frames."""

    def __init__(self, fd: int):
        self.fd = fd
        self.decoder = sp.StreamDecoder()
        self._pending: list[sp.Frame] = []  # read, not yet handed out

    def send(self, *frames) -> None:
        os.write(self.fd, b"".join(sp.encode(f) for f in frames))

    def read(self, timeout_s: float) -> list:
        """The frames kept from an earlier read, else those completed by the bytes there are now or, if none,
        by the first bytes to come within `timeout_s` (possibly none: a frame's first part only)."""
        if self._pending:
            out, self._pending = self._pending, []
            return out
        if select.select([self.fd], [], [], max(timeout_s, 0.0))[0]:
            return self.decoder.feed(os.read(self.fd, 4096))
        return []

    def expect(self, n: int = 1, match: Callable[[sp.Frame], bool] = _any, timeout_s: float = EXPECT_TIMEOUT_S) -> list:
        """Read until `n` frames that `match` have arrived; every frame read up to the n-th match, in order.

        AssertionError, saying what did come, if they have not all arrived within `timeout_s`.
        """
        got: list[sp.Frame] = []
        matched = 0
        deadline = time.monotonic() + timeout_s
        while matched < n:
            left = deadline - time.monotonic()
            if left <= 0:
                self._pending = got + self._pending
                raise AssertionError(f"{matched} of {n} expected frames within {timeout_s:g} s; came: {got}")
            frames = self.read(left)
            for i, f in enumerate(frames):
                got.append(f)
                matched += bool(match(f))
                if matched == n:
                    self._pending = frames[i + 1:] + self._pending
                    break
        return got

    def frames(self, quiet_s: float = 0.05) -> list:
        """Everything that comes until the line has been quiet for `quiet_s`: for asserting that nothing (more) arrives."""
        out, self._pending = self._pending, []
        while select.select([self.fd], [], [], quiet_s)[0]:
            out += self.decoder.feed(os.read(self.fd, 4096))
        return out
