"""How long the firmware tolerates each fault its device reports (SensorSample.status), in 4 ms ticks.

The reactions themselves are mode-machine steps in firmware.py; docs/firmware.md,
"Device status bits", gives the reasoning behind each number.
"""

from __future__ import annotations

from core.records import StatusFlag
from core.timebase import TICKS_PER_S

GYRO_FAULT = int(StatusFlag.GYRO_FAULT)
ENCODER_FAULT = int(StatusFlag.ENCODER_FAULT)
BATTERY_LOW = int(StatusFlag.BATTERY_LOW)
MOTORS_DISABLED = int(StatusFlag.MOTORS_DISABLED)
SENSOR_FAULTS = GYRO_FAULT | ENCODER_FAULT
TICK_FAULTS = SENSOR_FAULTS | MOTORS_DISABLED  # acted on by the balance task every tick (BATTERY_LOW: by the supervisor)

# a gyro or encoder fault for more than this many consecutive ticks (20 ms) while balancing: motors off (FALLEN)
SENSOR_FAULT_MAX_TICKS = 5
# FALLEN after a sensor fault: the stand-up watch starts only after this long (2 s) without a gyro fault, so that an unpowered
# robot still up when its motors went off has fallen and lies still (it lies down in about 0.75 s) before a rest pitch is taken
SENSOR_FAULT_SETTLE_TICKS = 2 * TICKS_PER_S
# BATTERY_LOW: an episode starts at the first supervisor run that sees the bit and ends when the bit was clear this long
BATTERY_LOW_CLEAR_TICKS = TICKS_PER_S  # 1 s
# BATTERY_LOW this long into an episode: the drive command is ignored from then on (the robot comes to a standstill)
BATTERY_LOW_STANDSTILL_TICKS = 2 * TICKS_PER_S  # 2 s
# BATTERY_LOW this long into an episode: STOPPED (motors off), 3 s after the standstill began
BATTERY_LOW_STOP_TICKS = 5 * TICKS_PER_S  # 5 s


def fault_name(bit: int) -> str:
    """The StatusFlag name of one bit, for event reasons."""
    return StatusFlag(bit).name
