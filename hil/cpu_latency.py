"""Keep idle CPUs quick to wake during a HIL run: a Linux PM QoS request on /dev/cpu_dma_latency, as cyclictest makes.

An idle CPU that halts takes tens of microseconds to wake, and every frame
over a pty wakes two tasks, often on the other CPU. On the 2-core VM this was
built on, a lockstep round trip over a pty took ~140 us with idle CPUs halting
and ~36 us with the request held (idle CPUs poll instead); a real-time round
trip p99 went from ~550 to ~290 us. The request holds while the file is open
and the kernel drops it when the process ends; it needs root (or the file's
permissions), and without it the run goes on, only slower.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
from types import TracebackType

PM_QOS_CPU_LATENCY = "/dev/cpu_dma_latency"


class CpuLatencyHold:
    """Holds the CPU wake-up latency at `max_us` while the `with` block runs (best effort: see `held` and `why_not`)."""

    def __init__(self, max_us: int = 0, enabled: bool = True):
        self.max_us = max_us
        self.enabled = enabled
        self._fd: int | None = None
        self.why_not = "" if enabled else "not asked for"

    @property
    def held(self) -> bool:
        """True while the request is in force."""
        return self._fd is not None

    def __enter__(self) -> CpuLatencyHold:
        if self.enabled:
            try:
                fd = os.open(PM_QOS_CPU_LATENCY, os.O_WRONLY)
            except OSError as exc:
                self.why_not = f"cannot open {PM_QOS_CPU_LATENCY}: {exc.strerror}"
                return self
            try:
                os.write(fd, struct.pack("=i", self.max_us))
            except OSError as exc:
                os.close(fd)
                self.why_not = f"cannot write {PM_QOS_CPU_LATENCY}: {exc.strerror}"
                return self
            self._fd = fd
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def add_cpu_sleep_argument(parser: argparse.ArgumentParser) -> None:
    """The --allow-cpu-sleep option that `nxtway hil` and `nxtway device` share."""
    parser.add_argument("--allow-cpu-sleep", action="store_true",
                        help=f"let idle CPUs sleep deeply during the run (default: hold their wake-up latency at 0 us "
                             f"through {PM_QOS_CPU_LATENCY}, as cyclictest does; needs root; much faster round trips)")


def warn_if_not_held(hold: CpuLatencyHold, command: str) -> None:
    """One line on stderr when the hold was asked for and could not be had: the run goes on, slower."""
    if hold.enabled and not hold.held:
        print(f"{command}: CPU wake-up latency not held ({hold.why_not}); round trips will be slower "
              f"(--allow-cpu-sleep silences this)", file=sys.stderr)
