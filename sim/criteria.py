"""Run metrics and pass/fail criteria, fed one observation per tick.

In SIL the observation is the plant's true state; in HIL, where there is no
truth, it is the firmware's own estimate (pitch estimate, encoders), so the
same criteria serve both. Nothing here grows with the length of the run.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from core.records import Mode, TickRecord
from core.timebase import TICK_S
from sim.scenario import Criteria

FINAL_SPEED_WINDOW_TICKS = 125  # "final speed" is the mean over the last 0.5 s: one tick's speed carries the balancing chatter


@dataclass(slots=True)
class Observation:
    """What the criteria look at in one tick, in SI units."""

    psi_rad: float
    theta_rad: float
    phi_rad: float
    fallen: bool
    held: bool  # in the operator's hands (held for calibration, or being stood up): not judged


class RunMetrics:
    """Accumulates the figures of a run tick by tick (constant memory)."""

    def __init__(self, wheel_radius_m: float):
        self.wheel_radius_m = wheel_radius_m
        self.ticks = 0
        self.upright_ticks = 0
        self.balancing_ticks = 0
        self.saturated_ticks = 0
        self.max_abs_psi_rad = 0.0
        self.fell = False
        self.first_fall_tick: int | None = None
        self._start: Observation | None = None
        self.last: Observation | None = None
        self.overruns = 0
        self.last_mode = Mode.CALIBRATING
        self._recent_theta: deque[float] = deque(maxlen=FINAL_SPEED_WINDOW_TICKS + 1)

    def update(self, rec: TickRecord, obs: Observation) -> None:
        """Take one tick's firmware record and observation."""
        self.ticks += 1
        self.last = obs
        self.overruns = rec.timing.overruns
        self.last_mode = rec.actuator.mode
        if rec.actuator.mode == Mode.BALANCING:
            self.balancing_ticks += 1
            if abs(rec.actuator.pwm_l) >= 100 or abs(rec.actuator.pwm_r) >= 100:
                self.saturated_ticks += 1
        if obs.held:
            return
        self._recent_theta.append(obs.theta_rad)
        if self._start is None:
            self._start = obs
        if obs.fallen:
            if not self.fell:
                self.fell = True
                self.first_fall_tick = rec.timing.tick
            return
        self.upright_ticks += 1
        a = abs(obs.psi_rad)
        if a > self.max_abs_psi_rad:
            self.max_abs_psi_rad = a

    @classmethod
    def from_totals(cls, wheel_radius_m: float, *, ticks: int, upright_ticks: int, balancing_ticks: int, saturated_ticks: int,
                    max_abs_psi_rad: float, first_fall_tick: int | None, start: Observation | None, last: Observation | None,
                    overruns: int, last_mode: int, recent_theta: list[float]) -> RunMetrics:
        """The metrics a run with these totals accumulated (the vector engine's members): summary() is then that run's."""
        metrics = cls(wheel_radius_m)
        metrics.ticks, metrics.upright_ticks, metrics.balancing_ticks = ticks, upright_ticks, balancing_ticks
        metrics.saturated_ticks, metrics.max_abs_psi_rad = saturated_ticks, max_abs_psi_rad
        metrics.fell, metrics.first_fall_tick = first_fall_tick is not None, first_fall_tick
        metrics._start, metrics.last, metrics.overruns, metrics.last_mode = start, last, overruns, Mode(last_mode)
        metrics._recent_theta.extend(recent_theta)
        return metrics

    @property
    def released(self) -> bool:
        """Whether the operator ever let the robot go."""
        return self._start is not None

    def _final_speed_m_s(self) -> float:
        """|mean wheel speed| over the last 0.5 s after release (0 if never released)."""
        recent = self._recent_theta
        if len(recent) < 2:
            return 0.0
        return abs(self.wheel_radius_m * (recent[-1] - recent[0]) / ((len(recent) - 1) * TICK_S))

    def summary(self) -> dict[str, Any]:
        """The figures the report and the criteria use."""
        start, last = self._start, self.last
        moved = start is not None and last is not None
        return {
            "upright_time_s": self.upright_ticks * TICK_S,
            "max_abs_psi_deg": math.degrees(self.max_abs_psi_rad),
            "distance_m": self.wheel_radius_m * (last.theta_rad - start.theta_rad) if moved else 0.0,
            "heading_deg": math.degrees(last.phi_rad - start.phi_rad) if moved else 0.0,
            "final_speed_m_s": self._final_speed_m_s(),
            "pwm_saturation_pct": 100.0 * self.saturated_ticks / self.balancing_ticks if self.balancing_ticks else 0.0,
            "fell": self.fell,
            "fall_time_s": None if self.first_fall_tick is None else self.first_fall_tick * TICK_S,
            "released": self.released,
            "overruns": self.overruns,
            "final_mode": Mode(self.last_mode).name,
            "ends_balancing": self.last_mode == Mode.BALANCING and last is not None and not last.fallen,
        }


def evaluate(criteria: Criteria, summary: dict[str, Any], calibration_converged: bool) -> list[dict[str, Any]]:
    """Each criterion as {name, passed, value, limit}."""
    results: list[dict[str, Any]] = []

    def add(name: str, passed: bool, value: Any, limit: Any) -> None:
        results.append({"name": name, "passed": bool(passed), "value": value, "limit": limit})

    if criteria.upright is not None:
        upright = summary["released"] and not summary["fell"]
        add("upright", upright == criteria.upright, upright, criteria.upright)
    if criteria.max_abs_psi_deg is not None:
        v = summary["max_abs_psi_deg"]
        add("max_abs_psi_deg", v <= criteria.max_abs_psi_deg and not summary["fell"], round(v, 3), criteria.max_abs_psi_deg)
    if criteria.distance_m is not None:
        lo, hi = criteria.distance_m
        v = summary["distance_m"]
        add("distance_m", lo <= v <= hi, round(v, 4), [lo, hi])
    if criteria.heading_deg is not None:
        lo, hi = criteria.heading_deg
        v = summary["heading_deg"]
        add("heading_deg", lo <= v <= hi, round(v, 2), [lo, hi])
    if criteria.final_speed_m_s is not None:
        v = summary["final_speed_m_s"]
        add("final_speed_m_s", v <= criteria.final_speed_m_s, round(v, 4), criteria.final_speed_m_s)
    if criteria.calibration_converged is not None:
        add("calibration_converged", calibration_converged == criteria.calibration_converged, calibration_converged, criteria.calibration_converged)
    if criteria.no_overrun is not None:
        no_overrun = summary["overruns"] == 0
        add("no_overrun", no_overrun == criteria.no_overrun, summary["overruns"], 0)
    if criteria.max_pwm_saturation_pct is not None:
        v = summary["pwm_saturation_pct"]
        add("max_pwm_saturation_pct", v <= criteria.max_pwm_saturation_pct, round(v, 3), criteria.max_pwm_saturation_pct)
    if criteria.ends_balancing is not None:
        v = summary["ends_balancing"]
        add("ends_balancing", v == criteria.ends_balancing, summary["final_mode"], "BALANCING" if criteria.ends_balancing else "not BALANCING")
    return results
