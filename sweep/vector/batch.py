"""The per-tick inputs and outputs of N firmware instances, struct of arrays (one int64 element per member)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SensorBatch:
    """SensorSample of every member this tick (gyro 0..1023, encoders int32, battery 0..65535 mV, status bits 0..255)."""

    gyro_adc: np.ndarray
    enc_l_deg: np.ndarray
    enc_r_deg: np.ndarray
    battery_mv: np.ndarray
    status: np.ndarray


@dataclass
class CommandBatch:
    """DriveCommand of every member this tick (forward and turn -100..100, stop 0/1)."""

    forward: np.ndarray
    turn: np.ndarray
    stop: np.ndarray


@dataclass
class VectorTick:
    """What one tick produced for every member: ActuatorCommand, ControllerState (arrays valid until the next tick) and mode events.

    events: (member, tick, from_mode, to_mode, reason) in each member's order, members ascending.
    """

    tick: int
    pwm_l: np.ndarray
    pwm_r: np.ndarray
    mode: np.ndarray
    state: dict[str, np.ndarray]
    events: list[tuple[int, int, int, int, str]] = field(default_factory=list)
