"""A drift-free periodic scheduler: absolute deadlines, sleep until shortly before, then spin.

Sleeping alone wakes tens of microseconds late; the last `spin_ns` before
each deadline are busy-waited, so the wake-up error stays in microseconds.
Deadlines are t0 + k * period, never 'now + period', so errors do not add up.
"""

from __future__ import annotations

import time

from hil.timing_stats import LatencyStats

DEFAULT_SPIN_NS = 200_000


class Pacer:
    """Wakes at t0 + k * period_ns (time.perf_counter_ns clock) and measures how late each wake-up was."""

    def __init__(self, period_ns: int, spin_ns: int = DEFAULT_SPIN_NS):
        self.period_ns = period_ns
        self.spin_ns = spin_ns
        self.jitter = LatencyStats()
        self._next_ns: int | None = None
        self.k = 0

    def start(self, first_deadline_ns: int) -> None:
        """Set the first deadline (k = 0)."""
        self._next_ns = first_deadline_ns
        self.k = 0

    @property
    def deadline_ns(self) -> int:
        """The deadline the next wait() waits for."""
        return self._next_ns

    def wait(self) -> int:
        """Sleep/spin until the next deadline, record the lateness, advance; returns the deadline just met."""
        deadline = self._next_ns
        now = time.perf_counter_ns()
        sleep_ns = deadline - now - self.spin_ns
        if sleep_ns > 0:
            time.sleep(sleep_ns / 1e9)
        while (now := time.perf_counter_ns()) < deadline:
            pass
        self.jitter.add_ns(now - deadline)
        self._next_ns = deadline + self.period_ns
        self.k += 1
        return deadline
