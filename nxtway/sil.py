"""The SIL runner: firmware and plant in lockstep, 4 ms per tick, simulated time, logged to MCAP.

Each tick: the World applies due events and its sensor models sample the
plant; the firmware reads them through the SilHal, computes, and writes the
PWM back, which advances the plant 4 ms. The Recorder observes every tick.
Deterministic: the same scenario and seed give bit-identical log payloads.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from firmware_py.config import FIRMWARE_VERSION, FirmwareConfig
from firmware_py.firmware import Firmware
from firmware_py.timebase import TICK_NS
from firmware_py.records import ActuatorCommand, ControllerState, DriveCommand, SensorSample
from logs.recorder import Recorder
from nxtway import __version__
from nxtway.criteria import Observation, RunMetrics, evaluate
from nxtway.scenario import Scenario
from nxtway.world import CommandSchedule, World



class SilHal:
    """The HAL of a SIL run: sensors from the World, commands from the schedule, PWM into the plant."""

    def __init__(self, world: World, schedule: CommandSchedule):
        self.world = world
        self.schedule = schedule

    def read_sensors(self) -> SensorSample:
        """The World's sensor sample for this tick (due events applied first)."""
        return self.world.read_sensors()

    def read_command(self) -> DriveCommand:
        """The scenario's drive command in force at this tick."""
        return self.schedule.at(self.world.tick)

    def write_actuators(self, command: ActuatorCommand) -> None:
        """Drive the plant with the PWM for one tick (the operator reacts to the mode)."""
        self.world.apply(command)

    def now_us(self) -> int:
        """Simulated time: the firmware's tasks take no time in SIL, so no overrun is ever measured."""
        return self.world.time_us


@dataclass
class RunResult:
    """The outcome of one run, as the command line reports it."""

    scenario: str
    passed: bool
    ticks: int
    sim_time_s: float
    wall_time_s: float
    log: str
    summary: dict[str, Any]
    criteria: list[dict[str, Any]]
    firmware_saturations: dict[str, int] = field(default_factory=dict)
    calibration: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The --json object of this run."""
        s = self.summary
        return {
            "scenario": self.scenario,
            "passed": self.passed,
            "ticks": self.ticks,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": round(self.wall_time_s, 3),
            "realtime_factor": round(self.sim_time_s / self.wall_time_s, 1) if self.wall_time_s > 0 else None,
            "max_abs_psi_deg": round(s["max_abs_psi_deg"], 3),
            "distance_m": round(s["distance_m"], 4),
            "heading_deg": round(s["heading_deg"], 2),
            "upright_time_s": round(s["upright_time_s"], 3),
            "final_speed_m_s": round(s["final_speed_m_s"], 4),
            "pwm_saturation_pct": round(s["pwm_saturation_pct"], 3),
            "fell": s["fell"],
            "fall_time_s": s["fall_time_s"],
            "overruns": s["overruns"],
            "firmware_saturations": self.firmware_saturations,
            "calibration": self.calibration,
            "log": self.log,
            "criteria": self.criteria,
        }


def run_metadata(kind: str, scenario: Scenario, config: FirmwareConfig, robot_params: dict[str, float]) -> dict[str, dict]:
    """The metadata records a run's log starts with: enough to reproduce or replay it."""
    return {
        "nxtway.run": {
            "software_version": __version__,
            "firmware_version": FIRMWARE_VERSION,
            "kind": kind,
            "command_line": " ".join(sys.argv),
            "seed": scenario.seed,
            "scenario_name": scenario.name,
            "tick_period_us": TICK_NS // 1000,
        },
        "nxtway.firmware_config": config.to_dict(),
        "nxtway.q_formats": {f.name: {"q": f.q, "unit": f.unit} for f in ControllerState.FIELDS},
        "nxtway.robot_params": robot_params,
        "nxtway.scenario": scenario.to_metadata(),
    }


def firmware_config_for(scenario: Scenario) -> FirmwareConfig:
    """The firmware configuration a scenario asks for (defaults plus its [firmware] table)."""
    return FirmwareConfig.from_mapping(scenario.firmware, source=f"{scenario.source}: [firmware]")


def run_scenario(
    scenario: Scenario,
    log_path: str | Path,
    progress: Callable[[int, int], None] | None = None,
) -> RunResult:
    """Run one scenario in SIL, logging to `log_path`; returns its result with the criteria evaluated."""
    config = firmware_config_for(scenario)
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    firmware = Firmware(config)
    metrics = RunMetrics(world.params.R)
    total = scenario.ticks
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with Recorder(log_path, run_metadata("sil", scenario, config, world.params.to_dict())) as recorder:
        record_tick, record_truth, update = recorder.record_tick, recorder.record_truth, metrics.update
        for tick in range(total):
            time_ns = tick * TICK_NS
            truth = world.truth()
            in_hands = truth.held or world.plant.standing_up  # the operator's doing, not the controller's: not judged
            rec = firmware.tick(hal)
            record_tick(rec, time_ns)
            record_truth(truth, tick, time_ns)
            update(rec, Observation(truth.psi_rad, truth.theta_rad, truth.phi_rad, truth.fallen, in_hands))
            if progress is not None and tick % 250 == 0:
                progress(tick, total)
        wall_s = time.perf_counter() - t0
        summary = metrics.summary()
        calibration = firmware.calibration_report()
        criteria = evaluate(scenario.criteria, summary, bool(calibration.get("converged")))
        passed = all(c["passed"] for c in criteria)
        report = firmware.range_report()
        recorder.add_metadata("nxtway.range_report", report)
        recorder.add_metadata("nxtway.result", {"passed": passed, "summary": summary, "criteria": criteria, "calibration": calibration})
    saturations = {name: r["saturations"] for name, r in report.items() if r.get("saturations")}
    return RunResult(
        scenario=scenario.name,
        passed=passed,
        ticks=total,
        sim_time_s=total * TICK_NS / 1e9,
        wall_time_s=wall_s,
        log=str(log_path),
        summary=summary,
        criteria=criteria,
        firmware_saturations=saturations,
        calibration=calibration,
    )
