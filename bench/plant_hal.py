"""A bare firmware HAL straight onto plant.sim.Plant, for benchmarks that need no World, scenario or log."""

from __future__ import annotations

from collections.abc import Callable

from core.records import ActuatorCommand, DriveCommand, Mode, SensorSample
from core.timebase import TICK_US
from plant.sim import Plant


def no_drive(tick: int) -> DriveCommand:
    """Stand still."""
    return DriveCommand(0, 0)


class PlantHal:
    """Holds the plant until the firmware balances, then steps it one tick per actuator write.

    `command(tick)` gives the drive command; `events(tick, plant)`, if given,
    runs before each sensor read (pushes, drift changes).
    """

    def __init__(self, plant: Plant, command: Callable[[int], DriveCommand] = no_drive,
                 events: Callable[[int, Plant], None] | None = None):
        self.plant, self.command, self.events, self.tick = plant, command, events, 0
        plant.hold()

    def read_sensors(self) -> SensorSample:
        """The plant's sensors now, after this tick's events."""
        if self.events is not None:
            self.events(self.tick, self.plant)
        return self.plant.read_sensors()

    def read_command(self) -> DriveCommand:
        """This tick's drive command."""
        return self.command(self.tick)

    def write_actuators(self, cmd: ActuatorCommand) -> None:
        """Release the held plant once the firmware balances; one plant step with the PWM."""
        if self.plant.held and cmd.mode == Mode.BALANCING:
            self.plant.release(0.0)
        self.plant.step(cmd.pwm_l, cmd.pwm_r)
        self.tick += 1

    def now_us(self) -> int:
        """Simulated time."""
        return self.tick * TICK_US
