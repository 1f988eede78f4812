"""Flat-memory latency statistics (p50/p99/max) for jitter and round trips, in microseconds.

A fixed histogram (1 us bins below 1 ms, 10 us bins below 10 ms, 100 us bins
below 100 ms, then one overflow bin) and the exact maximum, so a run of any
length uses the same memory and adding a sample costs well under a microsecond.
"""

from __future__ import annotations

from itertools import accumulate

_FINE, _MID, _COARSE = 1000, 900, 900  # bins of 1 us, 10 us, 100 us
_OVERFLOW = _FINE + _MID + _COARSE


def _bin(us: int) -> int:
    if us < 1000:
        return us
    if us < 10_000:
        return _FINE + (us - 1000) // 10
    if us < 100_000:
        return _FINE + _MID + (us - 10_000) // 100
    return _OVERFLOW


def _upper_us(index: int) -> float:
    """The upper bound of a bin, in us."""
    if index < _FINE:
        return float(index + 1)
    if index < _FINE + _MID:
        return 1000.0 + (index - _FINE + 1) * 10
    return 10_000.0 + (index - _FINE - _MID + 1) * 100


class LatencyStats:
    """Counts samples in a fixed histogram; percentiles are read back as bin upper bounds (capped at the maximum)."""

    def __init__(self) -> None:
        self._hist = [0] * (_OVERFLOW + 1)
        self.count = 0
        self.max_us = 0.0

    def add_ns(self, value_ns: int) -> None:
        """Add one sample (negative values count as 0)."""
        us = value_ns // 1000 if value_ns > 0 else 0
        self._hist[us if us < 1000 else _bin(us)] += 1
        self.count += 1
        if value_ns > self.max_us * 1000:
            self.max_us = value_ns / 1000

    def percentile_us(self, p: float) -> float | None:
        """The bin bound under which at least p percent of the samples fall (None if empty)."""
        if not self.count:
            return None
        rank = max(1, -(-self.count * p // 100))
        for index, total in enumerate(accumulate(self._hist)):
            if total >= rank:
                return min(_upper_us(index), round(self.max_us, 1)) if index < _OVERFLOW else round(self.max_us, 1)
        return round(self.max_us, 1)

    def summary(self, prefix: str) -> dict[str, float | int | None]:
        """{prefix}_p50_us, _p99_us, _max_us and _count, for the statistics report."""
        return {
            f"{prefix}_p50_us": self.percentile_us(50),
            f"{prefix}_p99_us": self.percentile_us(99),
            f"{prefix}_max_us": round(self.max_us, 1) if self.count else None,
            f"{prefix}_count": self.count,
        }
