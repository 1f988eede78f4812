"""Real time: tell this tick's device sample from a late one, by where its time stamp says it should arrive.

A sample that came after its tick had given up on it is still queued when the
next tick wakes; taken then, it is answered a period late, and the host stays
one sample behind (answers 3.9 ms after the sample, measured before this
existed). Each sample's arrival on the host clock is expected at its
device_time_us plus the smallest delay seen so far; a queued sample expected
more than half a period before the tick is due belongs to an earlier tick.
Only samples seen arriving (not found queued) teach the delay, so a burst of
delayed samples cannot shift it.
"""

from __future__ import annotations

from hil.link import PERIOD_US

DEVICE_CLOCK_MODULO = 2**32  # device_time_us is a free-running uint32 microsecond clock
LATE_AFTER_NS = PERIOD_US // 2 * 1000
DELAY_CREEP_NS = 1_000  # the delay estimate rises at most this much per sample: follows a device clock up to 250 ppm slow


def clock_diff_us(new_us: int, old_us: int) -> int:
    """new - old on the wrapping 32-bit device clock, in -2**31 .. 2**31-1 us."""
    half = DEVICE_CLOCK_MODULO // 2
    return (new_us - old_us + half) % DEVICE_CLOCK_MODULO - half


class SampleClock:
    """Maps device time stamps to expected arrival times on the host clock (nanoseconds)."""

    def __init__(self, arrival_ns: int, device_time_us: int):
        self._ref_us = device_time_us
        self._ref_arrival_ns = arrival_ns

    def expected_arrival_ns(self, device_time_us: int) -> int:
        """When a sample stamped `device_time_us` arrives, if it is delayed no more than the least seen."""
        return self._ref_arrival_ns + clock_diff_us(device_time_us, self._ref_us) * 1000

    def observe(self, arrival_ns: int, device_time_us: int) -> None:
        """A sample seen arriving at `arrival_ns`: an earlier arrival than expected lowers the delay at once, a later one creeps it up."""
        expected_ns = self.expected_arrival_ns(device_time_us)
        excess_ns = arrival_ns - expected_ns
        self._ref_arrival_ns = expected_ns + min(excess_ns, DELAY_CREEP_NS)
        self._ref_us = device_time_us

    def is_late(self, due_ns: int, device_time_us: int) -> bool:
        """True when the sample belongs to an earlier tick than the one due at `due_ns`."""
        return self.expected_arrival_ns(device_time_us) < due_ns - LATE_AFTER_NS
