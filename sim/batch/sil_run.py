"""One `nxtway sil` run of the C firmware with its closed loop in the vector engine's C kernels: the per-tick run's log, faster.

run_batch runs the single member: whole ticks of firmware_c, sensors, battery and plant in one C call (sim.batch.fused),
each member's arithmetic the per-tick run's to the bit (tests/test_sweep_vector.py). Its ticks come back in blocks of
arrays, and each tick goes to the run's recorder as rows of its records' fields (Recorder.record_tick_rows,
record_truth_row: no record objects built), which writes the per-tick run's messages to the byte
(tests/test_sil_kernels.py); the run metrics are the kernels' (vk_metrics_update, RunMetrics' to the bit), so the
verdict is too. Ctrl-C and SIGTERM take effect between blocks (at most MAX_SPAN ticks, a few ms), every tick of a block
logged.
What the kernels cannot give exactly is left to the per-tick run: a plant that diverges (its error names what the scalar
plant saw) makes run() return None.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from core import interrupts
from core.records import ModeEvent
from core.timebase import TICK_NS, TICK_US
from logs.recorder import Recorder
from plant.truth import PlantTruth
from sim.batch import ckernel
from sim.batch.batch import TickBlock
from sim.batch.engine import Diverged, run_batch
from sim.batch.world import TRUTH_FIELDS
from sim.result import RunResult, run_result
from sim.run import ProgressObserver, RunSession, saturations_of
from sim.scenario import Scenario

LOOP = "vector kernels"  # the log's nxtway.sil_loop record says which loop ran: this, or none for the per-tick run


class _Refused(Exception):
    """The kernels cannot give this run exactly: the per-tick run must."""


class _Reports:
    """The member's firmware reports, filled by run_batch as it leaves: the session's judge() and finish() read them."""

    def __init__(self) -> None:
        self.by_member: dict[int, dict] = {}

    def calibration_report(self) -> dict:
        return self.by_member[0]["calibration"]

    def range_report(self) -> dict[str, dict]:
        return self.by_member[0]["range"]


def available() -> bool:
    """The C kernels load here (built at install, or compiled on first use)."""
    try:
        ckernel.load()
    except ckernel.KernelError:
        return False
    return True


class _Ticks:
    """run_batch's tick hook for one member: each tick of a block logged as the per-tick run logs it, from the block's rows."""

    def __init__(self, recorder: Recorder, progress: ProgressObserver | None) -> None:
        self._record_tick, self._record_truth = recorder.record_tick_rows, recorder.record_truth_row
        self._progress = progress

    def __call__(self, members: np.ndarray, block: TickBlock) -> None:
        record_tick, record_truth, progress = self._record_tick, self._record_truth, self._progress
        sensors = block.sensors[:, :, 0].tolist()
        commands = block.commands[:, :, 0].tolist()
        out = block.out[:, :, 0].tolist()
        truth = zip(*(block.truth[name][:, 0].tolist() for name in TRUTH_FIELDS))
        events: dict[int, tuple[ModeEvent, ...]] = {}
        for _, tick, a, b, reason in block.events:
            events[tick] = (*events.get(tick, ()), ModeEvent(tick, a, b, reason))
        tick = block.tick0
        for s, c, v, t in zip(sensors, commands, out, truth):
            time_us, time_ns = tick * TICK_US, tick * TICK_NS
            record_tick(tick, (time_us & 0xFFFFFFFF, *s), c, v[:3], v[4:], (tick, time_us, 0, 0, v[3]), events.get(tick, ()), time_ns)
            record_truth(PlantTruth, t, tick, time_ns)
            if progress is not None:
                progress.at(tick)
            tick += 1
        if interrupts.pending() is not None:
            raise KeyboardInterrupt


def run(scenario: Scenario, log_path: str | Path, progress: Callable[[int, int], None] | None = None) -> RunResult | None:
    """The scenario in SIL with the C firmware, its loop in the kernels, logged to `log_path`; None where the per-tick run must run it."""
    params = scenario.robot
    reports = _Reports()
    total = scenario.ticks
    t0 = time.perf_counter()
    try:
        with RunSession.for_scenario("sil", scenario, log_path, params.to_dict(), "c", firmware=reports,
                                     extra_metadata={"nxtway.sil_loop": {"loop": LOOP}}) as session:
            hook = _Ticks(session.recorder, None if progress is None else ProgressObserver(progress, total))
            outcome: list = []
            session.run_elsewhere(lambda: outcome.extend(run_batch([scenario], hook, reports.by_member)))
            if isinstance(outcome[0], Diverged):
                raise _Refused
            wall_s = time.perf_counter() - t0
            verdict = session.judge(scenario, outcome[0].summary)  # the run metrics the kernels kept: RunMetrics' to the bit
            report = session.finish(verdict.result())
    except _Refused:
        return None
    return run_result(scenario, total, verdict, saturations_of(report), wall_s, log_path)
