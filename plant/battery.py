"""The NXT's battery: a no-load voltage falling with the charge drawn, sagging under the motors' current."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from core.timebase import TICK_S
from plant.params import config_from_mapping

# (lo, lo inclusive, meaning, hi): the highs are far beyond any NXT (six AA cells: about 9.6 V fresh; the ADC reads
# 0..65535 mV), but keep a typo (1e12 mV) from running as a battery
_BATTERY_LIMITS = {
    "initial_mv": (0.0, False, "no-load voltage at start, mV", 65535.0),
    "internal_resistance_ohm": (0.0, True, "internal resistance, ohm", 1000.0),
    "drop_mv_per_mah": (0.0, True, "no-load voltage fall per mAh drawn", 1000.0),
    "reading_noise_mv": (0.0, True, "reading noise standard deviation, mV", 65535.0),
    "floor_mv": (0.0, True, "lowest no-load voltage, mV", 65535.0),
    "idle_current_ma": (0.0, True, "current drawn by the brick itself, mA", 100000.0),
    "low_mv": (0.0, True, "reading below which BATTERY_LOW is flagged, mV", 65535.0),
}


@dataclass(frozen=True)
class BatteryConfig:
    """Battery: no-load voltage falling with charge drawn (down to a floor), minus R_int x current."""

    initial_mv: float = 8000.0
    internal_resistance_ohm: float = 0.5
    drop_mv_per_mah: float = 1.0
    reading_noise_mv: float = 5.0
    floor_mv: float = 6000.0
    idle_current_ma: float = 60.0
    low_mv: float = 6500.0

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], source: str = "battery", base: BatteryConfig | None = None) -> BatteryConfig:
        """Validated battery settings from a table over `base` (default: the defaults); unknown keys and bad values name the key."""
        return config_from_mapping(cls, table, source, _BATTERY_LIMITS, base)

    def to_dict(self) -> dict[str, float]:
        """The settings as a JSON-able dict."""
        return dataclasses.asdict(self)


class Battery:
    """The battery's charge and current; its terminal voltage is what the motors and the ADC see."""

    __slots__ = ("config", "charge_mah", "current_a", "dip_mv", "_initial_mv", "_drop_mv_per_mah", "_floor_mv",
                 "_r_int_ohm", "_idle_a")

    def __init__(self, config: BatteryConfig | None = None) -> None:
        self.config = c = config or BatteryConfig()
        self._initial_mv = c.initial_mv
        self._drop_mv_per_mah = c.drop_mv_per_mah
        self._floor_mv = c.floor_mv
        self._r_int_ohm = c.internal_resistance_ohm
        self._idle_a = c.idle_current_ma * 1e-3
        self.charge_mah = 0.0
        self.current_a = self._idle_a
        self.dip_mv = 0.0

    def set_dip(self, dip_mv: float) -> None:
        """A fault: the terminal voltage is dip_mv lower until set back to 0."""
        self.dip_mv = float(dip_mv)

    def terminal_v(self) -> float:
        """The true terminal voltage now [V]: no-load voltage minus R_int x current minus any dip, >= 0."""
        v_oc_mv = self._initial_mv - self._drop_mv_per_mah * self.charge_mah
        if v_oc_mv < self._floor_mv:
            v_oc_mv = self._floor_mv
        mv = v_oc_mv - self._r_int_ohm * self.current_a * 1000.0 - self.dip_mv
        return mv * 1e-3 if mv > 0.0 else 0.0

    def draw(self, motor_power_w: float, battery_v: float) -> None:
        """One 4 ms tick of the brick's idle current plus the motors' power at battery_v [V] (braking gives back)."""
        current_a = self._idle_a
        if battery_v > 0.1:
            current_a += motor_power_w / battery_v
        self.current_a = current_a
        charge = self.charge_mah + current_a * (TICK_S / 3.6)
        self.charge_mah = charge if charge > 0.0 else 0.0
