"""Real time: tell this tick's device sample from a late one, by where its time stamp says it should arrive.

A sample that came after its tick had given up on it is still queued when the
next tick wakes; taken then, it is answered a period late, and the host stays
one sample behind (answers 3.9 ms after the sample, measured before this
existed). A sample is expected to arrive at its device_time_us plus the least
delay seen; a queued sample expected more than half a period before the tick
is due belongs to an earlier tick. The delay falls at once to any earlier
arrival and creeps up at most REALTIME_FOLLOW_NS a sample, so a burst of
delayed samples cannot shift it and a device clock up to 500 ppm slow is
followed. Time stamps that do not advance with the arrivals (a device that
does not fill device_time_us) switch the check off rather than drop samples.
"""

from __future__ import annotations

from core.timebase import TICK_NS
from hil.link import REALTIME_FOLLOW_NS

DEVICE_CLOCK_MODULO = 2**32  # device_time_us is a free-running uint32 microsecond clock
LATE_AFTER_NS = TICK_NS // 2  # halfway between this tick's sample and the previous tick's
UNTRUSTED_AFTER_SAMPLES = 8  # this many samples in a row arriving a period or more after their stamp: stamps are not time


def clock_diff_us(new_us: int, old_us: int) -> int:
    """new - old on the wrapping 32-bit device clock, in -2**31 .. 2**31-1 us."""
    half = DEVICE_CLOCK_MODULO // 2
    return (new_us - old_us + half) % DEVICE_CLOCK_MODULO - half


class SampleClock:
    """Maps device time stamps to expected arrival times on the host clock (nanoseconds)."""

    def __init__(self, arrival_ns: int, device_time_us: int):
        """Start from one sample seen arriving at `arrival_ns`."""
        self._ref_us = device_time_us
        self._ref_arrival_ns = arrival_ns
        self._far_late_run = 0
        self.trusted = True

    def expected_arrival_ns(self, device_time_us: int) -> int:
        """When a sample stamped `device_time_us` arrives, if it is delayed no more than the least seen."""
        return self._ref_arrival_ns + clock_diff_us(device_time_us, self._ref_us) * 1000

    def observe(self, arrival_ns: int, device_time_us: int) -> None:
        """A sample seen arriving at `arrival_ns`: earlier than expected lowers the delay at once, later creeps it up."""
        expected_ns = self.expected_arrival_ns(device_time_us)
        excess_ns = arrival_ns - expected_ns
        self._far_late_run = self._far_late_run + 1 if excess_ns >= TICK_NS else 0
        if self._far_late_run >= UNTRUSTED_AFTER_SAMPLES:
            self.trusted = False
        self._ref_arrival_ns = expected_ns + min(excess_ns, REALTIME_FOLLOW_NS)
        self._ref_us = device_time_us

    def bound(self, arrived_by_ns: int, device_time_us: int) -> None:
        """A sample found queued at `arrived_by_ns` arrived no later than that: it can only lower the delay."""
        if arrived_by_ns < self.expected_arrival_ns(device_time_us):
            self._ref_arrival_ns = arrived_by_ns
            self._ref_us = device_time_us

    def is_late(self, due_ns: int, device_time_us: int) -> bool:
        """True when the sample belongs to an earlier tick than the one due at `due_ns` (never once stamps proved untrue)."""
        return self.trusted and self.expected_arrival_ns(device_time_us) < due_ns - LATE_AFTER_NS
