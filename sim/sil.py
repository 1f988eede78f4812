"""The SIL runner: firmware and plant in lockstep, 4 ms per tick, simulated time, logged to MCAP.

Each tick: the World applies due events and its sensor models sample the
plant; the firmware reads them through the SilHal, computes, and writes the
PWM back, which advances the plant 4 ms. The Recorder observes every tick.
Deterministic: the same scenario and seed give bit-identical log payloads.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from core.errors import NxtwayError
from core.records import ActuatorCommand, DriveCommand, SensorSample, TickRecord
from core.timebase import TICK_NS
from logs.recorder import Recorder
from plant.truth import PlantTruth
from sim.criteria import Observation, RunMetrics
from sim.result import RunResult, run_result
from sim.run import DEFAULT_FIRMWARE, ProgressObserver, RunSession, make_firmware, saturations_of
from sim.scenario import Scenario
from sim.world import CommandSchedule, World

if TYPE_CHECKING:
    from logs.live import LiveServer

__all__ = ["SilHal", "run_scenario"]


class SilHal:
    """The HAL of a SIL run: sensors from the World, commands from the schedule, PWM into the plant.

    It keeps the plant's truth as it was when the tick's sensors were read
    (before the tick's due events), for the run's truth observer.
    """

    def __init__(self, world: World, schedule: CommandSchedule):
        self.world = world
        self.schedule = schedule
        self.truth: PlantTruth | None = None
        self.in_hands = False
        self._time_ns = 0

    def read_sensors(self) -> SensorSample:
        """The World's sensor sample for this tick (due events applied first)."""
        world = self.world
        self.truth = world.truth()
        self.in_hands = world.in_hands  # the operator's doing, not the controller's: not judged
        self._time_ns = world.tick * TICK_NS
        return world.read_sensors()

    def read_command(self) -> DriveCommand:
        """The scenario's drive command in force at this tick."""
        return self.schedule.at(self.world.tick)

    def write_actuators(self, command: ActuatorCommand) -> None:
        """Drive the plant with the PWM for one tick (the operator reacts to the mode)."""
        self.world.apply(command)

    def now_us(self) -> int:
        """Simulated time: the firmware's tasks take no time in SIL, so no overrun is ever measured."""
        return self.world.time_us

    def tick_time_ns(self) -> int:
        """The log time of the tick being run: simulated time at its start."""
        return self._time_ns


class _TruthObserver:
    """SIL's own observer: logs the plant's truth and feeds the metrics with it.

    One call for both, not a MetricsObserver beside a truth logger: SIL's tick
    is the one sweeps will multiply, and each Python call in it costs.
    """

    def __init__(self, hal: SilHal, recorder: Recorder | None, metrics: RunMetrics):
        self._hal = hal
        self._record_truth = recorder.record_truth if recorder is not None else None
        self._update = metrics.update

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """Take one tick."""
        hal = self._hal
        truth = hal.truth
        if self._record_truth is not None:
            self._record_truth(truth, rec.timing.tick, time_ns)
        self._update(rec, Observation(truth.psi_rad, truth.theta_rad, truth.phi_rad, truth.fallen, hal.in_hands))


def run_scenario(
    scenario: Scenario,
    log_path: str | Path,
    progress: Callable[[int, int], None] | None = None,
    implementation: str = DEFAULT_FIRMWARE,
    live: LiveServer | None = None,
    speed: float | None = None,
    kernels: bool | None = None,
) -> RunResult:
    """Run one scenario in SIL, logging to `log_path` (and to `live`), paced at `speed` x real time if given; returns its result judged.

    With the C firmware, unpaced and with no live view, the closed loop runs in the vector engine's C kernels (the same
    log, faster: sim.batch.sil_run) where they are built; `kernels` False always ticks here, True insists on the kernels.
    """
    if implementation == "c" and live is None and speed is None and kernels is not False:
        result = _run_in_kernels(scenario, log_path, progress, required=kernels is True)
        if result is not None:
            return result
    elif kernels:
        raise NxtwayError("the C kernels run only an unpaced SIL run of the C firmware with no live view (--firmware c)")
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    metrics = RunMetrics(world.params.R)
    total = scenario.ticks
    t0 = time.perf_counter()
    with RunSession.for_scenario("sil", scenario, log_path, world.params.to_dict(), implementation, live=live, speed=speed) as run:
        run.observe(_TruthObserver(hal, run.recorder, metrics))
        if progress is not None:
            run.observe(ProgressObserver(progress, total))
        run.run(hal, total)
        wall_s = time.perf_counter() - t0
        verdict = run.judge(scenario, metrics.summary())
        report = run.finish(verdict.result())
    return run_result(scenario, total, verdict, saturations_of(report), wall_s, log_path)


def _run_in_kernels(scenario: Scenario, log_path: str | Path, progress: Callable[[int, int], None] | None,
                    required: bool) -> RunResult | None:
    """The run in the vector kernels, or None: they are not built (unless `required`), or the per-tick run must run it."""
    from sim.batch import sil_run  # the sweep imports this module: loaded here, on first use

    make_firmware(scenario.firmware, "c")  # the C firmware's own error first, where it cannot be had
    if not sil_run.available():
        if required:
            raise NxtwayError("the vector engine's C kernels are not available (their build failed: "
                              "python -m sim.batch.ckernel says why)")
        return None
    return sil_run.run(scenario, log_path, progress)
