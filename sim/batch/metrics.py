"""sim.criteria.RunMetrics for N members at once: the same per-tick accounting, by the C engine (vk_metrics_update), handed
back as a RunMetrics per member.

A member's RunMetrics is rebuilt when it leaves (RunMetrics.from_totals), so
its summary() and the criteria run the very code a single run does.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from core.records import Mode
from sim.batch.ckernel import ArrayStruct
from sim.criteria import FINAL_SPEED_WINDOW_TICKS, Observation, RunMetrics

_BALANCING = int(Mode.BALANCING)
_WINDOW = FINAL_SPEED_WINDOW_TICKS + 1  # the thetas RunMetrics keeps for the final speed
_OBSERVATION = ("psi", "theta", "phi", "fallen", "held")


class VectorMetrics:
    """RunMetrics.update() of every member each tick (constant memory: a window of thetas per member)."""

    def __init__(self, wheel_radius_m: Sequence[float], kernel) -> None:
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
        self.kernel = kernel
        start = _Items(self.start)
        i64, f64 = "int64", "float64"
        fields = [(name, self, name, i64) for name in ("last_mode", "balancing_ticks", "saturated_ticks", "recent_count",
                                                       "first_fall_tick", "upright_ticks")]
        fields += [("max_abs_psi_rad", self, "max_abs_psi_rad", f64), ("recent_theta", self, "recent_theta", f64),
                   ("started", self, "started", "bool")]
        fields += [(f"start_{name}", start, name, f64) for name in ("psi", "theta", "phi")]
        fields += [(f"start_{name}", start, name, "bool") for name in ("fallen", "held")]
        self._c = ArrayStruct(kernel.ffi, "vk_metrics", fields, {"window": _WINDOW, "balancing_mode": _BALANCING})

    def update(self, pwm_l: np.ndarray, pwm_r: np.ndarray, mode: np.ndarray, observed: dict[str, np.ndarray], tick: int) -> None:
        """Take one tick of every member: the firmware's outputs and the observation (psi, theta, phi, fallen, held)."""
        self.ticks += 1
        n = len(self.wheel_radius_m)
        fb, c = self.kernel.ffi.from_buffer, np.ascontiguousarray
        f64, b = np.float64, np.bool_
        self.kernel.lib.vk_metrics_update(
            self._c.get(n), fb("int64_t[]", c(pwm_l, dtype=np.int64)), fb("int64_t[]", c(pwm_r, dtype=np.int64)),
            fb("int64_t[]", c(mode, dtype=np.int64)), fb("double[]", c(observed["psi"], dtype=f64)),
            fb("double[]", c(observed["theta"], dtype=f64)), fb("double[]", c(observed["phi"], dtype=f64)),
            fb("bool[]", c(observed["fallen"], dtype=b)), fb("bool[]", c(observed["held"], dtype=b)), tick)

    def c_struct(self, n: int):
        """The vk_metrics over the current arrays."""
        return self._c.get(n)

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
        self.start.update({name: values[keep] for name, values in self.start.items()})  # the same dict (the kernel's view of it)
        self.recent_theta = self.recent_theta[:, keep]


def _observation(values: dict[str, np.ndarray], i: int) -> Observation:
    return Observation(float(values["psi"][i]), float(values["theta"][i]), float(values["phi"][i]),
                       bool(values["fallen"][i]), bool(values["held"][i]))


class _Items:
    """A dict's items as attributes (the kernel's struct reads and replaces them by name)."""

    def __init__(self, d: dict) -> None:
        object.__setattr__(self, "_d", d)

    def __getattr__(self, name: str):
        return self._d[name]

    def __setattr__(self, name: str, value) -> None:
        self._d[name] = value
