"""Pacing a run at a multiple of real time, to watch it live: each tick's log time held against the wall clock."""

from __future__ import annotations

import time

from core import interrupts
from core.errors import ConfigError
from core.records import TickRecord

MAX_LAG_NS = 500_000_000  # further behind than this (a stalled machine), the pace starts again from now instead of racing to catch up
_SLICE_S = 0.05  # a long wait (a gap in a replayed log) is slept in slices, so Ctrl-C still ends the run at once


MIN_SPEED, MAX_SPEED = 1e-3, 1e6  # a 20 s run in 5.6 hours at the slowest; faster than 'max' means nothing


def parse_speed(text: str) -> float | None:
    """'max' -> None (as fast as it runs), else a positive factor on real time ('1', '0.5', '10')."""
    if text.strip().lower() == "max":
        return None
    try:
        speed = float(text)
    except ValueError:
        speed = float("nan")
    if not MIN_SPEED <= speed <= MAX_SPEED:
        raise ConfigError(f"--speed {text!r}: expected a factor on real time from {MIN_SPEED:g} to {MAX_SPEED:g} (1 = real time) or 'max'")
    return speed


class PaceObserver:
    """The run layer's last observer when a run is paced: sleeps until the tick's log time, scaled by 1/speed, has passed on the wall clock."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self.resyncs = 0
        self._log0_ns: int | None = None
        self._wall0_ns = 0

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """Take one tick: wait for its moment."""
        now = time.perf_counter_ns()
        if self._log0_ns is None:
            self._log0_ns, self._wall0_ns = time_ns, now
            return
        due = self._wall0_ns + int((time_ns - self._log0_ns) / self.speed)
        if now - due > MAX_LAG_NS:
            self.resyncs += 1
            self._log0_ns, self._wall0_ns = time_ns, now
            return
        pending = interrupts.pending
        while (wait_ns := due - time.perf_counter_ns()) > 0 and pending() is None:
            time.sleep(min(wait_ns / 1e9, _SLICE_S))
