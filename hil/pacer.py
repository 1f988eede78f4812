"""A drift-free periodic scheduler: absolute deadlines, sleep until shortly before, then spin.

Sleeping alone wakes tens of microseconds late; the last `spin_ns` before
each deadline are busy-waited, so the wake-up error stays in microseconds.
Deadlines are t0 + k * period, never 'now + period', so errors do not add up.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time

from hil.timing_stats import LatencyStats

DEFAULT_SPIN_NS = 500_000  # covers the p99 oversleep of a loaded VM (about 200-300 us measured here)
_PR_SET_TIMERSLACK = 29


def reduce_timer_slack() -> bool:
    """Ask Linux for 1 ns timer slack (default 50 us), so sleeps end closer to their target; best effort."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def set_realtime_priority(priority: int) -> None:
    """Run this process under SCHED_FIFO at `priority` (1..99), as real-time HIL hosts do; ConfigError if not allowed."""
    from core.errors import ConfigError

    if not hasattr(os, "sched_setscheduler"):
        raise ConfigError("--rt-priority: this platform has no SCHED_FIFO")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise ConfigError(f"--rt-priority must be in {lo}..{hi}, got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ConfigError("--rt-priority: not permitted (needs root or CAP_SYS_NICE)") from None


class Pacer:
    """Wakes at t0 + k * period_ns (time.perf_counter_ns clock) and measures how late each wake-up was."""

    def __init__(self, period_ns: int, spin_ns: int = DEFAULT_SPIN_NS):
        reduce_timer_slack()
        self.period_ns = period_ns
        self.spin_ns = spin_ns
        self.jitter = LatencyStats()
        self._next_ns: int | None = None
        self.k = 0
        self.skipped_periods = 0

    def start(self, first_deadline_ns: int) -> None:
        """Set the first deadline (k = 0)."""
        self._next_ns = first_deadline_ns
        self.k = 0

    @property
    def deadline_ns(self) -> int:
        """The deadline the next wait() waits for."""
        return self._next_ns

    def shift(self, delta_ns: int) -> None:
        """Move every future deadline by delta_ns (phase tracking of another clock); the period is unchanged."""
        self._next_ns += delta_ns

    def wait(self) -> int:
        """Sleep/spin until the next deadline, record the lateness, advance; returns the deadline just met.

        Woken a whole period late or more (the machine stalled), the periods
        already over are skipped, not run back to back, and counted in
        skipped_periods; the deadline returned is the latest one passed.
        """
        deadline = self._next_ns
        now = time.perf_counter_ns()
        sleep_ns = deadline - now - self.spin_ns
        if sleep_ns > 0:
            time.sleep(sleep_ns / 1e9)
        while (now := time.perf_counter_ns()) < deadline:
            pass
        late_ns = now - deadline
        self.jitter.add_ns(late_ns)
        missed = late_ns // self.period_ns
        self.skipped_periods += missed
        deadline += missed * self.period_ns
        self._next_ns = deadline + self.period_ns
        self.k += 1 + missed
        return deadline
