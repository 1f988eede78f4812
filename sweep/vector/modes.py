"""The mode machine of N firmware instances: each firmware_py.firmware.Firmware method as masked array updates.

Every function takes the VectorFirmware `f`, a boolean mask of the members
the Python method would run for, and the tick; events are appended to
f.events in the order the Python code appends them (the tick sorts them by
member at the end, stably). Only the reasons are formatted per member, in
Python ints.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from firmware_py.device_status import (
    BATTERY_LOW,
    BATTERY_LOW_CLEAR_TICKS,
    BATTERY_LOW_STANDSTILL_TICKS,
    BATTERY_LOW_STOP_TICKS,
    ENCODER_FAULT,
    GYRO_FAULT,
    MOTORS_DISABLED,
    SENSOR_FAULT_MAX_TICKS,
    SENSOR_FAULT_SETTLE_TICKS,
    TICK_FAULTS,
    fault_name,
)
from firmware_py.firmware import q20_text
from firmware_py.records import Mode
from sweep.vector import ranges as rows

if TYPE_CHECKING:
    from sweep.vector.firmware import VectorFirmware

CAL = int(Mode.CALIBRATING)
BAL = int(Mode.BALANCING)
FALLEN = int(Mode.FALLEN)
STOPPED = int(Mode.STOPPED)

Reason = str | Callable[[int], str]


def note(f: VectorFirmware, mask: np.ndarray, tick: int, reason: Reason) -> None:
    """An event without a mode change (from = to = the mode now) for each member in mask."""
    mode = f.mode
    for i in np.flatnonzero(mask).tolist():
        m = int(mode[i])
        f.events.append((i, tick, m, m, reason if isinstance(reason, str) else reason(i)))


def transition(f: VectorFirmware, mask: np.ndarray, to_mode: int, tick: int, reason: Reason) -> None:
    """Firmware._transition for each member in mask: the event, then the new mode."""
    idx = np.flatnonzero(mask)
    mode = f.mode
    for i in idx.tolist():
        f.events.append((i, tick, int(mode[i]), to_mode, reason if isinstance(reason, str) else reason(i)))
    mode[idx] = to_mode


def fall(f: VectorFirmware, mask: np.ndarray, tick: int, reason: Reason) -> None:
    """Firmware._fall: the stand-up watch starts afresh, FALLEN."""
    idx = np.flatnonzero(mask)
    if not idx.size:
        return
    f.still_run[idx] = 0
    f.at_rest[idx] = 0
    f.rotated[idx] = 0
    transition(f, mask, FALLEN, tick, (lambda i: "fallen: " + reason(i)) if callable(reason) else "fallen: " + reason)


def calibrate(f: VectorFirmware, mask: np.ndarray, gyro: np.ndarray, tick: int) -> None:
    """Firmware._calibrate (GyroCalibration.add): one reading into each window; a complete window starts balancing."""
    p = f.p
    first = f.cal_n == 0
    n = np.where(first, 1, f.cal_n + 1)
    total = np.where(first, gyro, f.cal_sum + gyro)
    lo = np.where(first, gyro, np.minimum(f.cal_min, gyro))
    hi = np.where(first, gyro, np.maximum(f.cal_max, gyro))
    restart = mask & ~first & (hi - lo > p.calib_max_spread_counts)
    if restart.any():
        f.cal_restarts += restart
        n[restart] = 1
        total = np.where(restart, gyro, total)
        lo = np.where(restart, gyro, lo)
        hi = np.where(restart, gyro, hi)
    done = mask & (n >= p.calib_window_ticks)
    np.copyto(f.cal_n, n, where=mask)
    np.copyto(f.cal_sum, total, where=mask)
    np.copyto(f.cal_min, lo, where=mask)
    np.copyto(f.cal_max, hi, where=mask)
    if not done.any():
        return
    idx = np.flatnonzero(done)
    nd = n[idx]
    offset = ((total[idx] << 21) + nd) // (2 * nd)
    f.cal_offset[idx] = offset
    f.cal_windows[idx] += 1
    f.cal_converged[idx] = 1
    f.cal_n[idx] = 0
    f.offset[idx] = offset  # DriftTracker.restart
    for name in ("drift", "rate_lpf", "rem", "hold_ticks", "psi", "psi_dot", "theta", "lpf", "theta_dot", "r_dot", "theta_ref", "e", "u",
                 "motor_l", "motor_r", "sat_run"):
        getattr(f, name)[idx] = 0
    window = p.calib_window_ticks
    transition(f, done, BAL, tick, lambda i: f"calibrated: gyro offset {q20_text(int(f.offset[i]))} counts over {_at(window, i)} ticks")


def fallen(f: VectorFirmware, mask: np.ndarray, gyro: np.ndarray, tick: int) -> None:
    """Firmware._fallen: keep integrating the pitch; a rotation from rest followed by stillness means stood up."""
    p = f.p
    rate = (gyro << 20) - f.offset
    psi = f.psi + ((rate * p.psi_per_count_tick_q36 + (1 << 31)) >> 32)
    psi = f.ranges.track(rows.PSI, psi, mask)
    np.copyto(f.psi, psi, where=mask)
    still = np.abs(rate) <= p.standup_still_q20
    np.copyto(f.still_run, np.where(still, f.still_run + 1, 0), where=mask)
    up = mask & (f.still_run >= p.standup_still_ticks)
    rotated = f.rotated != 0
    rest = up & ~rotated
    if rest.any():
        f.at_rest[rest] = 1
        np.copyto(f.rest_psi, psi, where=rest)
    watch = mask & ~up & (f.at_rest != 0)
    if watch.any():
        turned = watch & (np.abs(psi - f.rest_psi) >= p.standup_rotation_q24)
        f.rotated[turned] = 1
    stood = up & rotated
    if stood.any():
        f.cal_n[stood] = 0
        transition(f, stood, CAL, tick, "stood up: rotated from rest, then still")


def hold_stand_up_watch(f: VectorFirmware, mask: np.ndarray, tick: int) -> None:
    """Firmware._hold_stand_up_watch: no stand-up watch until the robot had time to fall and lie still."""
    idx = np.flatnonzero(mask)
    f.still_run[idx] = 0
    f.at_rest[idx] = 0
    f.rotated[idx] = 0
    f.watch_hold[idx] -= 1
    note(f, mask & (f.watch_hold == 0), tick,
         f"stand-up watch on: {SENSOR_FAULT_SETTLE_TICKS} ticks to lie still since the fault stop or the last GYRO_FAULT")


def on_stale(f: VectorFirmware, mask: np.ndarray, tick: int) -> None:
    """Firmware._on_stale: safe output, nothing integrated, one event per episode."""
    f.stale_ticks += mask
    f.stale_run += mask
    first = mask & (f.stale_run == 1)
    if first.any():
        f.stale_episodes += first
        note(f, first, tick, "link stale: no fresh sample, motors off, nothing integrated")
    f.cal_n[mask & (f.mode == CAL)] = 0
    f.still_run[mask] = 0


def on_fresh(f: VectorFirmware, mask: np.ndarray, tick: int) -> None:
    """Firmware._on_fresh: resume balancing if the episode was short and the pitch estimate sane, else FALLEN."""
    p = f.p
    run = f.stale_run.copy()
    f.stale_run[mask] = 0
    bal = f.mode == BAL
    note(f, mask & ~bal, tick, lambda i: f"link fresh again after {run[i]} stale ticks")
    b = mask & bal
    long_run = b & (run > p.stale_max_ticks)
    tilted = b & ~long_run & (np.abs(f.psi) > p.fall_psi_q24)
    ok = b & ~long_run & ~tilted
    fall(f, long_run, tick, lambda i: f"link stale for {run[i]} ticks (> stale_max_s): pitch estimate not trusted")
    fall(f, tilted, tick, "pitch estimate beyond fall_psi_deg after a stale link")
    note(f, ok, tick, lambda i: f"link fresh again after {run[i]} stale ticks: balancing resumed")


def _episode(f: VectorFirmware, mask: np.ndarray, status: np.ndarray, bit: int, run_name: str, onset_text: str, tick: int) -> np.ndarray:
    """Firmware._episode for one status bit: events at the start and the end of each member's episode; returns the new runs."""
    run = getattr(f, run_name)
    on = mask & ((status & bit) != 0)
    name = fault_name(bit)
    note(f, on & (run == 0), tick, f"{name} reported by the device: {onset_text}")
    old = run.copy()
    note(f, mask & ~on & (run > 0), tick, lambda i: f"{name} clear again after {old[i]} ticks")
    np.copyto(run, np.where(on, run + 1, 0), where=mask)
    return run


