"""Helpers for the firmware tests: a closed loop with plant.sim.Plant that records sensor sequences, and replay HALs.

Sequences are generated in the tests (seeded), never stored in the repo.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from core.records import ActuatorCommand, DriveCommand, Mode, SensorSample
from core.timebase import TICK_US
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import Firmware
from plant.sim import BatteryConfig, GyroConfig, Plant


@dataclass
class Run:
    """What a closed-loop run read and wrote, tick by tick."""

    samples: list[SensorSample] = field(default_factory=list)
    commands: list[DriveCommand] = field(default_factory=list)
    pwm: list[tuple[int, int]] = field(default_factory=list)
    modes: list[int] = field(default_factory=list)
    truth_psi: list[float] = field(default_factory=list)
    fallen: list[bool] = field(default_factory=list)


class LoopHal:
    """A SIL HAL around a Plant: the operator holds the robot until BALANCING and stands it up after a fall."""

    def __init__(self, plant: Plant, commands=None, events=None, stand_up_after_ticks: int | None = None):
        self.plant = plant
        self.tick = 0
        self._commands = commands or (lambda tick: DriveCommand(0, 0))
        self._events = events or (lambda tick, plant: None)
        self._stand_up_after = stand_up_after_ticks
        self._fallen_since: int | None = None
        self.last: ActuatorCommand | None = None
        plant.hold()

    def read_sensors(self) -> SensorSample:
        self._events(self.tick, self.plant)
        return self.plant.read_sensors()

    def read_command(self) -> DriveCommand:
        return self._commands(self.tick)

    def write_actuators(self, command: ActuatorCommand) -> None:
        plant = self.plant
        if plant.held and command.mode == Mode.BALANCING:
            plant.release(0.0)
        elif plant.fallen:
            if self._fallen_since is None:
                self._fallen_since = self.tick
            elif self._stand_up_after is not None and self.tick - self._fallen_since >= self._stand_up_after:
                plant.stand_up()
                self._fallen_since = None
        plant.step(command.pwm_l, command.pwm_r)
        self.last = command
        self.tick += 1

    def now_us(self) -> int:
        return self.tick * TICK_US


class ReplayHal:
    """Feeds a recorded sample/command sequence, records what the firmware writes."""

    def __init__(self, samples, commands):
        self.samples = samples
        self.commands = commands
        self.i = 0
        self.written: list[ActuatorCommand] = []

    def read_sensors(self) -> SensorSample:
        return self.samples[self.i]

    def read_command(self) -> DriveCommand:
        return self.commands[self.i]

    def write_actuators(self, command: ActuatorCommand) -> None:
        self.written.append(command)
        self.i += 1

    def now_us(self) -> int:
        return self.i * TICK_US


def closed_loop(
    ticks: int,
    seed: int,
    config: FirmwareConfig | None = None,
    gyro: GyroConfig | None = None,
    battery: BatteryConfig | None = None,
    commands=None,
    events=None,
    stand_up_after_ticks: int | None = None,
    firmware: Firmware | None = None,
) -> tuple[Run, Firmware, Plant]:
    """Run the fixed-point firmware against the plant for `ticks`, recording everything it read and wrote."""
    plant = Plant(gyro=gyro, battery=battery, seed=seed)
    hal = LoopHal(plant, commands, events, stand_up_after_ticks)
    fw = firmware or Firmware(config)
    run = Run()
    for _ in range(ticks):
        run.truth_psi.append(plant.truth().psi_rad)
        run.fallen.append(plant.fallen)
        rec = fw.tick(hal)
        run.samples.append(rec.sensor)
        run.commands.append(rec.command)
        run.pwm.append((rec.actuator.pwm_l, rec.actuator.pwm_r))
        run.modes.append(rec.actuator.mode)
    return run, fw, plant


def schedule(*steps: tuple[float, int, int]):
    """A command function from (t_s, forward, turn) steps, each held until the next."""
    ticks = [(int(round(t / 0.004)), DriveCommand(f, r)) for t, f, r in steps]

    def at(tick: int) -> DriveCommand:
        cmd = DriveCommand(0, 0)
        for start, c in ticks:
            if tick >= start:
                cmd = c
        return cmd

    return at


def test_closed_loop_balances_and_is_repeatable():
    """The helper loop itself: the robot calibrates, balances and stays up; the same seed gives the same run."""
    a, fw, plant = closed_loop(1500, seed=3)
    b, _, _ = closed_loop(1500, seed=3)
    assert a.samples == b.samples and a.pwm == b.pwm
    assert Mode.BALANCING in a.modes and a.modes[-1] == Mode.BALANCING
    assert not any(a.fallen)
    assert max(abs(p) for p in a.truth_psi) < 0.1
