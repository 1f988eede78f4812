"""Inputs that are not regular files (a FIFO, a directory, a device) get one clear line, never a wait forever (issue 12)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

NXTWAY = [sys.executable, "-m", "nxtway.cli"]


@pytest.fixture
def inputs(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    folder = tmp_path / "folder"
    folder.mkdir()
    return {"a FIFO": fifo, "a directory": folder, "a character device": "/dev/null"}


@pytest.mark.parametrize("kind", ["a FIFO", "a directory", "a character device"])
@pytest.mark.parametrize("command, what", [
    (["sil", "{}"], "a scenario"),
    (["hil", "--serial", "loop://", "--scenario", "{}"], "a scenario"),
    (["device", "--serial", "loop://", "--scenario", "{}"], "a scenario"),
    (["gains", "--params", "{}"], "a TOML file"),
    (["info", "{}"], "a log"),
    (["replay", "{}"], "a log"),
    (["plot", "{}"], "a log"),
])
def test_a_non_regular_input_is_refused_at_once(inputs, kind, command, what):
    path = str(inputs[kind])
    argv = [a.format(path) for a in command]
    res = subprocess.run([*NXTWAY, *argv], capture_output=True, text=True, timeout=30)  # a FIFO opened for reading would block here
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert f"{path}: {what} must be a regular file, this is {kind}" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
