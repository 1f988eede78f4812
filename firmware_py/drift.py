"""The gyro offset estimate while balancing: a third-order drift tracker (docs/firmware.md, "Drift compensation").

A balancing robot has zero mean pitch rate and zero mean pitch, so the
low-passed, clipped rate and the pitch estimate both say how wrong the
offset is; a learned drift rate removes the lag a ramp would leave. While
the robot accelerates (speed reference far from the commanded speed) the
tracker holds and the offset only follows the learned rate. Integers only.
"""

from __future__ import annotations

from firmware_py.gains import FixedGains
from firmware_py.ranges import Slot


class DriftTracker:
    """Gyro offset (Q20 counts) and drift rate (Q50 counts per tick), updated once per balancing tick."""

    __slots__ = ("g", "offset_q20", "drift_q50", "rate_lpf_q20", "rem_q50", "hold_ticks", "_offset_slot", "_drift_slot")

    def __init__(self, gains: FixedGains, offset_slot: Slot, drift_slot: Slot) -> None:
        self.g = gains
        self._offset_slot = offset_slot
        self._drift_slot = drift_slot
        self.restart(0)

    def restart(self, offset_q20: int) -> None:
        """Start tracking from a calibrated offset: no learned drift, empty filter, no hold, no carried remainder."""
        self.offset_q20 = offset_q20
        self.drift_q50 = 0
        self.rate_lpf_q20 = 0  # low-passed gyro - offset, the rate term's input (Q20 counts)
        self.rem_q50 = 0  # rounding remainder of the offset update, carried to the next tick (no dead band)
        self.hold_ticks = 0  # ticks held in the current acceleration (at most drift_hold_max_ticks + 1)

    def update(self, gyro: int, cmd_forward: int, r_dot_q28: int, psi_q24: int) -> None:
        """One balancing tick after the balance step: raw gyro count, forward command %, the step's r_dot and psi."""
        g = self.g
        o = self.offset_q20
        rl = self.rate_lpf_q20
        rl += (((gyro << 20) - o - rl) * g.drift_rate_lpf_k_q30 + (1 << 29)) >> 30
        self.rate_lpf_q20 = rl
        dref = cmd_forward * g.rdot_per_cmd_q28 - r_dot_q28
        hold_rdot = g.drift_hold_rdot_q28
        if dref > hold_rdot or dref < -hold_rdot:
            held = self.hold_ticks
            hold_max = g.drift_hold_max_ticks
            if held <= hold_max:
                held += 1
                self.hold_ticks = held
            hold = held <= hold_max
        else:
            self.hold_ticks = 0
            hold = False
        dq = self.drift_q50
        if hold:
            inc = dq + self.rem_q50
        else:
            clip = g.drift_rate_clip_q20
            if rl > clip:
                rl = clip
            elif rl < -clip:
                rl = -clip
            inc = rl * g.drift_rate_k_q30 + psi_q24 * g.drift_psi_k_q30 + dq + self.rem_q50
            dq += (psi_q24 * g.drift_ramp_k_q36 + (1 << 9)) >> 10
            slot = self._drift_slot
            if not slot.mn <= dq <= slot.mx:
                dq = slot.track(dq)
            self.drift_q50 = dq
        step = (inc + (1 << 29)) >> 30
        self.rem_q50 = inc - (step << 30)
        o += step
        slot = self._offset_slot
        if not slot.mn <= o <= slot.mx:
            o = slot.track(o)
        self.offset_q20 = o
