"""Configuration time: the float constants of FirmwareConfig converted once to fixed-point integers.

Each constant is rounded to nearest at the Q format named in its field; the
per-tick code only ever sees these integers. Q formats are documented in
docs/firmware.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from core.errors import ConfigError
from core.timebase import TICK_S, TICKS_PER_S
from firmware_py.config import FirmwareConfig

I32_MAX = 2**31 - 1


def to_fixed(value: float, q: int, name: str) -> int:
    """round(value * 2**q), which must fit a signed 32-bit word."""
    v = int(round(value * (1 << q)))
    if not -I32_MAX - 1 <= v <= I32_MAX:
        raise ConfigError(f"firmware constant {name} = {value!r} does not fit int32 at Q{q}")
    return v


def seconds_to_ticks(seconds: float) -> int:
    """A duration in whole 4 ms ticks (at least 1)."""
    return max(1, int(round(seconds * TICKS_PER_S)))


@dataclass(frozen=True, slots=True)
class FixedGains:
    """Every gain, coefficient and threshold the per-tick code uses, as integers (suffix = Q format / unit)."""

    kf0_q16: int  # V/rad
    kf1_q16: int  # V/rad
    kf2_q16: int  # V s/rad
    kf3_q16: int  # V s/rad
    ki_q16: int  # V/(rad s)
    turn_per_cmd_q16: int  # % PWM per turn-command percent: k_phidot / 100
    rdot_per_cmd_q28: int  # rad/s per forward-command percent: k_thetadot / 100
    one_minus_ar_q30: int  # 1 - a_r
    one_minus_ad_q30: int  # 1 - a_d
    thetadot_gain_q20: int  # (1 - a_d) / dt [1/s]: theta_dot = (theta - lpf[k-1]) * this
    deg2rad_q30: int  # rad per degree
    psi_per_count_tick_q36: int  # deg2rad * dt: rad per (count x tick)
    dt_q34: int  # dt [s]
    dt_q36: int  # dt [s]
    battery_gain_q30: int  # V per mV
    battery_offset_q16: int  # V
    battery_k_q30: int  # battery low-pass coefficient per supervisor run
    drift_rate_k_q30: int  # dt / drift_tau_s (0 = off)
    drift_rate_clip_q20: int  # counts, Q20
    drift_rate_lpf_k_q30: int  # low-pass coefficient of the rate term's input, dt / drift_rate_filter_s (1 = unfiltered)
    drift_psi_k_q30: int  # counts(Q20) per psi(Q24) per tick, scaled by 2**30: dt / (deg2rad * T^2) / 16
    drift_hold_rdot_q28: int  # |commanded speed - r_dot| beyond which the tracking holds [rad/s, Q28]
    drift_hold_max_ticks: int  # longest continuous hold, 0 = never hold
    drift_ramp_k_q36: int  # drift-rate (Q50 counts per tick) change per psi(Q24) per tick, scaled by 2**10: dt^2 / (deg2rad * S^3) * 2**36
    battery_floor_mv: int
    battery_ceiling_mv: int
    battery_cutoff_mv: int
    battery_cutoff_runs: int  # supervisor runs below the cutoff before STOPPED
    calib_window_ticks: int
    calib_max_spread_counts: int
    fall_psi_q24: int
    fall_saturation_ticks: int
    standup_rotation_q24: int
    standup_still_q20: int  # |gyro - offset| in counts, Q20
    standup_still_ticks: int
    stale_max_ticks: int
    supervisor_period_ticks: int
    balance_deadline_us: int
    supervisor_deadline_us: int

    @classmethod
    def from_config(cls, cfg: FirmwareConfig) -> FixedGains:
        """Convert the published floats to fixed point, once, at configuration time."""
        kf = cfg.k_f
        deg = cfg.deg2rad
        rad_per_deg = 3.141592653589793 / 180.0
        sup_dt = cfg.supervisor_period_ticks * TICK_S
        drift_rate_k = 0.0 if cfg.drift_tau_s == 0 else TICK_S / cfg.drift_tau_s
        drift_psi_k = 0.0 if cfg.drift_psi_tau_s == 0 else TICK_S / (deg * cfg.drift_psi_tau_s**2) / 16.0
        drift_ramp_k = 0.0 if cfg.drift_ramp_tau_s == 0 else TICK_S * TICK_S / (deg * cfg.drift_ramp_tau_s**3)
        return cls(
            kf0_q16=to_fixed(kf[0], 16, "k_f[0]"),
            kf1_q16=to_fixed(kf[1], 16, "k_f[1]"),
            kf2_q16=to_fixed(kf[2], 16, "k_f[2]"),
            kf3_q16=to_fixed(kf[3], 16, "k_f[3]"),
            ki_q16=to_fixed(cfg.k_i, 16, "k_i"),
            turn_per_cmd_q16=to_fixed(cfg.k_phidot / 100.0, 16, "k_phidot"),
            rdot_per_cmd_q28=to_fixed(cfg.k_thetadot / 100.0, 28, "k_thetadot"),
            one_minus_ar_q30=to_fixed(1.0 - cfg.a_r, 30, "a_r"),
            one_minus_ad_q30=to_fixed(1.0 - cfg.a_d, 30, "a_d"),
            thetadot_gain_q20=to_fixed((1.0 - cfg.a_d) / TICK_S, 20, "a_d"),
            deg2rad_q30=to_fixed(deg, 30, "deg2rad"),
            psi_per_count_tick_q36=to_fixed(deg * TICK_S, 36, "deg2rad*dt"),
            dt_q34=to_fixed(TICK_S, 34, "dt"),
            dt_q36=to_fixed(TICK_S, 36, "dt"),
            battery_gain_q30=to_fixed(cfg.battery_gain, 30, "battery_gain"),
            battery_offset_q16=to_fixed(cfg.battery_offset, 16, "battery_offset"),
            battery_k_q30=to_fixed(min(1.0, sup_dt / cfg.battery_filter_tau_s), 30, "battery_filter_tau_s"),
            drift_rate_k_q30=to_fixed(drift_rate_k, 30, "drift_tau_s"),
            drift_rate_clip_q20=cfg.drift_rate_clip_counts << 20,
            drift_rate_lpf_k_q30=to_fixed(min(1.0, TICK_S / cfg.drift_rate_filter_s) if cfg.drift_rate_filter_s > 0 else 1.0, 30,
                                          "drift_rate_filter_s"),
            drift_psi_k_q30=to_fixed(drift_psi_k, 30, "drift_psi_tau_s"),
            drift_hold_rdot_q28=to_fixed(cfg.drift_hold_rdot_rad_s, 28, "drift_hold_rdot_rad_s"),
            drift_hold_max_ticks=0 if cfg.drift_hold_rdot_rad_s == 0 else int(round(cfg.drift_hold_max_s * TICKS_PER_S)),
            drift_ramp_k_q36=to_fixed(drift_ramp_k, 36, "drift_ramp_tau_s"),
            battery_floor_mv=cfg.battery_floor_mv,
            battery_ceiling_mv=cfg.battery_ceiling_mv,
            battery_cutoff_mv=cfg.battery_cutoff_mv,
            battery_cutoff_runs=max(1, int(round(cfg.battery_cutoff_s / sup_dt))),
            calib_window_ticks=cfg.calib_window_ticks,
            calib_max_spread_counts=cfg.calib_max_spread_counts,
            fall_psi_q24=to_fixed(cfg.fall_psi_deg * rad_per_deg, 24, "fall_psi_deg"),
            fall_saturation_ticks=seconds_to_ticks(cfg.fall_saturation_s),
            standup_rotation_q24=to_fixed(cfg.standup_rotation_deg * rad_per_deg, 24, "standup_rotation_deg"),
            standup_still_q20=cfg.standup_still_counts << 20,
            standup_still_ticks=seconds_to_ticks(cfg.standup_still_s),
            stale_max_ticks=int(round(cfg.stale_max_s * TICKS_PER_S)),
            supervisor_period_ticks=cfg.supervisor_period_ticks,
            balance_deadline_us=cfg.balance_deadline_us,
            supervisor_deadline_us=cfg.supervisor_deadline_us,
        )
