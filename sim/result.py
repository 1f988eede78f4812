"""The outcome of one judged run (RunResult), made the same way by the SIL runner and the batch engine."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim.run import Verdict, sim_time_s
from sim.scenario import Scenario

__all__ = ["RunResult", "run_result"]


@dataclass
class RunResult:
    """The outcome of one run, as the command line reports it."""

    scenario: str
    passed: bool
    ticks: int
    sim_time_s: float
    wall_time_s: float
    log: str | None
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


def run_result(scenario: Scenario, ticks: int, verdict: Verdict, firmware_saturations: dict[str, int], wall_time_s: float,
               log_path: str | Path | None = None) -> RunResult:
    """The RunResult of a judged scenario run of `ticks` ticks (the vector engine makes its members' results here too);
    firmware_saturations: saturations_of(the firmware's range report)."""
    return RunResult(
        scenario=scenario.name,
        passed=verdict.passed,
        ticks=ticks,
        sim_time_s=sim_time_s(ticks),
        wall_time_s=wall_time_s,
        log=None if log_path is None else str(log_path),
        summary=verdict.summary,
        criteria=verdict.criteria,
        firmware_saturations=firmware_saturations,
        calibration=verdict.calibration,
    )
