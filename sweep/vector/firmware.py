"""N instances of firmware_py's Firmware advanced together, one 4 ms tick per call, bit-identical to each run alone.

State is one int64 array per Firmware attribute (one element per member);
each member has its own FixedGains (sweep.vector.params). Members leave the
batch with `finish`, which hands back their reports and compacts the
arrays, so the others go on undisturbed. Timing: the firmware's tasks are
not timed here (SIL's clock reads 0 us per task, so no overrun is counted).
"""

from __future__ import annotations

from operator import itemgetter
from typing import Sequence

import numpy as np

from firmware_py.config import FirmwareConfig
from firmware_py.device_status import TICK_FAULTS
from firmware_py.firmware import STOP_REQUESTED_REASON
from firmware_py.records import StatusFlag
from firmware_py.timebase import TICKS_PER_S
from firmware_py import reports
from nxtway.run import saturations_of
from sweep.vector import balance, modes
from sweep.vector import ranges as rows
from sweep.vector.batch import CommandBatch, SensorBatch, VectorTick
from sweep.vector.bounds import ACCUMULATOR_CHECK_TICKS, check_accumulators
from sweep.vector.params import MemberParams

STALE = int(StatusFlag.LINK_STALE)

STATE = (  # besides the balancing block's rows (balance.BLOCK_STATE)
    "mode", "enc_l", "enc_r", "battery_q16", "vmax", "vmax_half", "cal_n", "cal_sum", "cal_min", "cal_max",
    "cal_restarts", "cal_windows", "cal_converged", "cal_offset", "low_runs", "sat_run", "still_run", "rest_psi", "at_rest", "rotated",
    "stale_run", "stale_ticks", "stale_episodes", "gyro_fault_run", "enc_fault_run", "off_run", "status_active", "watch_hold",
    "standstill", "low_since", "low_last",
)
# ControllerState field -> state attribute
CONTROLLER_STATE = (
    ("gyro_offset_q20", "offset"), ("gyro_drift_q50", "drift"), ("psi_q24", "psi"), ("psi_dot_q16", "psi_dot"), ("theta_q16", "theta"),
    ("theta_lpf_q16", "lpf"), ("theta_dot_q16", "theta_dot"), ("theta_ref_q32", "theta_ref"), ("r_dot_q28", "r_dot"), ("e_q32", "e"),
    ("battery_mv_q16", "battery_q16"), ("u_q16", "u"),
)


