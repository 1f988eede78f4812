"""One `nxtway sil` run of the C firmware with its closed loop in the vector engine's C kernels: the per-tick run's log, faster.

run_batch runs the single member: whole ticks of firmware_c, sensors, battery and plant in one C call (sweep.vector.fused),
each member's arithmetic the per-tick run's to the bit (tests/test_sweep_vector.py). Its ticks come back in blocks, and
each tick goes as a TickRecord through the run's observers (the recorder, the truth and metrics observer, progress) as a
per-tick run's would, so the log's messages, the metrics and the verdict are the per-tick run's (tests/test_sil_kernels.py).
What the kernels cannot give exactly is left to the per-tick run: a plant that diverges (its error names what the scalar
plant saw) makes run() return None.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from firmware_py.records import ActuatorCommand, ControllerState, DriveCommand, ModeEvent, SensorSample, TaskTiming, TickRecord
from firmware_py.timebase import TICK_NS, TICK_US
from nxtway.criteria import RunMetrics
from nxtway.run import ProgressObserver, RunSession, TickObserver
from nxtway.scenario import Scenario
from nxtway.sil import RunResult, TruthObserver, run_result
from plant.truth import PlantTruth
from sweep.vector import ckernel
from sweep.vector.batch import TickBlock
from sweep.vector.engine import Diverged, run_batch
from sweep.vector.world import TRUTH_FIELDS

LOOP = "vector kernels"  # the log's nxtway.sil_loop record says which loop ran: this, or none for the per-tick run


class _Refused(Exception):
    """The kernels cannot give this run exactly: the per-tick run must."""


class _TickTruth:
    """What TruthObserver reads of a HAL: the plant's truth and the operator's hands at the tick being observed."""

    truth: PlantTruth | None = None
    in_hands = False


class _Reports:
    """The member's firmware reports, filled by run_batch as it leaves: the session's judge() and finish() read them."""

    def __init__(self) -> None:
        self.by_member: dict[int, dict] = {}

    def calibration_report(self) -> dict:
        return self.by_member[0]["calibration"]

    def range_report(self) -> dict[str, dict]:
        return self.by_member[0]["range"]


def available() -> bool:
    """The C kernels load here (built at install, or compiled on first use), and NXTWAY_VECTOR_KERNELS does not ask for numpy."""
    if os.environ.get(ckernel.ENV, "").strip() == "numpy":
        return False
    try:
        ckernel.load()
    except ckernel.KernelError:
        return False
    return True


class _Ticks:
    """run_batch's tick hook for one member: each tick of a block as the per-tick run's TickRecord and truth, to take()."""

    def __init__(self, hal: _TickTruth, take: TickObserver) -> None:
        self._hal, self._take = hal, take

    def __call__(self, members: np.ndarray, block: TickBlock) -> None:
        hal, take = self._hal, self._take
        sensors = block.sensors[:, :, 0].tolist()
        commands = block.commands[:, :, 0].tolist()
        out = block.out[:, :, 0].tolist()
        truth = zip(*(block.truth[name][:, 0].tolist() for name in TRUTH_FIELDS))
        in_hands = block.truth["in_hands"][:, 0].tolist()
        events: dict[int, list[ModeEvent]] = {}
        for _, tick, a, b, reason in block.events:
            events.setdefault(tick, []).append(ModeEvent(tick, a, b, reason))
        tick = block.tick0
        for s, c, v, t, hands in zip(sensors, commands, out, truth, in_hands):
            time_us = tick * TICK_US
            hal.truth, hal.in_hands = PlantTruth(*t), hands
            rec = TickRecord(TaskTiming(tick, time_us, 0, 0, v[3]), SensorSample(time_us & 0xFFFFFFFF, *s), DriveCommand(*c),
                             ActuatorCommand(v[0], v[1], v[2]), ControllerState(*v[4:]), tuple(events.get(tick, ())))
            take(rec, tick * TICK_NS)
            tick += 1


def run(scenario: Scenario, log_path: str | Path, progress: Callable[[int, int], None] | None = None) -> RunResult | None:
    """The scenario in SIL with the C firmware, its loop in the kernels, logged to `log_path`; None where the per-tick run must run it."""
    params = scenario.robot_params()
    reports, hal = _Reports(), _TickTruth()
    metrics = RunMetrics(params.R)
    total = scenario.ticks
    t0 = time.perf_counter()
    try:
        with RunSession.for_scenario("sil", scenario, log_path, params.to_dict(), "c", firmware=reports,
                                     extra_metadata={"nxtway.sil_loop": {"loop": LOOP}}) as session:
            session.observe(TruthObserver(hal, session.recorder, metrics))
            if progress is not None:
                session.observe(ProgressObserver(progress, total))
            outcome: list = []
            session.run_source(lambda take: outcome.extend(run_batch([scenario], _Ticks(hal, take), reports.by_member)))
            if isinstance(outcome[0], Diverged):
                raise _Refused
            wall_s = time.perf_counter() - t0
            verdict = session.judge(scenario, metrics.summary())
            report = session.finish(verdict.result())
    except _Refused:
        return None
    return run_result(scenario, total, verdict, report, wall_s, log_path)

