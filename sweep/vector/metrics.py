"""nxtway.criteria.RunMetrics for N members at once: the same per-tick accounting as arrays, handed back as a RunMetrics per member.

A member's RunMetrics is rebuilt when it leaves (RunMetrics.from_totals), so
its summary() and the criteria run the very code a single run does.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from firmware_py.records import Mode
from nxtway.criteria import FINAL_SPEED_WINDOW_TICKS, Observation, RunMetrics

_BALANCING = int(Mode.BALANCING)
_WINDOW = FINAL_SPEED_WINDOW_TICKS + 1  # the thetas RunMetrics keeps for the final speed
_OBSERVATION = ("psi", "theta", "phi", "fallen", "held")


class VectorMetrics:
    """RunMetrics.update() of every member each tick (constant memory: a window of thetas per member)."""

    def __init__(self, wheel_radius_m: Sequence[float]) -> None:
        n = len(wheel_radius_m)
        self.wheel_radius_m = np.asarray(wheel_radius_m, dtype=np.float64)
        self.ticks = 0
        for name in ("upright_ticks", "balancing_ticks", "saturated_ticks", "recent_count"):
            setattr(self, name, np.zeros(n, dtype=np.int64))
        self.first_fall_tick = np.full(n, -1, dtype=np.int64)
        self.max_abs_psi_rad = np.zeros(n, dtype=np.float64)
        self.started = np.zeros(n, dtype=bool)
        self.start = {name: np.zeros(n, dtype=bool if name in ("fallen", "held") else np.float64) for name in _OBSERVATION}
        self.recent_theta = np.zeros((_WINDOW, n), dtype=np.float64)
        self.last_mode = np.full(n, int(Mode.CALIBRATING), dtype=np.int64)
        self._columns = np.arange(n)

    def update(self, pwm_l: np.ndarray, pwm_r: np.ndarray, mode: np.ndarray, observed: dict[str, np.ndarray], tick: int) -> None:
        """Take one tick of every member: the firmware's outputs and the observation (psi, theta, phi, fallen, held)."""
        self.ticks += 1
        np.copyto(self.last_mode, mode)
        balancing = mode == _BALANCING
        self.balancing_ticks += balancing
        self.saturated_ticks += balancing & ((np.abs(pwm_l) >= 100) | (np.abs(pwm_r) >= 100))
        held, psi, theta, fallen = observed["held"], observed["psi"], observed["theta"], observed["fallen"]
        free = ~held
        all_free = bool(free.all())
        columns = self._columns if all_free else self._columns[free]
        count = self.recent_count
        self.recent_theta[count[columns] % _WINDOW, columns] = theta[columns]
        count[columns] += 1
        new = free & ~self.started
        if new.any():
            for name in _OBSERVATION:
                np.copyto(self.start[name], observed[name], where=new)
            self.started |= new
        falls = fallen & (self.first_fall_tick < 0)
        if not all_free:
            falls &= free
        if falls.any():
            self.first_fall_tick[falls] = tick
        upright = ~fallen if all_free else free & ~fallen
        a = np.abs(psi)
        np.copyto(self.max_abs_psi_rad, a, where=upright & (a > self.max_abs_psi_rad))
        self.upright_ticks += upright

    def member(self, i: int, last: dict[str, np.ndarray], overruns: int = 0) -> RunMetrics:
        """Position i's RunMetrics, with `last` its final observation (the arrays update() was given on its last tick)."""
        count = int(self.recent_count[i])
        window = self.recent_theta[:, i].tolist()
        recent = window[count % _WINDOW:] + window[:count % _WINDOW] if count >= _WINDOW else window[:count]
        fall = int(self.first_fall_tick[i])
        return RunMetrics.from_totals(
            float(self.wheel_radius_m[i]), ticks=self.ticks, upright_ticks=int(self.upright_ticks[i]),
            balancing_ticks=int(self.balancing_ticks[i]), saturated_ticks=int(self.saturated_ticks[i]),
            max_abs_psi_rad=float(self.max_abs_psi_rad[i]), first_fall_tick=None if fall < 0 else fall,
            start=_observation(self.start, i) if self.started[i] else None, last=_observation(last, i),
            overruns=overruns, last_mode=int(self.last_mode[i]), recent_theta=recent)

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where `keep` is True stay, in order."""
        for name in ("wheel_radius_m", "upright_ticks", "balancing_ticks", "saturated_ticks", "recent_count", "first_fall_tick",
                     "max_abs_psi_rad", "started", "last_mode"):
            setattr(self, name, getattr(self, name)[keep])
        self.start = {name: values[keep] for name, values in self.start.items()}
        self.recent_theta = self.recent_theta[:, keep]
        self._columns = np.arange(len(self.wheel_radius_m))


def _observation(values: dict[str, np.ndarray], i: int) -> Observation:
    return Observation(float(values["psi"][i]), float(values["theta"][i]), float(values["phi"][i]),
                       bool(values["fallen"][i]), bool(values["held"][i]))
