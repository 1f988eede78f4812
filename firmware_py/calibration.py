"""Gyro offset calibration: the mean of a window of readings from a still robot, restarted when it moves."""

from __future__ import annotations

from firmware_py.gains import FixedGains


class GyroCalibration:
    """The window in progress (count, sum, min, max) and what the calibrations so far found."""

    __slots__ = ("window_ticks", "max_spread_counts", "n", "sum", "min", "max", "restarts", "windows", "converged", "offset_q20")

    def __init__(self, gains: FixedGains) -> None:
        self.window_ticks = gains.calib_window_ticks
        self.max_spread_counts = gains.calib_max_spread_counts
        self.n = self.sum = self.min = self.max = 0
        self.restarts = 0
        self.windows = 0
        self.converged = False
        self.offset_q20 = 0

    def restart(self) -> None:
        """Drop the window in progress (stale link, stand-up): the next reading starts a new one."""
        self.n = 0

    def add(self, gyro: int) -> int | None:
        """One CALIBRATING tick's raw gyro count; returns the offset (Q20 counts, rounded) when a window completes, else None."""
        n = self.n
        if n == 0:
            self.n, self.sum, self.min, self.max = 1, gyro, gyro, gyro
            n = 1
        else:
            n += 1
            self.n = n
            self.sum += gyro
            if gyro < self.min:
                self.min = gyro
            elif gyro > self.max:
                self.max = gyro
            if self.max - self.min > self.max_spread_counts:
                self.restarts += 1
                self.n, self.sum, self.min, self.max = 1, gyro, gyro, gyro
                return None
        if n < self.window_ticks:
            return None
        offset = ((self.sum << 21) + n) // (2 * n)
        self.offset_q20 = offset
        self.windows += 1
        self.converged = True
        self.n = 0
        return offset
