"""The per-tick inputs and outputs of N firmware instances, struct of arrays (one int64 element per member).

The inputs are made int64 on construction (no copy if they already are):
the overflow bounds (sim/batch/bounds.py) hold for int64 arithmetic on
values within the record fields' declared ranges, which `check` verifies.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from core.errors import NxtwayError
from core.records import ControllerState, DriveCommand, SensorSample

STATE_FIELDS = tuple(f.name for f in ControllerState.FIELDS)


class _Batch:
    RECORD: type

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, np.asarray(getattr(self, f.name), dtype=np.int64))

    def check(self, n: int) -> None:
        """NxtwayError unless every field has n members and lies in its record field's declared range (lo..hi)."""
        specs = {s.name: s for s in self.RECORD.FIELDS}
        for f in fields(self):
            values = getattr(self, f.name)
            if values.shape != (n,):
                raise NxtwayError(f"vector firmware: {self.RECORD.__name__}.{f.name}: {values.shape} values for {n} members")
            spec = specs[f.name]
            if n and ((spec.lo is not None and values.min() < spec.lo) or (spec.hi is not None and values.max() > spec.hi)):
                i = int(np.argmax((values < spec.lo) | (values > spec.hi)))
                raise NxtwayError(f"vector firmware: {self.RECORD.__name__}.{f.name} = {int(values[i])} at position {i} "
                                  f"is outside {spec.lo}..{spec.hi}")


@dataclass
class SensorBatch(_Batch):
    """SensorSample of every member this tick (gyro 0..1023, encoders int32, battery 0..65535 mV, status bits 0..255)."""

    RECORD = SensorSample
    gyro_adc: np.ndarray
    enc_l_deg: np.ndarray
    enc_r_deg: np.ndarray
    battery_mv: np.ndarray
    status: np.ndarray


@dataclass
class CommandBatch(_Batch):
    """DriveCommand of every member this tick (forward and turn -100..100, stop 0/1)."""

    RECORD = DriveCommand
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

    def rows(self) -> np.ndarray:
        """The outputs as nxf_finish's NXF_N_OUT rows of n: pwm_l, pwm_r, mode, overruns (0: SIL's clock), ControllerState's fields."""
        return np.stack([self.pwm_l, self.pwm_r, self.mode, np.zeros_like(self.mode), *(self.state[f] for f in STATE_FIELDS)])


@dataclass
class TickBlock:
    """Consecutive whole ticks of every member (tick0, tick0 + 1, ...), as arrays: what a run_batch hook sees.

    sensors (T, 5, n) in SensorBatch's field order, commands (T, 3, n) in CommandBatch's, out (T, NXF_N_OUT, n) as
    VectorTick.rows(); truth {PlantTruth field: (T, n)} as each tick's sensors read it; events as VectorTick's.
    """

    tick0: int
    sensors: np.ndarray
    commands: np.ndarray
    out: np.ndarray
    truth: dict[str, np.ndarray]
    events: list[tuple[int, int, int, int, str]]

    def __len__(self) -> int:
        return len(self.out)
