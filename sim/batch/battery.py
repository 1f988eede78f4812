"""The NXT battery of N members as float64 arrays: plant.battery.Battery's terminal voltage and charge, by the C engine (vk_battery_*)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from core.timebase import TICK_S
from plant.battery import BatteryConfig
from sim.batch.ckernel import ArrayStruct

CHARGE_PER_A = TICK_S / 3.6
_CONFIG = ("initial_mv", "drop_mv_per_mah", "floor_mv", "r_int_ohm", "idle_a")
STATE = ("charge_mah", "current_a", "dip_mv")


class VectorBattery:
    """Each member's charge drawn, current and dip fault; terminal_v() is what its motors and ADC see."""

    def __init__(self, configs: Sequence[BatteryConfig], kernel) -> None:
        self.initial_mv = np.array([c.initial_mv for c in configs], dtype=np.float64)
        self.drop_mv_per_mah = np.array([c.drop_mv_per_mah for c in configs], dtype=np.float64)
        self.floor_mv = np.array([c.floor_mv for c in configs], dtype=np.float64)
        self.r_int_ohm = np.array([c.internal_resistance_ohm for c in configs], dtype=np.float64)
        self.idle_a = np.array([c.idle_current_ma * 1e-3 for c in configs], dtype=np.float64)
        self.charge_mah = np.zeros(len(configs), dtype=np.float64)
        self.current_a = self.idle_a.copy()
        self.dip_mv = np.zeros(len(configs), dtype=np.float64)
        self._terminal_v: np.ndarray | None = None  # until the charge, current or a dip changes
        self.kernel = kernel
        self._c = ArrayStruct(kernel.ffi, "vk_battery", [(name, self, name, "float64") for name in _CONFIG + STATE])

    def set_dip(self, i: int, dip_mv: float) -> None:
        """Member i's terminal voltage is dip_mv lower until set back to 0."""
        self.dip_mv[i] = dip_mv
        self._terminal_v = None

    def keep(self, keep: np.ndarray) -> None:
        """Only the members where keep is True remain."""
        for name in _CONFIG + STATE:
            setattr(self, name, getattr(self, name)[keep])
        self._terminal_v = None

    def c_struct(self, n: int):
        """The vk_battery over the current arrays."""
        return self._c.get(n)

    def drawn(self) -> None:
        """The charge and current were changed in C (vk_run_ticks): the terminal voltage is to be computed again."""
        self._terminal_v = None

    def terminal_v(self) -> np.ndarray:
        """Battery.terminal_v() of every member [V] (computed once per state; read-only)."""
        if self._terminal_v is not None:
            return self._terminal_v
        tv = np.empty(len(self.initial_mv), dtype=np.float64)
        self.kernel.lib.vk_battery_terminal_v(self._c.get(len(tv)), self.kernel.ffi.from_buffer("double[]", tv))
        self._terminal_v = tv
        return tv

    def draw(self, motor_power_w: np.ndarray, battery_v: np.ndarray) -> None:
        """Battery.draw() of every member: one tick of idle current plus the motors' power at battery_v."""
        ffi = self.kernel.ffi
        self.kernel.lib.vk_battery_draw(self._c.get(len(self.initial_mv)), CHARGE_PER_A,
                                        ffi.from_buffer("double[]", np.ascontiguousarray(motor_power_w, dtype=np.float64)),
                                        ffi.from_buffer("double[]", np.ascontiguousarray(battery_v, dtype=np.float64)))
        self._terminal_v = None
