"""The NXT battery of N members as float64 arrays: plant.battery.Battery's terminal voltage and charge, bit for bit."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from firmware_py.timebase import TICK_S
from plant.battery import BatteryConfig

_CHARGE_PER_A = TICK_S / 3.6
_CONFIG = ("initial_mv", "drop_mv_per_mah", "floor_mv", "r_int_ohm", "idle_a")
STATE = ("charge_mah", "current_a", "dip_mv")


class VectorBattery:
    """Each member's charge drawn, current and dip fault; terminal_v() is what its motors and ADC see."""

    def __init__(self, configs: Sequence[BatteryConfig]) -> None:
        self.initial_mv = np.array([c.initial_mv for c in configs], dtype=np.float64)
        self.drop_mv_per_mah = np.array([c.drop_mv_per_mah for c in configs], dtype=np.float64)
        self.floor_mv = np.array([c.floor_mv for c in configs], dtype=np.float64)
        self.r_int_ohm = np.array([c.internal_resistance_ohm for c in configs], dtype=np.float64)
        self.idle_a = np.array([c.idle_current_ma * 1e-3 for c in configs], dtype=np.float64)
        self.charge_mah = np.zeros(len(configs), dtype=np.float64)
        self.current_a = self.idle_a.copy()
        self.dip_mv = np.zeros(len(configs), dtype=np.float64)
        self._terminal_v: np.ndarray | None = None  # until the charge, current or a dip changes

    def set_dip(self, i: int, dip_mv: float) -> None:
        """Member i's terminal voltage is dip_mv lower until set back to 0."""
        self.dip_mv[i] = dip_mv
        self._terminal_v = None

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain."""
        for name in _CONFIG + STATE:
            setattr(self, name, getattr(self, name)[keep])
        self._terminal_v = None

    def terminal_v(self) -> np.ndarray:
        """Battery.terminal_v() of every member [V] (computed once per state; read-only)."""
        if self._terminal_v is not None:
            return self._terminal_v
        v_oc_mv = self.initial_mv - self.drop_mv_per_mah * self.charge_mah
        np.copyto(v_oc_mv, self.floor_mv, where=v_oc_mv < self.floor_mv)
        mv = v_oc_mv - self.r_int_ohm * self.current_a * 1000.0 - self.dip_mv
        self._terminal_v = np.where(mv > 0.0, mv * 1e-3, 0.0)
        return self._terminal_v

    def draw(self, motor_power_w: np.ndarray, battery_v: np.ndarray) -> None:
        """Battery.draw() of every member: one tick of idle current plus the motors' power at battery_v."""
        on = battery_v > 0.1
        current_a = np.where(on, self.idle_a + motor_power_w / np.where(on, battery_v, 1.0), self.idle_a)
        self.current_a = current_a
        self._terminal_v = None
        charge = self.charge_mah + current_a * _CHARGE_PER_A
        self.charge_mah = np.where(charge > 0.0, charge, 0.0)
