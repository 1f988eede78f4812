"""The balancing tick of N firmware instances: Encoders.unwrap, BalanceCore.step, DriftTracker.update, the fall checks.

The balancing state lives in one (BLOCK_ROWS, N) block (`f.block`, rows
0..16 numbered as the range tracker's); a pass computes the next state
into a second block (`f.work`) in place, one member per column, and the
commit swaps the two when every member balances (else a masked copy).
The pass first runs optimistic: nothing clamped; one 2-D reduction then
says whether any tracked value left its declared range. Only then (rare)
is it run again with each value saturated inline, as firmware_py does.
The first value out of range is computed from in-range inputs, so it is
exact and the check cannot miss it (sweep/vector/bounds.py shows every
product of in-range values fits int64).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from firmware_py.device_status import GYRO_FAULT, MOTORS_DISABLED
from sweep.vector import modes
from sweep.vector import ranges as rows
from sweep.vector.ranges import (ACC, DRIFT, E, E16, LPF, MOTOR_L, MOTOR_R, OFFSET, PSI, PSI_DOT, R_DOT, RATE, THETA, THETA_DOT, THETA_ERR,
                                 THETA_REF, U)

if TYPE_CHECKING:
    from sweep.vector.firmware import VectorFirmware

PWM_FULL_Q16 = 100 << 16
RATE_LPF, REM, HOLD = 17, 18, 19  # untracked drift tracker state
BLOCK_ROWS = 20
TEMP_ROWS = 5
# state attribute -> block row
BLOCK_STATE = (("psi", PSI), ("psi_dot", PSI_DOT), ("theta", THETA), ("lpf", LPF), ("theta_dot", THETA_DOT), ("r_dot", R_DOT),
               ("theta_ref", THETA_REF), ("e", E), ("u", U), ("motor_l", MOTOR_L), ("motor_r", MOTOR_R), ("offset", OFFSET),
               ("drift", DRIFT), ("rate_lpf", RATE_LPF), ("rem", REM), ("hold_ticks", HOLD))
DRIFT_ROWS = slice(OFFSET, BLOCK_ROWS)  # committed under the drift tracker's mask (offset, drift, rate_lpf, rem, hold)


def balance(f: VectorFirmware, m: np.ndarray | bool, bits: np.ndarray | None, gyro: np.ndarray, enc_l: np.ndarray, enc_r: np.ndarray,
            fwd: np.ndarray, turn: np.ndarray, pwm_l: np.ndarray, pwm_r: np.ndarray, tick: int) -> None:
    """The balancing members' tick (m: True for all): state, ranges, PWM into pwm_l/pwm_r, fall events."""
    if bits is None:
        off = None
        offset_m = m
    else:
        off = (bits & MOTORS_DISABLED) != 0
        offset_m = ~off & ((bits & GYRO_FAULT) == 0)
        if m is not True:
            offset_m &= m
        if not off.any():
            off = None
    in_range, hold = _pass(f, m, offset_m, gyro, enc_l, enc_r, fwd, turn, pwm_l, pwm_r, careful=False)
    if not in_range:
        _, hold = _pass(f, m, offset_m, gyro, enc_l, enc_r, fwd, turn, pwm_l, pwm_r, careful=True)
    _commit(f, m, off, offset_m, hold, pwm_l, pwm_r, tick)


def _drift_mask(offset_m, hold):
    if hold is None:
        return offset_m
    track = ~hold
    return track if offset_m is True else track & offset_m


