"""The balancing tick of N firmware instances: Encoders.unwrap, BalanceCore.step, DriftTracker.update, the fall checks.

`step` is one straight-line pass over all members (the mask only decides
what is committed). It first runs optimistic: nothing clamped, every
tracked value written to its row of the scratch block `f.rows`; one 2-D
reduction then says whether any value left its declared range. Only then
(rare) is the pass run again with each value saturated inline, exactly as
firmware_py does. The first value out of range is computed from in-range
inputs, so it is exact and the check cannot miss it (sweep/vector/bounds.py
proves every product of in-range inputs fits int64).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from firmware_py.device_status import GYRO_FAULT, MOTORS_DISABLED
from sweep.vector import modes
from sweep.vector import ranges as rows

if TYPE_CHECKING:
    from sweep.vector.firmware import VectorFirmware

PWM_FULL_Q16 = 100 << 16
_MASK32 = (1 << 32) - 1


def balance(f: VectorFirmware, m: np.ndarray | bool, bits: np.ndarray | None, gyro: np.ndarray, enc_l: np.ndarray, enc_r: np.ndarray,
            fwd: np.ndarray, turn: np.ndarray, pwm_l: np.ndarray, pwm_r: np.ndarray, tick: int) -> None:
    """The balancing members' tick (m: True for all): state, ranges, PWM into pwm_l/pwm_r, fall events."""
    if bits is None:
        off = drift_ok = None
    else:
        off = (bits & MOTORS_DISABLED) != 0
        drift_ok = ~off & ((bits & GYRO_FAULT) == 0)
        if not off.any():
            off = None
    out = _pass(f, m, off, drift_ok, gyro, enc_l, enc_r, fwd, turn, careful=False)
    if out is None:
        out = _pass(f, m, off, drift_ok, gyro, enc_l, enc_r, fwd, turn, careful=True)
    _commit(f, m, off, drift_ok, out, pwm_l, pwm_r, tick)


def _pass(f: VectorFirmware, m, off, drift_ok, gyro, enc_l, enc_r, fwd, turn, careful: bool):
    """One pass over every member; None if optimistic and some value left its declared range."""
    p = f.p
    tr = f.ranges
    V = f.rows
    core_m = m
    offset_m = m if drift_ok is None else (drift_ok if m is True else m & drift_ok)

    def lim(row: int, v: np.ndarray, where=core_m) -> np.ndarray:
        if careful:
            v = tr.clamp(row, v, where)
        V[row] = v
        return v

    # Encoders.unwrap
    ml = lim(rows.MOTOR_L, f.motor_l + (((enc_l - f.enc_l + (1 << 31)) & _MASK32) - (1 << 31)))
    mr = lim(rows.MOTOR_R, f.motor_r + (((enc_r - f.enc_r + (1 << 31)) & _MASK32) - (1 << 31)))
    # BalanceCore.step
    r0 = f.r_dot
    r = lim(rows.R_DOT, r0 + ((((fwd * p.rdot_per_cmd_q28) - r0) * p.one_minus_ar_q30 + (1 << 29)) >> 30))
    psi0 = f.psi
    psi16 = (psi0 + (1 << 7)) >> 8
    th = lim(rows.THETA, (((ml + mr) * p.deg2rad_q30 + (1 << 14)) >> 15) + psi16)
    lpf0 = f.lpf
    d = th - lpf0
    thd = lim(rows.THETA_DOT, (d * p.thetadot_gain_q20 + (1 << 19)) >> 20)
    lpf = lim(rows.LPF, lpf0 + ((d * p.one_minus_ad_q30 + (1 << 29)) >> 30))
    offset0 = f.offset
    rate = lim(rows.RATE, (gyro << 20) - offset0)
    psid = lim(rows.PSI_DOT, (rate * p.deg2rad_q30 + (1 << 33)) >> 34)
    tref0 = f.theta_ref
    terr = lim(rows.THETA_ERR, ((tref0 + (1 << 15)) >> 16) - th)
    e0 = f.e
    e16 = lim(rows.E16, (e0 + (1 << 15)) >> 16)
    acc = p.ki_q16 * e16
    acc += p.kf0_q16 * terr
    acc -= p.kf1_q16 * psi16
    acc += p.kf2_q16 * (((r + (1 << 11)) >> 12) - thd)
    acc -= p.kf3_q16 * psid
    acc = lim(rows.ACC, acc)
    n = acc * 100
    vmax = f.vmax
    q = (np.abs(n) + (vmax >> 1)) // vmax
    u = lim(rows.U, np.negative(q, out=q, where=n < 0))
    tt = turn * p.turn_per_cmd_q16
    pl = np.clip(u + tt, -PWM_FULL_Q16, PWM_FULL_Q16)
    pr = np.clip(u - tt, -PWM_FULL_Q16, PWM_FULL_Q16)
    pwm_l = (pl + ((pl >> 63) & 0xFFFF)) >> 16  # truncation toward zero
    pwm_r = (pr + ((pr >> 63) & 0xFFFF)) >> 16
    e = lim(rows.E, e0 + ((terr * p.dt_q36 + (1 << 19)) >> 20))
    tref = lim(rows.THETA_REF, tref0 + ((r * p.dt_q34 + (1 << 29)) >> 30))
    psi = lim(rows.PSI, psi0 + ((rate * p.psi_per_count_tick_q36 + (1 << 31)) >> 32))
    # DriftTracker.update (committed for offset_m only)
    rl = f.rate_lpf + (((((gyro << 20) - offset0) - f.rate_lpf) * p.drift_rate_lpf_k_q30 + (1 << 29)) >> 30)
    dref = fwd * p.rdot_per_cmd_q28 - r
    accelerating = np.abs(dref) > p.drift_hold_rdot_q28
    ht = f.hold_ticks
    hmax = p.drift_hold_max_ticks
    ht = np.where(accelerating, np.where(ht <= hmax, ht + 1, ht), 0)
    hold = accelerating & (ht <= hmax)
    clip = p.drift_rate_clip_q20
    dq0 = f.drift
    track = ~hold
    inc = np.clip(rl, -clip, clip) * p.drift_rate_k_q30
    inc += psi * p.drift_psi_k_q30
    inc *= track
    inc += dq0
    inc += f.rem
    drift_m = track if offset_m is True else track & offset_m
    dq = lim(rows.DRIFT, dq0 + ((psi * p.drift_ramp_k_q36 + (1 << 9)) >> 10), drift_m)
    dq = np.where(hold, dq0, dq)
    step = (inc + (1 << 29)) >> 30
    rem = inc - (step << 30)
    offset = lim(rows.OFFSET, offset0 + step, offset_m)
    if not careful and ((V.max(axis=1, keepdims=True) > tr.hi_col[: rows.BALANCE_ROWS]).any()
                        or (V.min(axis=1, keepdims=True) < tr.lo_col[: rows.BALANCE_ROWS]).any()):
        return None
    return ml, mr, r, th, thd, lpf, psid, e, tref, psi, u, pwm_l, pwm_r, rl, ht, dq, rem, offset, hold, drift_m, offset_m


