"""The float reference of exactly the firmware's algorithm, for tests and comparison only.

Same balancer (facts section 1, written as the original float C), same
sensor processing (calibration, drift tracking, battery filter), same mode
machine and thresholds as firmware_py.firmware, in double precision. The
firmware's run-time path never imports this module.
"""

from __future__ import annotations

import math

from core.records import DriveCommand, Mode, SensorSample, StatusFlag
from core.timebase import TICK_S, TICKS_PER_S
from firmware_py.config import FirmwareConfig
from firmware_py.gains import seconds_to_ticks

_WRAP = 1 << 32
_HALF = 1 << 31


class FloatBalancerCore:
    """balance_control's state and step in floats (the original's algorithm)."""

    def __init__(self, cfg: FirmwareConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        """All state to zero."""
        self.r_dot = self.theta_ref = self.psi = self.theta_lpf = self.e = 0.0
        self.theta = self.theta_dot = self.psi_dot = self.u = 0.0

    def step(self, cmd_forward: float, cmd_turn: float, gyro: float, gyro_offset: float, theta_m_l: float, theta_m_r: float,
             vmax_v: float) -> tuple[int, int]:
        """One step; vmax_v = BATTERY_GAIN x battery - BATTERY_OFFSET."""
        c = self.cfg
        d2r = c.deg2rad
        r_dot = (cmd_forward / 100.0) * c.k_thetadot * (1.0 - c.a_r) + c.a_r * self.r_dot
        theta = ((d2r * theta_m_l + self.psi) + (d2r * theta_m_r + self.psi)) / 2.0
        lpf = (1.0 - c.a_d) * theta + c.a_d * self.theta_lpf
        theta_dot = (lpf - self.theta_lpf) / TICK_S
        psi_dot = d2r * (gyro - gyro_offset)
        kf = c.k_f
        v = (
            c.k_i * self.e
            + kf[0] * (self.theta_ref - theta)
            + kf[1] * (0.0 - self.psi)
            + kf[2] * (r_dot - theta_dot)
            + kf[3] * (0.0 - psi_dot)
        )
        u = v / vmax_v * 100.0
        turn = (cmd_turn / 100.0) * c.k_phidot
        pwm_l = math.trunc(min(100.0, max(-100.0, u + turn)))
        pwm_r = math.trunc(min(100.0, max(-100.0, u - turn)))
        self.e += TICK_S * (self.theta_ref - theta)
        self.theta_ref += TICK_S * r_dot
        self.psi += TICK_S * psi_dot
        self.r_dot, self.theta_lpf = r_dot, lpf
        self.theta, self.theta_dot, self.psi_dot, self.u = theta, theta_dot, psi_dot, u
        return pwm_l, pwm_r


def vmax_of(cfg: FirmwareConfig, battery_mv: float) -> float:
    """Vmax [V] from a battery reading clamped to floor..ceiling."""
    mv = min(max(battery_mv, cfg.battery_floor_mv), cfg.battery_ceiling_mv)
    return cfg.battery_gain * mv - cfg.battery_offset


class FloatBalancer:
    """Float counterpart of firmware_py.balancer.Balancer (same encoder unwrapping and battery clamp)."""

    def __init__(self, config: FirmwareConfig | None = None) -> None:
        self.cfg = config or FirmwareConfig()
        self.core = FloatBalancerCore(self.cfg)
        self.reset()

    def reset(self) -> None:
        """All state to zero."""
        self.core.reset()
        self._started = False
        self._last_l = self._last_r = self._mot_l = self._mot_r = 0

    def control(self, cmd_forward: int, cmd_turn: int, gyro: int, gyro_offset: int, theta_m_l: int, theta_m_r: int,
                battery_mv: int) -> tuple[int, int]:
        """Same meaning as Balancer.control, in floats."""
        if self._started:
            self._mot_l += ((theta_m_l - self._last_l + _HALF) % _WRAP) - _HALF
            self._mot_r += ((theta_m_r - self._last_r + _HALF) % _WRAP) - _HALF
        else:
            self._mot_l, self._mot_r, self._started = theta_m_l, theta_m_r, True
        self._last_l, self._last_r = theta_m_l, theta_m_r
        return self.core.step(cmd_forward, cmd_turn, gyro, gyro_offset, self._mot_l, self._mot_r, vmax_of(self.cfg, battery_mv))


class FloatFirmware:
    """Float counterpart of firmware_py.firmware.Firmware's balance and supervisor tasks and mode machine."""

    def __init__(self, config: FirmwareConfig | None = None) -> None:
        c = self.cfg = config or FirmwareConfig()
        self.core = FloatBalancerCore(c)
        rad = math.pi / 180.0
        sup_dt = c.supervisor_period_ticks * TICK_S
        self.k_rate = 0.0 if c.drift_tau_s == 0 else TICK_S / c.drift_tau_s
        self.k_psi = 0.0 if c.drift_psi_tau_s == 0 else TICK_S / (c.deg2rad * c.drift_psi_tau_s**2)
        self.k_ramp = 0.0 if c.drift_ramp_tau_s == 0 else TICK_S * TICK_S / (c.deg2rad * c.drift_ramp_tau_s**3)
        self.hold_max = 0 if c.drift_hold_rdot_rad_s == 0 else int(round(c.drift_hold_max_s * TICKS_PER_S))
        self.hold_run = 0
        self.k_rate_lpf = 1.0 if c.drift_rate_filter_s == 0 else min(1.0, TICK_S / c.drift_rate_filter_s)
        self.k_batt = min(1.0, sup_dt / c.battery_filter_tau_s)
        self.cutoff_runs = max(1, int(round(c.battery_cutoff_s / sup_dt)))
        self.fall_psi = c.fall_psi_deg * rad
        self.fall_sat_ticks = seconds_to_ticks(c.fall_saturation_s)
        self.rotation = c.standup_rotation_deg * rad
        self.still_ticks = seconds_to_ticks(c.standup_still_s)
        self.stale_max = int(round(c.stale_max_s * TICKS_PER_S))
        self.mode = Mode.CALIBRATING
        self.tick = 0
        self.offset = 0.0
        self.rate_lpf = 0.0
        self.drift = 0.0
        self.cal_offset = 0.0
        self.enc_l = self.enc_r = 0
        self.mot_l = self.mot_r = 0
        self.battery_mv = 0.0
        self.vmax = 1.0
        self.low_runs = self.sat_run = self.still_run = 0
        self.at_rest = self.rotated = False
        self.rest_psi = 0.0
        self.stale_run = 0
        self.cal_n = self.cal_sum = self.cal_min = self.cal_max = 0
        self.cal_restarts = 0
        self.transitions: list[tuple[int, Mode, Mode]] = []

    def _go(self, mode: Mode) -> None:
        self.transitions.append((self.tick, self.mode, mode))
        self.mode = mode

    def step(self, s: SensorSample, cmd: DriveCommand) -> tuple[int, int]:
        """One 4 ms tick on the given sample and command -> (pwm_l, pwm_r)."""
        c = self.cfg
        core = self.core
        pwm = (0, 0)
        stale = s.status & StatusFlag.LINK_STALE
        if stale:
            self.stale_run += 1
            if self.mode == Mode.CALIBRATING:
                self.cal_n = 0
            self.still_run = 0
        else:
            if self.stale_run:
                run, self.stale_run = self.stale_run, 0
                if self.mode == Mode.BALANCING and (run > self.stale_max or abs(core.psi) > self.fall_psi):
                    self._fall()
            gyro = s.gyro_adc
            if self.mode == Mode.BALANCING:
                self.mot_l += ((s.enc_l_deg - self.enc_l + _HALF) % _WRAP) - _HALF
                self.mot_r += ((s.enc_r_deg - self.enc_r + _HALF) % _WRAP) - _HALF
                self.enc_l, self.enc_r = s.enc_l_deg, s.enc_r_deg
                pwm = core.step(cmd.forward, cmd.turn, gyro, self.offset, self.mot_l, self.mot_r, self.vmax)
                clip = c.drift_rate_clip_counts
                self.rate_lpf += (gyro - self.offset - self.rate_lpf) * self.k_rate_lpf
                if abs(cmd.forward / 100.0 * c.k_thetadot - core.r_dot) > c.drift_hold_rdot_rad_s:
                    self.hold_run = min(self.hold_run + 1, self.hold_max + 1)
                else:
                    self.hold_run = 0
                if 0 < self.hold_run <= self.hold_max:
                    self.offset += self.drift
                else:
                    self.offset += min(clip, max(-clip, self.rate_lpf)) * self.k_rate + core.psi * self.k_psi + self.drift
                    self.drift += core.psi * self.k_ramp
                if abs(core.psi) > self.fall_psi:
                    self._fall()
                    pwm = (0, 0)
                elif abs(core.u) >= 100.0:
                    self.sat_run += 1
                    if self.sat_run >= self.fall_sat_ticks:
                        self._fall()
                        pwm = (0, 0)
                else:
                    self.sat_run = 0
            else:
                self.enc_l, self.enc_r = s.enc_l_deg, s.enc_r_deg
                if self.mode == Mode.CALIBRATING:
                    self._calibrate(gyro)
                elif self.mode == Mode.FALLEN:
                    self._fallen(gyro)
        if self.tick % c.supervisor_period_ticks == 0:
            if not stale:
                self._supervise(s.battery_mv)
            if self.mode != Mode.BALANCING:
                pwm = (0, 0)
        self.tick += 1
        return pwm

    def _fall(self) -> None:
        self.still_run = 0
        self.at_rest = self.rotated = False
        self._go(Mode.FALLEN)

    def _calibrate(self, gyro: int) -> None:
        c = self.cfg
        if self.cal_n == 0:
            self.cal_n, self.cal_sum, self.cal_min, self.cal_max = 1, gyro, gyro, gyro
        else:
            self.cal_n += 1
            self.cal_sum += gyro
            self.cal_min = min(self.cal_min, gyro)
            self.cal_max = max(self.cal_max, gyro)
            if self.cal_max - self.cal_min > c.calib_max_spread_counts:
                self.cal_restarts += 1
                self.cal_n, self.cal_sum, self.cal_min, self.cal_max = 1, gyro, gyro, gyro
                return
        if self.cal_n >= c.calib_window_ticks:
            self.offset = self.cal_offset = self.cal_sum / self.cal_n
            self.cal_n = 0
            self.core.reset()
            self.rate_lpf = self.drift = 0.0
            self.hold_run = 0
            self.mot_l = self.mot_r = 0
            self.sat_run = 0
            self._go(Mode.BALANCING)

    def _fallen(self, gyro: int) -> None:
        c = self.cfg
        core = self.core
        rate = gyro - self.offset
        core.psi += TICK_S * c.deg2rad * rate
        if abs(rate) <= c.standup_still_counts:
            self.still_run += 1
        else:
            self.still_run = 0
        if self.still_run >= self.still_ticks:
            if self.rotated:
                self.cal_n = 0
                self._go(Mode.CALIBRATING)
            else:
                self.at_rest = True
                self.rest_psi = core.psi
        elif self.at_rest and abs(core.psi - self.rest_psi) >= self.rotation:
            self.rotated = True

    def _supervise(self, battery_mv: int) -> None:
        c = self.cfg
        mv = float(min(max(battery_mv, c.battery_floor_mv), c.battery_ceiling_mv))
        if self.battery_mv == 0.0:
            self.battery_mv = mv
        else:
            self.battery_mv += (mv - self.battery_mv) * self.k_batt
        self.vmax = c.battery_gain * self.battery_mv - c.battery_offset
        if self.battery_mv < c.battery_cutoff_mv:
            self.low_runs += 1
            if self.low_runs >= self.cutoff_runs and self.mode != Mode.STOPPED:
                self._go(Mode.STOPPED)
        else:
            self.low_runs = 0