def _pass(f: VectorFirmware, m, offset_m, gyro, enc_l, enc_r, fwd, turn, pwm_l, pwm_r, careful: bool):
    """One pass over every member into f.work and pwm_l/pwm_r: (all in range or careful, the drift hold mask or None if nobody holds)."""
    p = f.p
    tr = f.ranges
    S = f.block_rows
    W = f.work_rows
    t0, t1, t2, t3, t4 = f.temp_rows
    b0, b1, b2 = f.bool_rows
    fl = f.float_row

    def lim(row: int, where=m) -> None:
        if careful:
            W[row][...] = tr.clamp(row, W[row], where)

    # Encoders.unwrap
    step32 = f.int32_row
    for row, enc, last in ((MOTOR_L, enc_l, f.enc_l), (MOTOR_R, enc_r, f.enc_r)):
        np.subtract(enc, last, out=step32, casting="unsafe")  # int64 to int32 keeps the low 32 bits: the step modulo 2^32, signed
        np.add(S[row], step32, out=W[row])
        lim(row)
    ml, mr = W[MOTOR_L], W[MOTOR_R]
    # BalanceCore.step
    r0 = S[R_DOT]
    r = W[R_DOT]
    np.multiply(fwd, p.rdot_per_cmd_q28, out=r)
    r -= r0
    r *= p.one_minus_ar_q30
    r += 1 << 29
    r >>= 30
    r += r0
    lim(R_DOT)
    psi0 = S[PSI]
    psi16 = t0
    np.add(psi0, 1 << 7, out=psi16)
    psi16 >>= 8
    th = W[THETA]
    np.add(ml, mr, out=th)
    th *= p.deg2rad_q30
    th += 1 << 14
    th >>= 15
    th += psi16
    lim(THETA)
    d = t1
    np.subtract(th, S[LPF], out=d)
    thd = W[THETA_DOT]
    np.multiply(d, p.thetadot_gain_q20, out=thd)
    thd += 1 << 19
    thd >>= 20
    lim(THETA_DOT)
    lpf = W[LPF]
    np.multiply(d, p.one_minus_ad_q30, out=lpf)
    lpf += 1 << 29
    lpf >>= 30
    lpf += S[LPF]
    lim(LPF)
    rate_raw = t1  # (gyro << 20) - offset, as the drift tracker takes it
    np.left_shift(gyro, 20, out=rate_raw)
    rate_raw -= S[OFFSET]
    rate = W[RATE]
    np.copyto(rate, rate_raw)
    lim(RATE)
    psid = W[PSI_DOT]
    np.multiply(rate, p.deg2rad_q30, out=psid)
    psid += 1 << 33
    psid >>= 34
    lim(PSI_DOT)
    terr = W[THETA_ERR]
    np.add(S[THETA_REF], 1 << 15, out=terr)
    terr >>= 16
    terr -= th
    lim(THETA_ERR)
    e16 = W[E16]
    np.add(S[E], 1 << 15, out=e16)
    e16 >>= 16
    lim(E16)
    acc = W[ACC]
    np.multiply(e16, p.ki_q16, out=acc)
    np.multiply(terr, p.kf0_q16, out=t2)
    acc += t2
    np.multiply(psi16, p.kf1_q16, out=t2)
    acc -= t2
    np.add(r, 1 << 11, out=t2)
    t2 >>= 12
    t2 -= thd
    t2 *= p.kf2_q16
    acc += t2
    np.multiply(psid, p.kf3_q16, out=t2)
    acc -= t2
    lim(ACC)
    # u = demand x 100 / Vmax, halves away from zero
    n = t2
    np.multiply(acc, 100, out=n)
    neg = np.less(n, 0, out=b0)
    np.abs(n, out=n)
    n += f.vmax_half
    u = W[U]
    _floor_divide(n, f.vmax, f.vmax_float, u, t3, fl, b1)
    np.negative(u, out=u, where=neg)
    lim(U)
    tt = t3
    np.multiply(turn, p.turn_per_cmd_q16, out=tt)
    for out, sign in ((pwm_l, np.add), (pwm_r, np.subtract)):
        sign(u, tt, out=t2)
        np.clip(t2, -PWM_FULL_Q16, PWM_FULL_Q16, out=t2)
        np.multiply(t2, 1.0 / 65536, out=fl)  # exact: |pwm| < 2^23, a power-of-two scale
        np.copyto(out, fl, casting="unsafe")  # float to int truncates toward zero, as the cast to signed char
    e = W[E]
    np.multiply(terr, p.dt_q36, out=e)
    e += 1 << 19
    e >>= 20
    e += S[E]
    lim(E)
    tref = W[THETA_REF]
    np.multiply(r, p.dt_q34, out=tref)
    tref += 1 << 29
    tref >>= 30
    tref += S[THETA_REF]
    lim(THETA_REF)
    psi = W[PSI]
    np.multiply(rate, p.psi_per_count_tick_q36, out=psi)
    psi += 1 << 31
    psi >>= 32
    psi += psi0
    lim(PSI)
    # DriftTracker.update (committed under offset_m)
    rl0 = S[RATE_LPF]
    rl = W[RATE_LPF]
    np.subtract(rate_raw, rl0, out=rl)
    rl *= p.drift_rate_lpf_k_q30
    rl += 1 << 29
    rl >>= 30
    rl += rl0
    dref = t2
    np.multiply(fwd, p.rdot_per_cmd_q28, out=dref)
    dref -= r
    np.abs(dref, out=dref)
    accelerating = np.greater(dref, p.drift_hold_rdot_q28, out=b1)
    ht0 = S[HOLD]
    ht = W[HOLD]
    hmax = p.drift_hold_max_ticks
    np.add(ht0, np.less_equal(ht0, hmax, out=b2), out=ht)
    ht *= accelerating
    hold = np.less_equal(ht, hmax, out=b2)
    hold &= accelerating
    if not hold.any():
        hold = None
    dq0 = S[DRIFT]
    inc = t3
    clip = p.drift_rate_clip_q20
    np.clip(rl, -clip, clip, out=inc)
    inc *= p.drift_rate_k_q30
    np.multiply(psi, p.drift_psi_k_q30, out=t4)
    inc += t4
    if hold is not None:
        np.copyto(inc, 0, where=hold)
    inc += dq0
    inc += S[REM]
    dq = W[DRIFT]
    np.multiply(psi, p.drift_ramp_k_q36, out=dq)
    dq += 1 << 9
    dq >>= 10
    dq += dq0
    lim(DRIFT, _drift_mask(offset_m, hold))
    if hold is not None:
        np.copyto(dq, dq0, where=hold)
    step = t4
    np.add(inc, 1 << 29, out=step)
    step >>= 30
    rem = W[REM]
    np.left_shift(step, 30, out=rem)
    np.subtract(inc, rem, out=rem)
    offset = W[OFFSET]
    np.add(S[OFFSET], step, out=offset)
    lim(OFFSET, offset_m)
    if not careful:
        tracked = f.work[: rows.BALANCE_ROWS]
        if (tracked.max(axis=1, keepdims=True) > tr.hi_col[: rows.BALANCE_ROWS]).any() or \
                (tracked.min(axis=1, keepdims=True) < tr.lo_col[: rows.BALANCE_ROWS]).any():
            return False, None
    return True, (hold if hold is None else hold.copy())