def _commit(f: VectorFirmware, m, off, drift_ok, out, pwm_l_out, pwm_r_out, tick: int) -> None:
    """Store the pass's results for the members it ran for, widen their seen ranges, run the fall checks."""
    ml, mr, r, th, thd, lpf, psid, e, tref, psi, u, pwm_l, pwm_r, rl, ht, dq, rem, offset, hold, drift_m, offset_m = out
    p = f.p
    tr = f.ranges
    V = f.rows
    s = rows.STEP_ROWS
    np.minimum(tr.mn[:s], V[:s], out=tr.mn[:s], where=m)
    np.maximum(tr.mx[:s], V[:s], out=tr.mx[:s], where=m)
    tr.seen(rows.OFFSET, offset, offset_m)
    tr.seen(rows.DRIFT, dq, drift_m)
    if off is not None:  # motors disabled: integrator, drive reference and speed reference frozen, PWM 0
        keep = ~off
        e = np.where(keep, e, f.e)
        tref = np.where(keep, tref, f.theta_ref)
        r = np.where(keep, r, f.r_dot)
    for name, value in (("motor_l", ml), ("motor_r", mr), ("r_dot", r), ("theta", th), ("theta_dot", thd), ("lpf", lpf),
                        ("psi_dot", psid), ("e", e), ("theta_ref", tref), ("psi", psi), ("u", u)):
        np.copyto(getattr(f, name), value, where=m)
    for name, value in (("rate_lpf", rl), ("hold_ticks", ht), ("drift", dq), ("rem", rem), ("offset", offset)):
        np.copyto(getattr(f, name), value, where=offset_m)
    # fall checks
    tilted = np.abs(psi) > p.fall_psi_q24
    saturated = (u >= PWM_FULL_Q16) | (u <= -PWM_FULL_Q16)
    saturated &= ~tilted
    if off is not None:
        saturated &= ~off
    sat_run = np.where(tilted, f.sat_run, np.where(saturated, f.sat_run + 1, 0))
    np.copyto(f.sat_run, sat_run, where=m)
    gave_up = saturated & (sat_run >= p.fall_saturation_ticks)
    stopped = tilted | gave_up
    if off is not None:
        stopped |= off
    if m is not True:
        stopped |= ~m
        tilted &= m
        gave_up &= m
    np.copyto(pwm_l_out, pwm_l)
    np.copyto(pwm_r_out, pwm_r)
    if stopped.any():
        pwm_l_out[stopped] = 0
        pwm_r_out[stopped] = 0
        if tilted.any():
            modes.fall(f, tilted, tick, "pitch estimate beyond fall_psi_deg")
        if gave_up.any():
            modes.fall(f, gave_up, tick, "balancing PWM demand saturated for fall_saturation_s")
