"""The test suite's Hypothesis profile (the same examples on every run, no health check that depends on the machine's
speed), and Ctrl-C as the tests of interrupts need it.

Property tests draw their examples from a fixed seed (derandomize), so a run
on CI gives the same verdict as the same run here, and a failure reproduces.
NXTWAY_HYPOTHESIS_PROFILE=explore draws new examples each run instead, for
looking further than CI does (a failure prints the blob that reproduces it).

A shell starts a background job (`pytest &`, `nohup pytest`) with SIGINT
ignored, and every process the tests start would inherit that: nxtway rightly
leaves an ignored SIGINT ignored, so the tests that interrupt a run would see
no KeyboardInterrupt, and one that waits for it would wait out its timeout.
The suite therefore gives SIGINT Python's own handler back; the processes it
starts get the default disposition, as from an interactive shell.
"""

from __future__ import annotations

import os
import signal

from hypothesis import HealthCheck, settings

_TIMING = [HealthCheck.too_slow]  # how long example generation takes is the shared machine's load, not the code's
settings.register_profile("ci", derandomize=True, database=None, deadline=None, suppress_health_check=_TIMING, print_blob=True)
settings.register_profile("explore", deadline=None, suppress_health_check=_TIMING, print_blob=True)
settings.load_profile(os.environ.get("NXTWAY_HYPOTHESIS_PROFILE", "ci"))

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


LANES = ("twins", "e2e", "realtime", "install")  # registered in pyproject.toml with "unit"
# The files that take longest (tests/ on a 2-core machine, pytest --durations=0): started first, so that under
# `-n auto --dist loadfile` no worker is left with a long file at the end while the other waits.
SLOWEST_FIRST = ("test_firmware_c_install", "test_firmware_c", "test_can_hil", "test_live", "test_hil_hangs", "test_sweep_cli",
                 "test_can_link", "test_hil_faults", "test_device_c", "test_input_files", "test_sweep_scheduler", "test_sweep_dask",
                 "test_sweep_vector")


def pytest_collection_modifyitems(config, items) -> None:
    """Every test without a lane marker is a unit test; the slowest files run first."""
    import pytest

    for item in items:
        if not any(item.get_closest_marker(lane) for lane in LANES):
            item.add_marker(pytest.mark.unit)
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.stem, len(rank)))  # stable: each file's own order is kept
