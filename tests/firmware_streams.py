"""Generated firmware input streams that reach the corners, for the back-to-back tests of firmware_py's twins (vector, C).

A stream is a list of segments, each holding its values for some ticks: the
gyro level with bounded noise (0 noise: a stuck gyro), encoder steps per tick
(with 32-bit wrap), the battery reading, status bits and the drive command.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from firmware_py.config import FirmwareConfig

FAST_CONFIG = dict(calib_window_ticks=16, standup_still_s=0.02, fall_saturation_s=0.05, stale_max_s=0.02, drift_hold_max_s=0.1)

configs = st.builds(
    lambda period, window, spread, scale, ki, stale, fall_deg, cutoff, hold, floor, ceiling, tau: FirmwareConfig(
        **{**FAST_CONFIG, "supervisor_period_ticks": period, "calib_window_ticks": window, "calib_max_spread_counts": spread,
           "k_f": tuple(scale * k for k in FirmwareConfig().k_f), "k_i": ki, "stale_max_s": stale, "fall_psi_deg": fall_deg,
           "battery_cutoff_mv": cutoff, "drift_hold_rdot_rad_s": hold, "battery_floor_mv": floor, "battery_ceiling_mv": ceiling,
           "battery_filter_tau_s": tau}),
    st.sampled_from([1, 3, 25]), st.sampled_from([16, 20]), st.sampled_from([0, 8, 200]), st.sampled_from([0.5, 1.0, 40.0, 300.0]),
    st.sampled_from([-0.44721, -1e4, 1e4]), st.sampled_from([0.0, 0.02, 0.1]), st.sampled_from([5.0, 45.0, 89.0]),
    st.sampled_from([0, 5800, 7000]), st.sampled_from([0.0, 0.5, 7.9]), st.sampled_from([5000, 5500]), st.sampled_from([9000, 12000]),
    st.sampled_from([0.1, 1.0]),
)

_GYRO = st.one_of(st.sampled_from([0, 1, 600, 1022, 1023]), st.integers(0, 1023))
_ENC_STEP = st.one_of(st.sampled_from([0, 1, -1, 2**31 - 1, -(2**31), 2**30]), st.integers(-2000, 2000))
_STATUS = st.one_of(st.just(0), st.sampled_from([1, 2, 4, 8, 16, 3, 9, 12, 15, 31]), st.integers(0, 255))
segment = st.tuples(
    st.integers(1, 80),  # ticks
    _GYRO, st.sampled_from([0, 1, 3, 50]),  # gyro level and noise amplitude (0: a stuck gyro)
    _ENC_STEP, _ENC_STEP,  # encoder steps per tick (32-bit wrap)
    st.one_of(st.sampled_from([0, 4999, 5000, 5799, 5800, 7000, 12000, 12001, 65535]), st.integers(0, 65535)),
    _STATUS,
    st.sampled_from([-100, -50, 0, 30, 100]), st.sampled_from([-100, 0, 40, 100]),
    st.sampled_from([0, 0, 0, 0, 1]),
)


def expand(segments, seed: int, start_enc: tuple[int, int] = (0, 0), period_us: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(sensors, commands) arrays of the segments; sensors' time_us steps by period_us (32-bit wrap; 0: always 0)."""
    rng = np.random.default_rng(seed)
    sensors, commands = [], []
    enc_l, enc_r = start_enc
    for ticks, gyro, noise, dl, dr, battery, status, fwd, turn, stop in segments:
        for _ in range(ticks):
            g = int(np.clip(gyro + rng.integers(-noise, noise + 1), 0, 1023))
            enc_l = (enc_l + dl + 2**31) % 2**32 - 2**31
            enc_r = (enc_r + dr + 2**31) % 2**32 - 2**31
            sensors.append((len(sensors) * period_us % 2**32, g, enc_l, enc_r, battery, status))
            commands.append((fwd, turn, stop))
    return np.array(sensors, dtype=np.int64), np.array(commands, dtype=np.int64)


def calm(ticks: int, gyro: int = 600) -> list:
    """A still gyro, no status: the firmware calibrates and balances first, so the later corners hit every mode."""
    return [(ticks, gyro, 0, 0, 0, 7500, 0, 0, 0, 0)]
