"""Flat-memory latency statistics (p50/p99/max) for jitter and round trips, in microseconds.

A fixed histogram of 1 us bins up to 100 ms (plus an overflow bin and the
exact maximum), so a run of any length uses the same memory.
"""

from __future__ import annotations

import numpy as np

_BINS_US = 100_000


class LatencyStats:
    """Counts samples in 1 us bins; percentiles are read back to 1 us resolution."""

    def __init__(self) -> None:
        self._hist = np.zeros(_BINS_US + 1, dtype=np.int64)
        self.count = 0
        self.max_us = 0.0

    def add_ns(self, value_ns: int) -> None:
        """Add one sample (negative values count as 0)."""
        us = value_ns / 1000.0 if value_ns > 0 else 0.0
        self._hist[min(int(us), _BINS_US)] += 1
        self.count += 1
        if us > self.max_us:
            self.max_us = us

    def percentile_us(self, p: float) -> float | None:
        """The smallest bin bound under which at least p percent of the samples fall (None if empty)."""
        if not self.count:
            return None
        rank = max(1, int(np.ceil(self.count * p / 100.0)))
        idx = int(np.searchsorted(np.cumsum(self._hist), rank))
        return float(min(idx + 1, self.max_us if idx >= _BINS_US else idx + 1))

    def summary(self, prefix: str) -> dict[str, float | int | None]:
        """{prefix}_p50_us, _p99_us, _max_us and _count, for the statistics report."""
        return {
            f"{prefix}_p50_us": self.percentile_us(50),
            f"{prefix}_p99_us": self.percentile_us(99),
            f"{prefix}_max_us": round(self.max_us, 1) if self.count else None,
            f"{prefix}_count": self.count,
        }