def device_faults(f: VectorFirmware, mask: np.ndarray, status: np.ndarray, tick: int) -> np.ndarray:
    """Firmware._device_faults for the members in mask: episode events and each mode's reaction; returns the bits to honour (0 elsewhere)."""
    gyro_run = _episode(f, mask, status, GYRO_FAULT, "gyro_fault_run", "gyro reading not used", tick)
    enc_run = _episode(f, mask, status, ENCODER_FAULT, "enc_fault_run", "encoder counts not used", tick)
    was_off = f.off_run.copy()
    off_run = _episode(f, mask, status, MOTORS_DISABLED, "off_run", "PWM 0, integrator and drive reference frozen", tick)
    bits = np.where(mask, status & TICK_FAULTS, 0)
    mode = f.mode.copy()
    bal = mask & (mode == BAL)
    if bal.any():
        resumed = bal & (was_off > 0) & (off_run == 0)
        if resumed.any():
            np.copyto(f.theta_ref, f.theta << 16, where=resumed)
        gyro_stop = bal & (gyro_run > SENSOR_FAULT_MAX_TICKS)
        enc_stop = bal & ~gyro_stop & (enc_run > SENSOR_FAULT_MAX_TICKS)
        for stop, bit, run in ((gyro_stop, GYRO_FAULT, gyro_run), (enc_stop, ENCODER_FAULT, enc_run)):
            if stop.any():
                f.watch_hold[stop] = SENSOR_FAULT_SETTLE_TICKS
                name = fault_name(bit)
                transition(f, stop, FALLEN, tick, lambda i, name=name, run=run:
                           f"{name} reported for {run[i]} ticks (> SENSOR_FAULT_MAX_TICKS = {SENSOR_FAULT_MAX_TICKS}): motors off until stood up again")
    f.cal_n[mask & (mode == CAL) & (bits != 0)] = 0
    f.watch_hold[mask & (mode == FALLEN) & ((bits & GYRO_FAULT) != 0)] = SENSOR_FAULT_SETTLE_TICKS
    active = (gyro_run != 0) | (enc_run != 0) | (off_run != 0) | (f.standstill != 0)
    np.copyto(f.status_active, active, where=mask, casting="unsafe")
    return bits


