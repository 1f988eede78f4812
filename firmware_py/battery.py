"""The supervisor's battery processing: reading clamped to floor..ceiling, low-passed, and the Vmax it gives the PWM."""

from __future__ import annotations

from firmware_py.gains import FixedGains
from firmware_py.ranges import Slot


class BatteryFilter:
    """Filtered battery (Q16 mV) and Vmax = BATTERY_GAIN x mV - BATTERY_OFFSET (Q16 V), updated once per supervisor run."""

    __slots__ = ("g", "battery_mv_q16", "vmax_q16", "_mv_slot", "_vmax_slot")

    def __init__(self, gains: FixedGains, battery_slot: Slot, vmax_slot: Slot) -> None:
        self.g = gains
        self._mv_slot = battery_slot
        self._vmax_slot = vmax_slot
        self.battery_mv_q16 = 0  # 0 until the first reading, which initializes the filter
        self.vmax_q16 = 1 << 16

    def update(self, battery_mv: int) -> int:
        """Filter one reading (a dead 0 or absurd 65535 mV is clamped first, so the PWM division stays sane); returns the Q16 mV."""
        g = self.g
        if battery_mv < g.battery_floor_mv:
            battery_mv = g.battery_floor_mv
        elif battery_mv > g.battery_ceiling_mv:
            battery_mv = g.battery_ceiling_mv
        x = battery_mv << 16
        b = self.battery_mv_q16
        if b == 0:
            b = x
        else:
            b += ((x - b) * g.battery_k_q30 + (1 << 29)) >> 30
        slot = self._mv_slot
        if not slot.mn <= b <= slot.mx:
            b = slot.track(b)
        self.battery_mv_q16 = b
        vmax = ((b * g.battery_gain_q30 + (1 << 29)) >> 30) - g.battery_offset_q16
        slot = self._vmax_slot
        if not slot.mn <= vmax <= slot.mx:
            vmax = slot.track(vmax)
        self.vmax_q16 = vmax
        return b
