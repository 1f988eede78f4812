"""The per-variable range tracker of N firmware instances: seen min/max and saturation counts, one column per member.

Same semantics as firmware_py.ranges: a value is saturated (clamped to the
variable's declared range, counted for that variable and in the member's
total) and widens the seen range. The rows are in this module's own order
(the vectorized tick's), the report in firmware_py's declaration order.
"""

from __future__ import annotations

import numpy as np

from firmware_py.ranges import I32_MAX, I32_MIN, I64_MAX, I64_MIN
from sweep.vector.params import MemberParams

GYRO_MAX_Q20 = 1023 << 20
DRIFT_LIMIT_Q50 = 1 << 42
ACC_LIMIT = 1 << 55

# row order of the tracker arrays: the balancing tick's rows first (checked together), the supervisor's last
RATE, PSI, PSI_DOT, THETA, LPF, THETA_DOT, R_DOT, THETA_REF, THETA_ERR, E, E16, ACC, U, MOTOR_L, MOTOR_R, OFFSET, DRIFT, BATTERY, VMAX = range(19)
STEP_ROWS = 15  # rows 0..14: the encoders and the balance step, tracked for every balancing member
BALANCE_ROWS = 17  # rows 0..16 are written by a balancing tick (15: the offset, 16: the drift rate, each under its own mask)
ROWS = 19

# (row, name, unit, q) in firmware_py's declaration order (core, offset, motors, battery, vmax, drift)
REPORT_ORDER = (
    (RATE, "gyro_rate_q20", "count", 20),
    (PSI, "psi_q24", "rad", 24),
    (PSI_DOT, "psi_dot_q16", "rad/s", 16),
    (THETA, "theta_q16", "rad", 16),
    (LPF, "theta_lpf_q16", "rad", 16),
    (THETA_DOT, "theta_dot_q16", "rad/s", 16),
    (R_DOT, "r_dot_q28", "rad/s", 28),
    (THETA_REF, "theta_ref_q32", "rad", 32),
    (THETA_ERR, "theta_err_q16", "rad", 16),
    (E, "e_q32", "rad*s", 32),
    (E16, "e_q16", "rad*s", 16),
    (ACC, "v_demand_q32", "V", 32),
    (U, "u_q16", "%", 16),
    (OFFSET, "gyro_offset_q20", "count", 20),
    (MOTOR_L, "motor_l_deg", "deg", 0),
    (MOTOR_R, "motor_r_deg", "deg", 0),
    (BATTERY, "battery_mv_q16", "mV", 16),
    (VMAX, "vmax_q16", "V", 16),
    (DRIFT, "gyro_drift_q50", "count/tick", 50),
)


def declared_bounds(n: int, p: MemberParams) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) as (ROWS, n) int64 arrays: int32 by default, the wider or narrower declared ranges where firmware_py declares them."""
    lo = np.full((ROWS, n), I32_MIN, dtype=np.int64)
    hi = np.full((ROWS, n), I32_MAX, dtype=np.int64)
    for row, low, high in ((THETA_REF, I64_MIN, I64_MAX), (E, I64_MIN, I64_MAX), (ACC, -ACC_LIMIT, ACC_LIMIT),
                           (OFFSET, 0, GYRO_MAX_Q20), (DRIFT, -DRIFT_LIMIT_Q50, DRIFT_LIMIT_Q50),
                           (BATTERY, p.battery_lo_q16, p.battery_hi_q16)):
        lo[row] = low
        hi[row] = high
    return lo, hi


class VectorRanges:
    """Seen min/max (empty until the first value: min = hi, max = lo) and saturations per (row, member), and each member's total."""

    def __init__(self, n: int, p: MemberParams) -> None:
        self.lo, self.hi = declared_bounds(n, p)
        self.lo_col = self.lo[:, :1].copy()  # uniform bounds of the balancing rows, as (ROWS, 1) for the fast check
        self.hi_col = self.hi[:, :1].copy()
        self.mn = self.hi.copy()
        self.mx = self.lo.copy()
        self.sat = np.zeros((ROWS, n), dtype=np.int64)
        self.total = np.zeros(n, dtype=np.int64)

    def keep(self, keep: np.ndarray) -> None:
        """Drop the members where `keep` is False."""
        for name in ("lo", "hi", "mn", "mx", "sat"):
            setattr(self, name, getattr(self, name)[:, keep])
        self.total = self.total[keep]

    def clamp(self, row: int, v: np.ndarray, where: np.ndarray | bool = True) -> np.ndarray:
        """v saturated to the row's declared range, counting each saturation of a member in `where`; min/max are not touched."""
        lo = self.lo[row]
        hi = self.hi[row]
        vc = np.clip(v, lo, hi)
        sat = vc != v
        if where is not True:
            sat &= where
        if sat.any():
            self.sat[row] += sat
            self.total += sat
        return vc

    def seen(self, row: int, v: np.ndarray, where: np.ndarray | bool = True) -> None:
        """Widen the seen range of one row by the (already clamped) values of the members in `where`."""
        np.minimum(self.mn[row], v, out=self.mn[row], where=where)
        np.maximum(self.mx[row], v, out=self.mx[row], where=where)

    def track(self, row: int, v: np.ndarray, where: np.ndarray | bool = True) -> np.ndarray:
        """clamp, then seen: what firmware_py's inline check and Slot.track do together."""
        vc = self.clamp(row, v, where)
        self.seen(row, vc, where)
        return vc

    def report(self, i: int) -> dict[str, dict]:
        """Member i's {name: {"min", "max", "saturations", "q", "unit"}}, as firmware_py's RangeTracker.report gives it."""
        out = {}
        for row, name, unit, q in REPORT_ORDER:
            mn = int(self.mn[row, i])
            mx = int(self.mx[row, i])
            seen = mn <= mx
            out[name] = {"min": mn if seen else None, "max": mx if seen else None, "saturations": int(self.sat[row, i]), "q": q, "unit": unit}
        return out
