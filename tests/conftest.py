"""The test suite's Hypothesis profile: the same examples on every run, and no health check that depends on the machine's speed.

Property tests draw their examples from a fixed seed (derandomize), so a run
on CI gives the same verdict as the same run here, and a failure reproduces.
NXTWAY_HYPOTHESIS_PROFILE=explore draws new examples each run instead, for
looking further than CI does (a failure prints the blob that reproduces it).
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

_TIMING = [HealthCheck.too_slow]  # how long example generation takes is the shared machine's load, not the code's
settings.register_profile("ci", derandomize=True, database=None, deadline=None, suppress_health_check=_TIMING, print_blob=True)
settings.register_profile("explore", deadline=None, suppress_health_check=_TIMING, print_blob=True)
settings.load_profile(os.environ.get("NXTWAY_HYPOTHESIS_PROFILE", "ci"))
