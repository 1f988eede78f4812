"""hil_testing.harness's bounded waits: a child that hangs fails the test instead of hanging the suite."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil_testing.harness import readline_within

pytestmark = pytest.mark.e2e


def test_a_silent_child_fails_the_wait_and_is_killed():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        with pytest.raises(AssertionError, match="no line from the child"):
            readline_within(proc, proc.stdout, 0.5)
        assert proc.wait(10) != 0
    finally:
        proc.kill()
        proc.wait()


def test_a_line_is_returned_as_read():
    proc = subprocess.Popen([sys.executable, "-c", "print('ready', flush=True)"], stdout=subprocess.PIPE, text=True)
    assert readline_within(proc, proc.stdout) == "ready\n"
    proc.wait(10)
