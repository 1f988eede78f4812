"""Synthetic tick records with seeded random values over each field's full range, for tests and benches."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from core.records import ActuatorCommand, ControllerState, DriveCommand, ModeEvent, Record, SensorSample, TaskTiming, TickRecord

_INT64 = (-(2**63), 2**63 - 1)


def random_record(cls: type[Record], rng: np.random.Generator, **fixed: object) -> Record:
    """A record whose int fields are drawn from their declared [lo, hi] (int64 where unbounded)."""
    values = []
    for f in cls.FIELDS:
        if f.name in fixed:
            values.append(fixed[f.name])
        elif f.type is int:
            lo = f.lo if f.lo is not None else _INT64[0]
            hi = f.hi if f.hi is not None else _INT64[1]
            values.append(int(rng.integers(lo, hi, endpoint=True, dtype=np.int64)) if hi - lo < 2**64 else int(rng.integers(_INT64[0], _INT64[1])))
        elif f.type is float:
            values.append(float(rng.normal()))
        elif f.type is bool:
            values.append(bool(rng.integers(0, 2)))
        else:
            values.append(f"text {int(rng.integers(0, 1000))}")
    return cls(*values)


def random_ticks(n: int, seed: int, mode_change_every: int = 500) -> Iterator[TickRecord]:
    """n TickRecords numbered 0..n-1 with random contents and a mode event every `mode_change_every` ticks."""
    rng = np.random.default_rng(seed)
    mode = 0
    for k in range(n):
        events: tuple[ModeEvent, ...] = ()
        if k and k % mode_change_every == 0:
            events = (ModeEvent(k, mode, (mode + 1) % 4, f"synthetic change {k}"),)
            mode = (mode + 1) % 4
        yield TickRecord(
            timing=random_record(TaskTiming, rng, tick=k, time_us=k * 4000),
            sensor=random_record(SensorSample, rng),
            command=random_record(DriveCommand, rng),
            actuator=random_record(ActuatorCommand, rng, mode=mode),
            state=random_record(ControllerState, rng),
            events=events,
        )