def _floor_divide(x: np.ndarray, d: np.ndarray, d_float: np.ndarray, out: np.ndarray, tmp: np.ndarray, tmp_float: np.ndarray,
                  tmp_bool: np.ndarray) -> None:
    """out = x // d for 0 <= x < 2^63, 2^14 <= d < 2^31 (Vmax: at least 0.5 V in Q16, FirmwareConfig checks it), exactly, at a third of the cost.

    The float64 quotient is within 2^-4 of x / d (x rounds by at most 2^9 and
    x / d <= 2^49 by 2^-53 relative), so its floor is off by at most
    one, which the integer remainder x - q d then corrects.
    """
    np.copyto(tmp_float, x, casting="unsafe")
    tmp_float /= d_float
    np.copyto(out, tmp_float, casting="unsafe")  # truncation = floor: the quotient is >= 0
    np.multiply(out, d, out=tmp)
    np.subtract(x, tmp, out=tmp)  # the remainder, in -d .. 2d
    out -= np.less(tmp, 0, out=tmp_bool)
    out += np.greater_equal(tmp, d, out=tmp_bool)


def _commit(f: VectorFirmware, m, off, offset_m, hold, pwm_l, pwm_r, tick: int) -> None:
    """Widen the seen ranges, store the pass's results for the members it ran for, run the fall checks."""
    p = f.p
    tr = f.ranges
    work = f.work
    W = f.work_rows
    drift_m = _drift_mask(offset_m, hold)
    if offset_m is True and drift_m is True:
        k = rows.BALANCE_ROWS
        np.minimum(tr.mn[:k], work[:k], out=tr.mn[:k], where=m)
        np.maximum(tr.mx[:k], work[:k], out=tr.mx[:k], where=m)
    else:
        k = rows.STEP_ROWS
        np.minimum(tr.mn[:k], work[:k], out=tr.mn[:k], where=m)
        np.maximum(tr.mx[:k], work[:k], out=tr.mx[:k], where=m)
        tr.seen(OFFSET, W[OFFSET], offset_m)
        tr.seen(DRIFT, W[DRIFT], drift_m)
    if off is not None:  # motors disabled: integrator, drive reference and speed reference frozen
        S = f.block_rows
        for row in (E, THETA_REF, R_DOT):
            np.copyto(W[row], S[row], where=off)
    if m is True and offset_m is True:
        f.swap()
    else:
        np.copyto(f.block[:OFFSET], work[:OFFSET], where=m)
        np.copyto(f.block[DRIFT_ROWS], work[DRIFT_ROWS], where=offset_m)
    # fall checks
    t0, t1 = f.temp_rows[:2]
    tilted = np.greater(np.abs(f.psi, out=t0), p.fall_psi_q24, out=f.bool_rows[0])
    saturated = np.greater_equal(np.abs(f.u, out=t1), PWM_FULL_Q16, out=f.bool_rows[1])
    if off is not None:
        saturated &= ~off
    any_tilted = bool(tilted.any())
    if any_tilted:
        saturated &= ~tilted
    sat_run = np.add(f.sat_run, 1, out=t0)
    sat_run *= saturated
    if any_tilted:
        np.copyto(sat_run, f.sat_run, where=tilted)  # a fall by pitch leaves the run as it was
    np.copyto(f.sat_run, sat_run, where=m)
    gave_up = np.greater_equal(f.sat_run, p.fall_saturation_ticks, out=f.bool_rows[2])
    gave_up &= saturated
    if m is not True:
        tilted &= m
        gave_up &= m
        pwm_l[~m] = 0
        pwm_r[~m] = 0
    if off is not None:
        pwm_l[off] = 0
        pwm_r[off] = 0
    if gave_up.any() or (any_tilted and tilted.any()):
        stopped = tilted | gave_up
        pwm_l[stopped] = 0
        pwm_r[stopped] = 0
        if tilted.any():
            modes.fall(f, tilted.copy(), tick, "pitch estimate beyond fall_psi_deg")
        if gave_up.any():
            modes.fall(f, gave_up.copy(), tick, "balancing PWM demand saturated for fall_saturation_s")