class VectorFirmware:
    """The state of N firmware instances (int64 arrays) and their common tick; `members` maps positions to the caller's member ids."""

    def __init__(self, configs: Sequence[FirmwareConfig], members: Sequence[int] | None = None, check_inputs: bool = True) -> None:
        n = len(configs)
        self.check_inputs = check_inputs  # each tick's inputs: n members, within their declared ranges (16 reductions a tick)
        self.p = MemberParams.from_configs(configs)
        self.members = np.arange(n, dtype=np.int64) if members is None else np.asarray(members, dtype=np.int64)
        for name in STATE:
            setattr(self, name, np.zeros(n, dtype=np.int64))
        self.block = np.zeros((balance.BLOCK_ROWS, n), dtype=np.int64)
        self._scratch(n)
        self.mode[:] = modes.CAL
        self.vmax[:] = 1 << 16
        self.vmax_half[:] = 1 << 15
        self.vmax_float = np.full(n, float(1 << 16))  # vmax as float64, for the exact division (balance._floor_divide)
        self.low_since[:] = -1
        self.low_last[:] = -1
        self.ranges = rows.VectorRanges(n, self.p)
        self.tick_count = 0
        self.rare = False  # some member is in a stale episode or on the status path: the tick checks the masks
        self.events: list[tuple[int, int, int, int, str]] = []

    def _scratch(self, n: int) -> None:
        """The second block and the temporaries of a balancing pass, for n members."""
        self.work = np.zeros_like(self.block)
        self.temp_rows = list(np.zeros((balance.TEMP_ROWS, n), dtype=np.int64))
        self.bool_rows = list(np.zeros((3, n), dtype=bool))
        self.float_row = np.zeros(n, dtype=np.float64)
        self.int32_row = np.zeros(n, dtype=np.int32)
        self._bind()

    def _bind(self) -> None:
        self.block_rows = list(self.block)
        self.work_rows = list(self.work)
        for name, row in balance.BLOCK_STATE:
            setattr(self, name, self.block_rows[row])

    def swap(self) -> None:
        """The work block (every member's next balancing state) becomes the state."""
        self.block, self.work = self.work, self.block
        self._bind()

    def __len__(self) -> int:
        return len(self.members)

    def tick(self, s: SensorBatch, c: CommandBatch) -> VectorTick:
        """One 4 ms base tick of every member: what Firmware.tick does, member by member."""
        tick = self.tick_count
        if tick % ACCUMULATOR_CHECK_TICKS == 0 and tick:
            check_accumulators(self)
        self.events = events = []
        n = len(self.members)
        if self.check_inputs:
            s.check(n)
            c.check(n)
        if not n:  # every member has left
            self.tick_count = tick + 1
            empty = np.zeros(0, dtype=np.int64)
            return VectorTick(tick, empty, empty, self.mode, self.controller_state(), [])
        stop = c.stop
        if stop.any():
            modes.transition(self, (stop != 0) & (self.mode != modes.STOPPED), modes.STOPPED, tick, STOP_REQUESTED_REASON)
        status = s.status
        gyro, enc_l, enc_r, fwd, turn = s.gyro_adc, s.enc_l_deg, s.enc_r_deg, c.forward, c.turn
        fresh: np.ndarray | bool = True
        bits = None
        if self.rare or status.any():
            fresh, bits, gyro, enc_l, enc_r, fwd, turn = self._status_path(status, gyro, enc_l, enc_r, fwd, turn, tick)
        pwm_l = np.zeros(n, dtype=np.int64)
        pwm_r = np.zeros(n, dtype=np.int64)
        mode = self.mode
        bal = mode == modes.BAL
        if fresh is not True:
            bal &= fresh
        all_bal = bool(bal.all())
        if not all_bal:
            other = ~bal if fresh is True else fresh & ~bal
            cal = other & (mode == modes.CAL)
            if bits is not None:
                cal &= bits == 0
            fallen = other & (mode == modes.FALLEN)
        if all_bal or bal.any():
            balance.balance(self, True if all_bal else bal, bits, gyro, enc_l, enc_r, fwd, turn, pwm_l, pwm_r, tick)
        if not all_bal:
            if cal.any():
                modes.calibrate(self, cal, gyro, tick)
            if fallen.any():
                held = fallen & (self.watch_hold > 0)
                if held.any():
                    modes.hold_stand_up_watch(self, held, tick)
                    fallen &= ~held
                if fallen.any():
                    modes.fallen(self, fallen, gyro, tick)
        np.copyto(self.enc_l, enc_l, where=fresh)  # Encoders.unwrap or .latch: the last raw counters
        np.copyto(self.enc_r, enc_r, where=fresh)
        self._supervisor(fresh, s.battery_mv, status, pwm_l, pwm_r, tick)
        self.tick_count = tick + 1
        if len(events) > 1:
            events.sort(key=itemgetter(0))
        ids = self.members
        return VectorTick(tick, pwm_l, pwm_r, self.mode, self.controller_state(),
                          [(int(ids[i]), t, a, b, reason) for i, t, a, b, reason in events])

    def _status_path(self, status, gyro, enc_l, enc_r, fwd, turn, tick: int):
        """The stale link and the device status bits: fresh mask, the bits to honour, and the readings and commands to use."""
        stale = (status & STALE) != 0
        any_stale = bool(stale.any())
        if any_stale:
            modes.on_stale(self, stale, tick)
        fresh = ~stale
        back = fresh & (self.stale_run > 0)
        if back.any():
            modes.on_fresh(self, back, tick)
        rare = fresh & (((status & TICK_FAULTS) != 0) | (self.status_active != 0))
        bits = None
        if rare.any():
            bits = modes.device_faults(self, rare, status, tick)
            gyro_fault = (bits & 1) != 0
            if gyro_fault.any():
                gyro = np.where(gyro_fault, (self.offset + (1 << 19)) >> 20, gyro)
            enc_fault = (bits & 2) != 0
            if enc_fault.any():
                enc_l = np.where(enc_fault, self.enc_l, enc_l)
                enc_r = np.where(enc_fault, self.enc_r, enc_r)
            standstill = rare & (self.standstill != 0)
            if standstill.any():
                fwd = np.where(standstill, 0, fwd)
                turn = np.where(standstill, 0, turn)
            if not bits.any():
                bits = None
        self.rare = bool(self.stale_run.any() or self.status_active.any())
        return (fresh if any_stale else True), bits, gyro, enc_l, enc_r, fwd, turn

    def _supervisor(self, fresh, battery_mv, status, pwm_l, pwm_r, tick: int) -> None:
        """The supervisor task for the members whose period divides the tick (not on a stale sample); motors off unless balancing."""
        period = self.p.supervisor_period_ticks
        due = tick % period == 0
        if isinstance(due, np.ndarray):
            if not due.any():
                return
        elif not due:
            return
        mask = np.logical_and(due, fresh) if (fresh is not True or isinstance(due, np.ndarray)) else np.ones(len(self.members), dtype=bool)
        if mask.any():
            modes.supervise(self, mask, battery_mv, status, tick)
        idle = self.mode != modes.BAL
        if isinstance(due, np.ndarray):
            idle &= due
        pwm_l[idle] = 0
        pwm_r[idle] = 0

    def controller_state(self) -> dict[str, np.ndarray]:
        """ControllerState of every member as {field: array} (the live state arrays: copy to keep them past the next tick)."""
        out = {field: getattr(self, name) for field, name in CONTROLLER_STATE}
        out["saturations"] = self.ranges.total
        return out

    # ------------------------------------------------------------------ reports and leaving the batch

    def range_report(self, i: int) -> dict[str, dict]:
        """Position i's Firmware.range_report()."""
        return self.ranges.report(i)

    def calibration_report(self, i: int) -> dict:
        """Position i's Firmware.calibration_report()."""
        drift_q50 = int(self.drift[i])
        report = reports.calibration_report(int(self.cal_offset[i]), int(self.offset[i]), int(self.cal_restarts[i]), int(self.cal_windows[i]),
                                            bool(self.cal_converged[i]), _at(self.p.calib_window_ticks, i))
        report["tracked_drift_q50"] = drift_q50
        report["tracked_drift_ucounts_per_s"] = (drift_q50 * TICKS_PER_S * 1_000_000 + (1 << 49)) >> 50
        return report

    def link_report(self, i: int) -> dict:
        """Position i's Firmware.link_report()."""
        return {"stale_ticks": int(self.stale_ticks[i]), "stale_episodes": int(self.stale_episodes[i])}

    def finish(self, done: np.ndarray, reports: bool = True) -> dict[int, dict]:
        """The members where `done` is True leave the batch, the rest compacted: {member id: {"saturations", "calibration",
        "mode", "range", "link"}} (CVectorFirmware.finish's; this one always has them all)."""
        done = np.asarray(done, dtype=bool)
        out = {}
        for i in np.flatnonzero(done).tolist():
            ranges = self.range_report(i)
            out[int(self.members[i])] = {"saturations": saturations_of(ranges), "range": ranges, "calibration": self.calibration_report(i),
                                         "link": self.link_report(i), "mode": int(self.mode[i])}
        if out:
            keep = ~done
            for name in STATE:
                setattr(self, name, getattr(self, name)[keep])
            self.members = self.members[keep]
            self.p = self.p.keep(keep)
            self.ranges.keep(keep)
            self.block = self.block[:, keep]
            self.vmax_float = self.vmax_float[keep]
            self._scratch(len(self.members))
        return out


def _at(value, i: int) -> int:
    return int(value[i]) if isinstance(value, np.ndarray) else value
