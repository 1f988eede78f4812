"""The run layer (sim/run.py): one place chooses the firmware for every command, observers see each tick, the log is finished."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from core.records import ActuatorCommand, DriveCommand, SensorSample
from core.timebase import TICK_NS, TICK_US
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from logs.reader import LogReader
from sim import run as run_layer
from sim.replay import replay_log
from sim.run import RunEnded, RunSession, make_firmware, run_record
from sim.scenario import default_scenario
from sim.sil import run_scenario

NXTWAY = [sys.executable, "-m", "nxtway.cli"]


class _CountingFirmware(Firmware):
    """The Python firmware, counting the ticks it ran (a stand-in for a second implementation)."""

    ticks_run = 0

    def tick(self, hal):
        type(self).ticks_run += 1
        return super().tick(hal)


@pytest.fixture
def counting(monkeypatch):
    monkeypatch.setitem(run_layer.FIRMWARES, "counting", _CountingFirmware)
    _CountingFirmware.ticks_run = 0
    return _CountingFirmware


def test_sil_and_replay_run_the_firmware_the_one_table_names(tmp_path, counting):
    scenario = default_scenario().with_run_overrides(duration_s=2.0)
    log = tmp_path / "sil.mcap"
    run_scenario(scenario, log, implementation="counting")
    assert counting.ticks_run == scenario.ticks
    with LogReader(log) as r:
        assert r.metadata()["nxtway.run"]["firmware_implementation"] == "counting"
    counting.ticks_run = 0
    report = replay_log(log, out=tmp_path / "replayed.mcap", implementation="counting")
    assert report.identical and counting.ticks_run == scenario.ticks
    with LogReader(tmp_path / "replayed.mcap") as r:
        assert r.metadata()["nxtway.run"]["firmware_implementation"] == "counting"


def test_an_unknown_implementation_is_named_with_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown firmware implementation 'fortran' \(known: py, c\)"):
        make_firmware(FirmwareConfig(), "fortran")


@pytest.mark.parametrize("command", [["sil"], ["replay", "x.mcap"], ["hil", "--serial", "/dev/null"]])
def test_every_command_that_runs_firmware_takes_the_firmware_option(command):
    res = subprocess.run([*NXTWAY, *command, "--firmware", "nope"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--firmware: invalid choice: 'nope' (choose from 'py', 'c')" in res.stderr


class _ScriptedHal:
    """A HAL with a still robot, at simulated time."""

    def __init__(self, interrupt_at: int | None = None) -> None:
        self.tick = 0
        self.written: list[ActuatorCommand] = []
        self._read_tick = 0
        self._interrupt_at = interrupt_at

    def read_sensors(self) -> SensorSample:
        self._read_tick = self.tick
        return SensorSample(self.tick * TICK_US, 600, 0, 0, 8000, 0)

    def read_command(self) -> DriveCommand:
        return DriveCommand(0, 0)

    def write_actuators(self, command: ActuatorCommand) -> None:
        self.written.append(command)
        if self.tick == self._interrupt_at:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C after the motors were driven, before the tick is logged
        self.tick += 1

    def now_us(self) -> int:
        return self.tick * TICK_US

    def tick_time_ns(self) -> int:
        return self._read_tick * TICK_NS


def test_observers_see_each_tick_in_order_and_one_can_end_the_run(tmp_path):
    log = tmp_path / "run.mcap"
    seen: list[tuple[str, int, int]] = []

    def first(rec, time_ns):
        seen.append(("first", rec.tick, time_ns))

    def second(rec, time_ns):
        seen.append(("second", rec.tick, time_ns))
        if rec.tick == 5:
            raise RunEnded("enough")

    hal = _ScriptedHal()
    with RunSession("sil", FirmwareConfig(), log, {"nxtway.run": run_record("sil", 0, "scripted")}) as run:
        run.observe(first)
        run.observe(second)
        assert run.run(hal, 100) == "enough"
        run.finish({"passed": True, "ended": "enough"})
    assert len(hal.written) == 6
    assert seen[:4] == [("first", 0, 0), ("second", 0, 0), ("first", 1, TICK_NS), ("second", 1, TICK_NS)]
    assert len(seen) == 12
    with LogReader(log) as r:
        assert [t.tick for t in r.ticks()] == list(range(6))  # the recorder saw every tick, the last one included
        meta = r.metadata()
        assert r.problems == [] and r.finished
    assert meta["nxtway.result"] == {"passed": True, "ended": "enough"}
    assert "nxtway.range_report" in meta and meta["nxtway.run"]["log_format_version"] == 2


def test_an_exception_inside_a_session_marks_its_log_aborted_and_finishes_it(tmp_path):
    log = tmp_path / "aborted.mcap"

    def broken(rec, time_ns):
        if rec.tick == 3:
            raise RuntimeError("observer broke")

    with pytest.raises(RuntimeError, match="observer broke"):
        with RunSession("sil", FirmwareConfig(), log, {"nxtway.run": run_record("sil", 0, "scripted")}) as run:
            run.observe(broken)
            run.run(_ScriptedHal(), 100)
    with LogReader(log) as r:
        assert len(list(r.ticks())) == 4 and r.finished and r.problems == []
        assert "observer broke" in r.metadata()["nxtway.aborted"]["reason"]


@pytest.mark.parametrize("interrupt_at", [0, 10, 99])
def test_ctrl_c_takes_effect_between_ticks_so_the_log_holds_every_tick_driven(tmp_path, interrupt_at):
    """SIGINT inside a tick (after the actuators were written) ends the run after that tick is logged, never before."""
    log = tmp_path / "interrupted.mcap"
    hal = _ScriptedHal(interrupt_at)
    with pytest.raises(KeyboardInterrupt):
        with RunSession("sil", FirmwareConfig(), log, {"nxtway.run": run_record("sil", 0, "scripted")}) as run:
            run.run(hal, 100)
    assert len(hal.written) == interrupt_at + 1
    with LogReader(log) as r:
        assert [t.tick for t in r.ticks()] == list(range(interrupt_at + 1)) and r.finished and r.problems == []
        assert "interrupted" in r.metadata()["nxtway.aborted"]["reason"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the run's own handler is gone again