def supervise(f: VectorFirmware, mask: np.ndarray, battery_mv: np.ndarray, status: np.ndarray, tick: int) -> None:
    """Firmware._supervise (BatteryFilter.update, the low-battery stop, the device's BATTERY_LOW) for the members in mask."""
    p = f.p
    tr = f.ranges
    x = np.clip(battery_mv, p.battery_floor_mv, p.battery_ceiling_mv) << 16
    b = f.battery_q16
    b = np.where(b == 0, x, b + (((x - b) * p.battery_k_q30 + (1 << 29)) >> 30))
    b = tr.track(rows.BATTERY, b, mask)
    np.copyto(f.battery_q16, b, where=mask)
    vmax = ((b * p.battery_gain_q30 + (1 << 29)) >> 30) - p.battery_offset_q16
    vmax = tr.track(rows.VMAX, vmax, mask)
    np.copyto(f.vmax, vmax, where=mask)
    np.right_shift(f.vmax, 1, out=f.vmax_half)
    np.copyto(f.vmax_float, f.vmax, casting="unsafe")
    low = b < (p.battery_cutoff_mv << 16)
    np.copyto(f.low_runs, np.where(low, f.low_runs + 1, 0), where=mask)
    stop = mask & low & (f.low_runs >= p.battery_cutoff_runs) & (f.mode != STOPPED)
    if stop.any():
        runs = f.low_runs
        transition(f, stop, STOPPED, tick, lambda i: f"battery below battery_cutoff_mv for {runs[i]} supervisor runs")
    episode = mask & (((status & BATTERY_LOW) != 0) | (f.low_since >= 0))
    if episode.any():
        battery_low(f, episode, battery_mv, status, tick)


def battery_low(f: VectorFirmware, mask: np.ndarray, battery_mv: np.ndarray, status: np.ndarray, tick: int) -> None:
    """Firmware._battery_low: reported, then a standstill, then STOPPED if it persists."""
    mode = f.mode.copy()
    low = mask & ((status & BATTERY_LOW) != 0)
    start = low & (f.low_since < 0)
    if start.any():
        f.low_since[start] = tick
        note(f, start, tick, lambda i: f"BATTERY_LOW reported by the device (reading {battery_mv[i]} mV): standstill in "
             f"{BATTERY_LOW_STANDSTILL_TICKS} ticks, stop in {BATTERY_LOW_STOP_TICKS} ticks if it persists")
    f.low_last[low] = tick
    clear = mask & ~low & (tick - f.low_last >= BATTERY_LOW_CLEAR_TICKS)
    if clear.any():
        last = f.low_last
        note(f, clear, tick, lambda i: f"BATTERY_LOW clear for {tick - last[i]} ticks: episode over")
        f.low_since[clear] = -1
    held = tick - f.low_since
    go = mask & ~clear & (mode != STOPPED)
    stop = go & (held >= BATTERY_LOW_STOP_TICKS)
    transition(f, stop, STOPPED, tick,
               lambda i: f"BATTERY_LOW reported for {held[i]} ticks (BATTERY_LOW_STOP_TICKS): stopped before the battery reaches battery_floor_mv")
    still = go & ~stop & (held >= BATTERY_LOW_STANDSTILL_TICKS) & (f.standstill == 0)
    if still.any():
        f.standstill[still] = 1
        f.status_active[still] = 1
        f.rare = True
        note(f, still, tick, lambda i: f"BATTERY_LOW reported for {held[i]} ticks: drive command ignored from now on (standstill before the stop)")


def _at(value: int | np.ndarray, i: int) -> int:
    return int(value[i]) if isinstance(value, np.ndarray) else value
