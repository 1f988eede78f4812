"""The batch engine: N scenario runs advanced together in the C engine (CVectorFirmware + VectorWorld), judged as
`nxtway sil` judges.

Each tick is a single run's tick for all members at once: the world's sensor
sample (due events first) and drive command, the firmware's tick, the run
metrics on the truth as it was when the sensors were read, then the PWM into
the plant; the ticks between events run whole in one C call (sim.batch.fused). A member leaves the batch after its own last tick, or on the tick
its plant diverges (where `nxtway sil` would exit 3). Its RunResult is built
by the single run's own code (RunMetrics.summary, judge, run_result), so its
row is that run's row.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim.batch.batch import CommandBatch, SensorBatch, TickBlock, VectorTick
from sim.batch.cfirmware import CVectorFirmware
from sim.batch.fused import FusedTicks
from sim.batch.metrics import VectorMetrics
from sim.batch.world import VectorWorld
from sim.result import RunResult, run_result
from sim.run import judge
from sim.scenario import Scenario


@dataclass(frozen=True)
class Diverged:
    """A member whose plant diverged in its tick `ticks` (counted from 1), as plant.sim.PlantDiverged says."""

    ticks: int


TickHook = Callable[[np.ndarray, TickBlock], None]


def run_batch(scenarios: Sequence[Scenario], on_ticks: TickHook | None = None,
              reports: dict[int, dict] | None = None) -> list[RunResult | Diverged]:
    """Every scenario run as `nxtway sil` runs it (no logs), all at once; their results in order.

    on_ticks(members, block): every tick's firmware inputs, outputs and plant truth, in blocks of consecutive ticks, the
    members in the batch's order then (for logs of single runs, and tests that compare every tick with them); `reports`
    gets each member's firmware reports (CVectorFirmware.finish's, the range report included) as it leaves."""
    return _Batch(scenarios, on_ticks, reports).run()


class _Batch:
    """One run_batch: the members' world, firmwares and metrics, the tick they are at, and the results of those that left."""

    def __init__(self, scenarios: Sequence[Scenario], on_ticks: TickHook | None, reports: dict[int, dict] | None) -> None:
        self.scenarios, self.on_ticks, self.reports = scenarios, on_ticks, reports
        self.world = world = VectorWorld(scenarios)
        kernel = world.body.kernel
        self.firmware = CVectorFirmware([s.firmware for s in scenarios], kernel)
        self.metrics = VectorMetrics([p.R for p in world.params], kernel)
        self.fused = FusedTicks(world, self.firmware, self.metrics)
        self.results: list[RunResult | Diverged | None] = [None] * len(scenarios)
        self.tick = 0
        self.t0 = time.perf_counter()

    def run(self) -> list[RunResult | Diverged]:
        """Tick until every member has left: whole ticks in C while they may run there, the rest of a tick in Python."""
        while len(self.world):
            diverged, partial = self._fused_ticks()
            if diverged is None:
                done, diverged, last = self._rest_of_tick(partial)
            else:
                done, last = diverged, None
            if done.any():
                self._leave(done, diverged, last)
        return self.results  # type: ignore[return-value]

    def _fused_ticks(self) -> tuple[np.ndarray | None, tuple | None]:
        """As many whole ticks in one C call as nothing in them needs Python: (the members that diverged in the last of
        them, or None; the next tick's sensors, commands and firmware outputs when its rest is Python's, or None)."""
        span = self.fused.span(self.tick)
        if span <= 0:
            return None, None
        stop = self.fused.run(self.tick, span, record=self.on_ticks is not None)
        if self.on_ticks is not None and len(stop.recorded):
            self.on_ticks(self.world.members, stop.recorded)
        self.tick += stop.ticks
        return stop.diverged, stop.partial

    def _rest_of_tick(self, partial: tuple | None) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray] | None]:
        """One tick's firmware (unless the fused call ran it: `partial`) and metrics, then the PWM into the world:
        (the members done after it, those that diverged, the last observation of those ending)."""
        world, body, tick = self.world, self.world.body, self.tick
        if partial is None:
            observed = {"psi": body.psi_rad, "theta": body.theta_rad, "phi": body.phi_rad, "fallen": body.fallen,
                        "held": world.in_hands}
            truth = _truth_block(world) if self.on_ticks is not None else None
            sensors, commands = world.read_sensors(), world.commands()
            out = self.firmware.tick(sensors, commands)
            self.metrics.update(out.pwm_l, out.pwm_r, out.mode, observed, tick)
            if truth is not None:
                self.on_ticks(world.members, _block_of(tick, sensors, commands, out, truth))
        else:
            sensors, commands, out = partial
        ending = world.ticks <= tick + 1
        last = None
        if ending.any():
            last = {"psi": body.psi_rad.copy(), "theta": body.theta_rad.copy(), "phi": body.phi_rad.copy(),
                    "fallen": body.fallen.copy(), "held": world.in_hands.copy()}
        diverged = world.apply(out.pwm_l, out.pwm_r, out.mode)
        self.tick = tick + 1
        return ending | diverged, diverged, last

    def _leave(self, done: np.ndarray, diverged: np.ndarray, last: dict[str, np.ndarray] | None) -> None:
        """The members where `done` is True leave: each one's result judged by the single run's code (Diverged for those
        whose plant diverged), their reports handed over, the rest compacted."""
        finished = self.firmware.finish(done, reports=self.reports is not None)
        if self.reports is not None:
            self.reports.update(finished)
        for i in np.flatnonzero(done).tolist():
            j = int(self.world.members[i])
            if diverged[i]:
                self.results[j] = Diverged(self.tick)
                continue
            report, scenario = finished[j], self.scenarios[j]
            verdict = judge(scenario, self.metrics.member(i, last).summary(), report["calibration"])
            self.results[j] = run_result(scenario, self.tick, verdict, report["saturations"], time.perf_counter() - self.t0)
        self.metrics.keep(~done)
        self.world.finish(done)


def _truth_block(world: VectorWorld) -> dict[str, np.ndarray]:
    """The world's truth now as one tick of a TickBlock's truth."""
    return {name: values[None] for name, values in world.truth().items()}


def _block_of(tick: int, sensors: SensorBatch, commands: CommandBatch, out: VectorTick, truth: dict[str, np.ndarray]) -> TickBlock:
    """One tick of run_batch's own (not fused) as a TickBlock."""
    s = np.stack([sensors.gyro_adc, sensors.enc_l_deg, sensors.enc_r_deg, sensors.battery_mv, sensors.status])
    c = np.stack([commands.forward, commands.turn, commands.stop])
    return TickBlock(tick, s[None], c[None], out.rows()[None], truth, list(out.events))
