"""The ET Robocon / nxtOSEK entry point: balance_control with integer arguments, in fixed point.

`Balancer().control(...)` means what nxtOSEK's `balance_control(...)` means
(facts section 1), computed by the same fixed-point core the firmware runs.
"""

from __future__ import annotations

from firmware_py.config import FirmwareConfig
from firmware_py.core import BalanceCore, vmax_q16_of
from firmware_py.gains import FixedGains
from firmware_py.ranges import RangeTracker

_WRAP = 1 << 32
_HALF = 1 << 31


class Balancer:
    """balance_init()/balance_control() as one object; all arguments and results are Python ints."""

    __slots__ = ("gains", "tracker", "core", "_last_l", "_last_r", "_mot_l", "_mot_r", "_started", "_mot_l_slot", "_mot_r_slot")

    def __init__(self, config: FirmwareConfig | None = None) -> None:
        self.gains = FixedGains.from_config(config or FirmwareConfig())
        self.tracker = RangeTracker()
        self.core = BalanceCore(self.gains, self.tracker)
        self._mot_l_slot = self.tracker.add("motor_l_deg", "deg", 0)
        self._mot_r_slot = self.tracker.add("motor_r_deg", "deg", 0)
        self.reset()

    def reset(self) -> None:
        """balance_init(): all controller state to zero."""
        self.core.reset()
        self._started = False
        self._last_l = self._last_r = self._mot_l = self._mot_r = 0

    def control(self, cmd_forward: int, cmd_turn: int, gyro: int, gyro_offset: int, theta_m_l: int, theta_m_r: int,
                battery_mv: int) -> tuple[int, int]:
        """One 4 ms step: commands in %, gyro and offset in ADC counts, encoder counts in deg, battery in mV -> (pwm_l, pwm_r) in %.

        The encoder counts are the raw signed 32-bit counters: the first call
        takes them as they are, later calls add the difference modulo 2**32,
        so a counter wrapping from 2**31 - 1 to -2**31 is a 1 degree step.
        A battery reading outside floor..ceiling (config) is clamped.
        """
        if self._started:
            self._mot_l += ((theta_m_l - self._last_l + _HALF) % _WRAP) - _HALF
            self._mot_r += ((theta_m_r - self._last_r + _HALF) % _WRAP) - _HALF
        else:
            self._mot_l, self._mot_r, self._started = theta_m_l, theta_m_r, True
        self._last_l, self._last_r = theta_m_l, theta_m_r
        self._mot_l = self._mot_l_slot.track(self._mot_l)
        self._mot_r = self._mot_r_slot.track(self._mot_r)
        return self.core.step(
            cmd_forward, cmd_turn, gyro, gyro_offset << 20, self._mot_l, self._mot_r, vmax_q16_of(battery_mv, self.gains)
        )

    def range_report(self) -> dict[str, dict]:
        """Min/max/saturations of each fixed-point variable since construction."""
        return self.tracker.report()
