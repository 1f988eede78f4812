"""Why int64 is enough for the C firmware: the largest magnitude of every product and sum on its per-tick path, from the
config limits.

firmware_py computes in Python ints (unbounded); firmware_c in int64, where signed overflow is undefined. They agree
exactly as long as no intermediate leaves int64. `worst_cases()` bounds each one from the inputs' declared ranges
(SensorSample / DriveCommand fields), the int32 declared ranges of the tracked values the step multiplies, and the
largest constants FirmwareConfig accepts (FixedGains: every constant fits int32; |k_f|, |k_i| <= 1e4; 1 - a_r,
1 - a_d <= 1; k_thetadot <= 7.9; k_phidot <= 1000; battery ceiling <= 20000 mV): all are below 2^63
(tests/test_firmware_c_bounds.py checks it). The exceptions are the two int64 accumulators e_q32 and theta_ref_q32
(declared +-2^63) and the rounding of a value near int64's end: firmware_c adds and rounds those through
nxf_add_checked and nxf_rshr (nxf_arith.h), which saturate exactly as the unbounded Python ints do.
"""

from __future__ import annotations

I32 = 1 << 31  # |int32| <= 2^31


def largest_constants() -> dict[str, int]:
    """The largest |FixedGains field| a valid FirmwareConfig can give (to_fixed refuses anything beyond int32)."""
    q = lambda value, bits: int(round(value * (1 << bits)))  # noqa: E731
    return {
        "gain_q16": q(1e4, 16),  # k_f[i], k_i
        "rdot_per_cmd_q28": q(7.9 / 100, 28),
        "one_minus_a_q30": 1 << 30,
        "thetadot_gain_q20": q(1.0 / 0.004, 20),  # (1 - a_d) / dt with a_d = 0
        "deg2rad_q30": q(0.018, 30),
        "psi_per_count_tick_q36": q(0.018 * 0.004, 36),
        "dt_q34": q(0.004, 34),
        "dt_q36": q(0.004, 36),
        "turn_per_cmd_q16": q(10.0, 16),
        "int32_constant": I32,  # drift_rate_k, drift_psi_k, drift_rate_lpf_k, drift_ramp_k, battery_k, battery_gain: to_fixed's int32 check
        "drift_rate_clip_q20": 1023 << 20,
        "drift_limit_q50": 1 << 42,
        "battery_ceiling_q16": 20000 << 16,
    }


def worst_cases() -> dict[str, int]:
    """{expression: largest |value|} of every int64 intermediate of one tick (inputs within their declared ranges)."""
    c = largest_constants()
    k = c["int32_constant"]
    gyro_q20 = 1023 << 20
    rate = gyro_q20 + (1023 << 20)  # (gyro << 20) - offset, offset in 0..1023 << 20
    cmd = 100
    return {
        "r_dot: (fwd x rdot_per_cmd - r) x (1 - a_r)": (cmd * c["rdot_per_cmd_q28"] + I32) * c["one_minus_a_q30"] + (1 << 29),
        "theta: (motor_l + motor_r) x deg2rad": 2 * I32 * c["deg2rad_q30"] + (1 << 14),
        "theta_dot: (theta - lpf) x (1 - a_d) / dt": 2 * I32 * c["thetadot_gain_q20"] + (1 << 19),
        "lpf: (theta - lpf) x (1 - a_d)": 2 * I32 * c["one_minus_a_q30"] + (1 << 29),
        "psi_dot: rate x deg2rad": rate * c["deg2rad_q30"] + (1 << 33),
        "psi: rate x deg2rad dt": rate * c["psi_per_count_tick_q36"] + (1 << 31),
        "v_demand: k_i e16 + k_f0 terr - k_f1 psi16 + k_f2 (r_dot16 - theta_dot) - k_f3 psi_dot":
            c["gain_q16"] * (I32 + I32 + (I32 >> 8) + (I32 >> 12) + I32 + I32),
        "u: v_demand x 100 + vmax / 2": (1 << 55) * 100 + I32,
        "pwm: u + turn": I32 + cmd * c["turn_per_cmd_q16"],
        "e: terr x dt_q36": I32 * c["dt_q36"] + (1 << 19),
        "theta_ref: r_dot x dt_q34": I32 * c["dt_q34"] + (1 << 29),
        "encoders: new - old + 2^31": 2 * I32 + I32,
        "rate_lpf: ((gyro << 20) - offset - rate_lpf) x k": (rate + rate) * k + (1 << 29),
        "drift inc: clip(rate_lpf) k_rate + psi k_psi + drift + remainder":
            c["drift_rate_clip_q20"] * k + I32 * k + c["drift_limit_q50"] + (1 << 29) + (1 << 29),
        "drift rate: psi x k_ramp": I32 * k + (1 << 9),
        "stand-up watch: rate x deg2rad dt": rate * c["psi_per_count_tick_q36"] + (1 << 31),
        "battery: (x - b) x k": (c["battery_ceiling_q16"] + I32) * k + (1 << 29),
        "vmax: b x battery_gain": I32 * k + (1 << 29),
        "calibration: (sum << 21) + n": ((5000 * 1023) << 21) + 5000,
    }
