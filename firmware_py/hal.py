"""The hardware abstraction layer: the only way the firmware touches the world.

SIL (plant + sensor models), HIL (serial/CAN link) and replay (a recorded
log) each implement this protocol; the firmware cannot tell them apart.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from core.records import ActuatorCommand, DriveCommand, SensorSample


@runtime_checkable
class Hal(Protocol):
    """One tick's I/O: read the sensors and the command, write the motors, tell the time."""

    def read_sensors(self) -> SensorSample:
        """The raw sensor sample for this tick (blocks until it is available)."""
        ...

    def read_command(self) -> DriveCommand:
        """The operator's drive command for this tick."""
        ...

    def write_actuators(self, command: ActuatorCommand) -> None:
        """Apply the PWM duties (and report the mode) for this tick."""
        ...

    def now_us(self) -> int:
        """The firmware's time base in microseconds (simulated in SIL, wall clock in HIL)."""
        ...
