"""The suite's Hypothesis profile (tests/conftest.py) is in force: fixed examples, no timing health check."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings


@pytest.mark.skipif(os.environ.get("NXTWAY_HYPOTHESIS_PROFILE", "ci") != "ci", reason="another profile was asked for")
def test_property_tests_draw_fixed_examples_and_ignore_the_machines_speed():
    current = settings()
    assert current.derandomize and current.database is None and current.deadline is None
    assert HealthCheck.too_slow in current.suppress_health_check
