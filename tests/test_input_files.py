"""Inputs that are not regular files (a FIFO, a directory, a device) get one clear line, never a wait forever (issue 12)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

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


@pytest.fixture(scope="module")
def sil_log(tmp_path_factory):
    from sim.scenario import default_scenario
    from sim.sil import run_scenario

    path = tmp_path_factory.mktemp("sil") / "run.mcap"
    run_scenario(default_scenario().with_run_overrides(duration_s=2.0), path)
    return path


@pytest.mark.parametrize("alias", ["hard link", "symlink", "same path"])
@pytest.mark.parametrize("command, option, what", [
    (["replay", "{log}", "--out", "{out}"], "--out", "the log being replayed"),
    (["plot", "{log}", "-o", "{out}"], "-o", "the log being plotted"),
])
def test_an_output_that_is_the_input_by_identity_is_refused_and_the_input_survives(sil_log, tmp_path, alias, command, option, what):
    """`--out other.mcap` where other.mcap is a hard link to the input: refused before anything is written (the check was by name)."""
    before = sil_log.read_bytes()
    out = tmp_path / "other.mcap"
    if alias == "hard link":
        os.link(sil_log, out)
    elif alias == "symlink":
        out.symlink_to(sil_log)
    else:
        out = sil_log
    argv = [a.format(log=sil_log, out=out) for a in command]
    res = subprocess.run([*NXTWAY, *argv], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and f"{option} {out}: that is {what}" in res.stderr and "Traceback" not in res.stderr
    assert sil_log.read_bytes() == before


@pytest.mark.parametrize("command", [
    ["sil", "{scenario}", "--out", "{out}"],
    ["hil", "--serial", "loop://", "--scenario", "{scenario}", "--out", "{out}"],
    ["device", "--serial", "loop://", "--scenario", "{scenario}", "--out", "{out}"],
])
def test_a_log_path_that_is_the_scenario_file_is_refused(tmp_path, command):
    scenario = tmp_path / "slope.toml"
    scenario.write_text((Path(__file__).parent.parent / "scenarios" / "slope.toml").read_text())
    before = scenario.read_bytes()
    out = tmp_path / "slope.mcap"
    os.link(scenario, out)
    argv = [a.format(scenario=scenario, out=out) for a in command]
    res = subprocess.run([*NXTWAY, *argv], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and f"--out {out}: that is" in res.stderr and "scenario file" in res.stderr
    assert scenario.read_bytes() == before
