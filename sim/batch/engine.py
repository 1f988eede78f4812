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
    world = VectorWorld(scenarios)
    configs = [s.firmware for s in scenarios]
    kernel = world.body.kernel
    firmware = CVectorFirmware(configs, kernel)
    metrics = VectorMetrics([p.R for p in world.params], kernel)
    results: list[RunResult | Diverged | None] = [None] * len(scenarios)
    body = world.body
    fused = FusedTicks(world, firmware, metrics)
    t0 = time.perf_counter()
    tick = 0
    while len(world):
        diverged = partial = None
        if (span := fused.span(tick)) > 0:
            stop = fused.run(tick, span, record=on_ticks is not None)
            if on_ticks is not None and len(stop.recorded):
                on_ticks(world.members, stop.recorded)
            tick += stop.ticks
            diverged, partial = stop.diverged, stop.partial
        if diverged is None:
            if partial is None:
                observed = {"psi": body.psi_rad, "theta": body.theta_rad, "phi": body.phi_rad, "fallen": body.fallen,
                            "held": world.in_hands}
                truth = _truth_block(world) if on_ticks is not None else None
                sensors, commands = world.read_sensors(), world.commands()
                out = firmware.tick(sensors, commands)
                metrics.update(out.pwm_l, out.pwm_r, out.mode, observed, tick)
                if truth is not None:
                    on_ticks(world.members, _block_of(tick, sensors, commands, out, truth))
            else:
                sensors, commands, out = partial
            ending = world.ticks <= tick + 1
            last = None
            if ending.any():
                last = {"psi": body.psi_rad.copy(), "theta": body.theta_rad.copy(), "phi": body.phi_rad.copy(),
                        "fallen": body.fallen.copy(), "held": world.in_hands.copy()}
            diverged = world.apply(out.pwm_l, out.pwm_r, out.mode)
            tick += 1
            done = ending | diverged
        else:
            done, last = diverged, None
        if done.any():
            finished = firmware.finish(done, reports=reports is not None)
            if reports is not None:
                reports.update(finished)
            for i in np.flatnonzero(done).tolist():
                j = int(world.members[i])
                if diverged[i]:
                    results[j] = Diverged(tick)
                    continue
                report = finished[j]
                scenario = scenarios[j]
                verdict = judge(scenario, metrics.member(i, last).summary(), report["calibration"])
                results[j] = run_result(scenario, tick, verdict, report["saturations"], time.perf_counter() - t0)
            metrics.keep(~done)
            world.finish(done)
    return results  # type: ignore[return-value]


def _truth_block(world: VectorWorld) -> dict[str, np.ndarray]:
    """The world's truth now as one tick of a TickBlock's truth."""
    return {name: values[None] for name, values in world.truth().items()}


def _block_of(tick: int, sensors: SensorBatch, commands: CommandBatch, out: VectorTick, truth: dict[str, np.ndarray]) -> TickBlock:
    """One tick of run_batch's own (not fused) as a TickBlock."""
    s = np.stack([sensors.gyro_adc, sensors.enc_l_deg, sensors.enc_r_deg, sensors.battery_mv, sensors.status])
    c = np.stack([commands.forward, commands.turn, commands.stop])
    return TickBlock(tick, s[None], c[None], out.rows()[None], truth, list(out.events))
