"""The flat-memory latency histogram: percentiles against exact ones, bins, overflow."""

from __future__ import annotations

import numpy as np
import pytest

from hil.timing_stats import LatencyStats

pytestmark = pytest.mark.e2e


def test_percentiles_match_the_exact_ones_within_the_bin_width():
    rng = np.random.Generator(np.random.PCG64(4))
    values_ns = rng.exponential(80_000, 20_000).astype(np.int64)
    st = LatencyStats()
    for v in values_ns:
        st.add_ns(int(v))
    for p in (50, 99):
        exact_us = float(np.percentile(values_ns, p, method="inverted_cdf")) / 1000
        width = 1 if exact_us < 1000 else 10
        assert exact_us <= st.percentile_us(p) <= exact_us + width, p
    assert st.max_us == values_ns.max() / 1000 and st.count == 20_000


def test_empty_negative_and_overflow_samples():
    st = LatencyStats()
    assert st.summary("x") == {"x_p50_us": None, "x_p99_us": None, "x_max_us": None, "x_count": 0}
    st.add_ns(-5_000)
    assert st.percentile_us(50) == 0.0  # a negative sample counts as 0, capped by the maximum
    for _ in range(10):
        st.add_ns(250_000_000)  # 250 ms: beyond the last bin
    assert st.percentile_us(99) == 250_000.0 and st.summary("x")["x_max_us"] == 250_000.0
    assert len(st._hist) == 2801  # fixed, whatever the run length
