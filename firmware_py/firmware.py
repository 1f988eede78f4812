"""The firmware: a 4 ms scheduler, NXT sensor processing, the mode machine and the fixed-point balancer.

One `tick(hal)` is one 4 ms base period: read the sensors and the drive
command, run the balance task (every tick) and the supervisor task (every
`supervisor_period_ticks`), write the PWM, return the TickRecord. Integers
only; the control behaviour depends only on the samples and commands read
and the tick count, never on the time base (which is only measured).
"""

from __future__ import annotations

from firmware_py.config import FirmwareConfig
from firmware_py.core import BalanceCore
from firmware_py.gains import TICKS_PER_S, FixedGains
from firmware_py.hal import Hal
from firmware_py.ranges import RangeTracker
from firmware_py.records import (
    ActuatorCommand,
    ControllerState,
    Mode,
    ModeEvent,
    StatusFlag,
    TaskTiming,
    TickRecord,
)
from firmware_py import reports

_MASK32 = (1 << 32) - 1
_HALF32 = 1 << 31
_STALE = int(StatusFlag.LINK_STALE)
_CAL = int(Mode.CALIBRATING)
_BAL = int(Mode.BALANCING)
_FALLEN = int(Mode.FALLEN)
_STOPPED = int(Mode.STOPPED)
STOP_REQUESTED_REASON = "stop requested"  # the ModeEvent reason of request_stop(); replay recognises the runner's stop by it
_GYRO_MAX_Q20 = 1023 << 20
_PWM_FULL_Q16 = 100 << 16
_DRIFT_LIMIT_Q50 = 1 << 42  # learned offset drift rate limit: 2^-8 counts per tick = 0.98 counts/s


def q20_text(value_q20: int) -> str:
    """A non-negative Q20 value as a decimal string with 3 decimals, in integer arithmetic (for event reasons)."""
    milli = (value_q20 * 1000 + (1 << 19)) >> 20
    return f"{milli // 1000}.{milli % 1000:03d}"


class Firmware:
    """The NXTway-GS firmware as it would run on the NXT, one 4 ms tick per call."""

    def __init__(self, config: FirmwareConfig | None = None) -> None:
        self.config = config or FirmwareConfig()
        g = self.gains = FixedGains.from_config(self.config)
        self.tracker = tr = RangeTracker()
        self.core = BalanceCore(g, tr)
        self._v_offset = tr.add("gyro_offset_q20", "count", 20, 0, _GYRO_MAX_Q20)
        self._v_mot_l = tr.add("motor_l_deg", "deg", 0)
        self._v_mot_r = tr.add("motor_r_deg", "deg", 0)
        self._v_batt = tr.add("battery_mv_q16", "mV", 16, g.battery_floor_mv << 16, g.battery_ceiling_mv << 16)
        self._v_vmax = tr.add("vmax_q16", "V", 16)
        self._v_drift = tr.add("gyro_drift_q50", "count/tick", 50, -_DRIFT_LIMIT_Q50, _DRIFT_LIMIT_Q50)
        if (self._v_offset, self._v_mot_l, self._v_mot_r, self._v_batt, self._v_vmax, self._v_drift) != (13, 14, 15, 16, 17, 18):
            raise RuntimeError("range tracker indices out of step with the inline checks")
        self._mode = _CAL
        self._tick = 0
        self._overruns = 0
        self._pending: list[ModeEvent] = []
        self.offset_q20 = 0
        self._offset_rem_q50 = 0  # rounding remainder of the offset update, carried to the next tick (no dead band)
        self.rate_lpf_q20 = 0  # low-passed gyro - offset, the rate term's input (Q20 counts)
        self.drift_q50 = 0  # learned offset drift rate, Q50 counts per tick
        self._hold_run = 0  # ticks the drift tracking has held in the current acceleration (at most drift_hold_max_ticks + 1)
        self._enc_l = self._enc_r = 0
        self._mot_l = self._mot_r = 0
        self._batt_q16 = 0
        self._vmax_q16 = 1 << 16
        self._low_runs = 0
        self._sat_run = 0
        self._still_run = 0
        self._rest_psi_q24 = 0
        self._at_rest = False
        self._rotated = False
        self._stale_run = 0
        self._stale_ticks = 0
        self._stale_episodes = 0
        self._cal_n = self._cal_sum = self._cal_min = self._cal_max = 0
        self._cal_restarts = 0
        self._cal_windows = 0
        self._cal_converged = False
        self._cal_offset_q20 = 0

    # ------------------------------------------------------------------ public

    @property
    def mode(self) -> Mode:
        """The current operating mode."""
        return Mode(self._mode)

    @property
    def tick_count(self) -> int:
        """Ticks run since start."""
        return self._tick

    def request_stop(self) -> ModeEvent | None:
        """Go to STOPPED (motors off from the next tick on); the event is reported with the next tick's record."""
        if self._mode == _STOPPED:
            return None
        return self._transition(_STOPPED, STOP_REQUESTED_REASON)

    def range_report(self) -> dict[str, dict]:
        """{variable: {"min", "max", "saturations", "q", "unit"}} of every fixed-point variable since start."""
        return self.tracker.report()

    def calibration_report(self) -> dict:
        """The gyro calibration: offset found, window restarts, converged, and the drift-tracked offset and drift rate now."""
        report = reports.calibration_report(
            self._cal_offset_q20, self.offset_q20, self._cal_restarts, self._cal_windows, self._cal_converged, self.gains.calib_window_ticks
        )
        report["tracked_drift_q50"] = self.drift_q50
        report["tracked_drift_ucounts_per_s"] = (self.drift_q50 * TICKS_PER_S * 1_000_000 + (1 << 49)) >> 50
        return report

    def link_report(self) -> dict:
        """Link-stale ticks and episodes seen (HIL)."""
        return {"stale_ticks": self._stale_ticks, "stale_episodes": self._stale_episodes}

    # ------------------------------------------------------------------ tick

    def tick(self, hal: Hal) -> TickRecord:
        """One 4 ms base tick: read, balance task, supervisor task at its multiple, write; returns the TickRecord."""
        t_start = hal.now_us()
        s = hal.read_sensors()
        c = hal.read_command()
        tb0 = hal.now_us()
        tick = self._tick
        g = self.gains
        pwm_l = pwm_r = 0

        # ---- balance task
        if s.status & _STALE:
            self._on_stale(tick)
        else:
            if self._stale_run:
                self._on_fresh(tick)
            gyro = s.gyro_adc
            mode = self._mode
            if mode == _BAL:
                tr = self.tracker
                mn = tr.mn
                mx = tr.mx
                el = s.enc_l_deg
                er = s.enc_r_deg
                ml = self._mot_l + ((el - self._enc_l + _HALF32) & _MASK32) - _HALF32
                if not mn[14] <= ml <= mx[14]:
                    ml = tr.track(14, ml)
                mr = self._mot_r + ((er - self._enc_r + _HALF32) & _MASK32) - _HALF32
                if not mn[15] <= mr <= mx[15]:
                    mr = tr.track(15, mr)
                self._enc_l = el
                self._enc_r = er
                self._mot_l = ml
                self._mot_r = mr
                core = self.core
                o = self.offset_q20
                pwm_l, pwm_r = core.step(c.forward, c.turn, gyro, o, ml, mr, self._vmax_q16)
                psi = core.psi_q24
                # gyro offset drift tracking (third order): the mean rate and the mean pitch of a balancing robot are zero,
                # except while it accelerates (speed reference still far from the commanded speed): then the offset only
                # follows its learned drift rate, for at most drift_hold_max_s
                dq = self.drift_q50
                rl = self.rate_lpf_q20
                rl += (((gyro << 20) - o - rl) * g.drift_rate_lpf_k_q30 + (1 << 29)) >> 30
                self.rate_lpf_q20 = rl
                dref = c.forward * g.rdot_per_cmd_q28 - core.r_dot_q28
                if dref > g.drift_hold_rdot_q28 or dref < -g.drift_hold_rdot_q28:
                    if self._hold_run <= g.drift_hold_max_ticks:
                        self._hold_run += 1
                    hold = self._hold_run <= g.drift_hold_max_ticks
                else:
                    self._hold_run = 0
                    hold = False
                if hold:
                    inc = dq + self._offset_rem_q50
                else:
                    if rl > g.drift_rate_clip_q20:
                        rl = g.drift_rate_clip_q20
                    elif rl < -g.drift_rate_clip_q20:
                        rl = -g.drift_rate_clip_q20
                    inc = rl * g.drift_rate_k_q30 + psi * g.drift_psi_k_q30 + dq + self._offset_rem_q50
                    dq += (psi * g.drift_ramp_k_q36 + (1 << 9)) >> 10
                    if not mn[18] <= dq <= mx[18]:
                        dq = tr.track(18, dq)
                    self.drift_q50 = dq
                step = (inc + (1 << 29)) >> 30
                self._offset_rem_q50 = inc - (step << 30)
                o += step
                if not mn[13] <= o <= mx[13]:
                    o = tr.track(13, o)
                self.offset_q20 = o
                if psi > g.fall_psi_q24 or psi < -g.fall_psi_q24:
                    self._fall(tick, "pitch estimate beyond fall_psi_deg")
                    pwm_l = pwm_r = 0
                elif core.u_q16 >= _PWM_FULL_Q16 or core.u_q16 <= -_PWM_FULL_Q16:
                    self._sat_run += 1
                    if self._sat_run >= g.fall_saturation_ticks:
                        self._fall(tick, "balancing PWM demand saturated for fall_saturation_s")
                        pwm_l = pwm_r = 0
                else:
                    self._sat_run = 0
            else:
                self._enc_l = s.enc_l_deg
                self._enc_r = s.enc_r_deg
                if mode == _CAL:
                    self._calibrate(tick, gyro)
                elif mode == _FALLEN:
                    self._fallen(tick, gyro)
        tb1 = hal.now_us()
        balance_us = tb1 - tb0
        if balance_us > g.balance_deadline_us:
            self._overruns += 1

        # ---- supervisor task
        supervisor_us = 0
        if tick % g.supervisor_period_ticks == 0:
            if not s.status & _STALE:
                self._supervise(tick, s.battery_mv)
            supervisor_us = hal.now_us() - tb1
            if supervisor_us > g.supervisor_deadline_us:
                self._overruns += 1
            if self._mode != _BAL:
                pwm_l = pwm_r = 0

        mode = self._mode
        actuator = ActuatorCommand(pwm_l, pwm_r, mode)
        hal.write_actuators(actuator)
        self._tick = tick + 1
        core = self.core
        state = ControllerState(
            self.offset_q20,
            self.drift_q50,
            core.psi_q24,
            core.psi_dot_q16,
            core.theta_q16,
            core.theta_lpf_q16,
            core.theta_dot_q16,
            core.theta_ref_q32,
            core.r_dot_q28,
            core.e_q32,
            self._batt_q16,
            core.u_q16,
            self.tracker.total,
        )
        if self._pending:
            events = tuple(self._pending)
            self._pending.clear()
        else:
            events = ()
        return TickRecord(TaskTiming(tick, t_start, balance_us, supervisor_us, self._overruns), s, c, actuator, state, events)

    # ------------------------------------------------------------------ mode machine (called at most once a tick)

    def _transition(self, to_mode: int, reason: str) -> ModeEvent:
        ev = ModeEvent(self._tick, self._mode, to_mode, reason)
        self._pending.append(ev)
        self._mode = to_mode
        return ev

    def _calibrate(self, tick: int, gyro: int) -> None:
        """CALIBRATING: average the gyro over the window; restart the window when the spread says the robot moved."""
        g = self.gains
        n = self._cal_n
        if n == 0:
            self._cal_n, self._cal_sum, self._cal_min, self._cal_max = 1, gyro, gyro, gyro
            n = 1
        else:
            n += 1
            self._cal_n = n
            self._cal_sum += gyro
            if gyro < self._cal_min:
                self._cal_min = gyro
            elif gyro > self._cal_max:
                self._cal_max = gyro
            if self._cal_max - self._cal_min > g.calib_max_spread_counts:
                self._cal_restarts += 1
                self._cal_n, self._cal_sum, self._cal_min, self._cal_max = 1, gyro, gyro, gyro
                return
        if n >= g.calib_window_ticks:
            offset = ((self._cal_sum << 21) + n) // (2 * n)
            self._cal_offset_q20 = offset
            self.offset_q20 = offset
            self._cal_windows += 1
            self._cal_converged = True
            self._cal_n = 0
            self._start_balancing()
            self._transition(_BAL, f"calibrated: gyro offset {q20_text(offset)} counts over {n} ticks")

    def _start_balancing(self) -> None:
        self.core.reset()
        self._offset_rem_q50 = 0
        self.drift_q50 = 0
        self.rate_lpf_q20 = 0
        self._hold_run = 0
        self._mot_l = self._mot_r = 0
        self._sat_run = 0

    def _fall(self, tick: int, reason: str) -> None:
        self._still_run = 0
        self._at_rest = False
        self._rotated = False
        self._transition(_FALLEN, f"fallen: {reason}")

    def _fallen(self, tick: int, gyro: int) -> None:
        """FALLEN: motors off; keep integrating the pitch; a rotation from rest followed by stillness = stood up."""
        g = self.gains
        core = self.core
        rate = (gyro << 20) - self.offset_q20
        psi = core.psi_q24 + ((rate * g.psi_per_count_tick_q36 + (1 << 31)) >> 32)
        tr = self.tracker
        if not tr.mn[1] <= psi <= tr.mx[1]:
            psi = tr.track(1, psi)
        core.psi_q24 = psi
        if -g.standup_still_q20 <= rate <= g.standup_still_q20:
            self._still_run += 1
        else:
            self._still_run = 0
        if self._still_run >= g.standup_still_ticks:
            if self._rotated:
                self._cal_n = 0
                self._transition(_CAL, "stood up: rotated from rest, then still")
            else:
                self._at_rest = True
                self._rest_psi_q24 = psi
        elif self._at_rest:
            d = psi - self._rest_psi_q24
            if d >= g.standup_rotation_q24 or d <= -g.standup_rotation_q24:
                self._rotated = True

    def _on_stale(self, tick: int) -> None:
        """A LINK_STALE sample: safe output, nothing integrated, one event per episode."""
        self._stale_ticks += 1
        self._stale_run += 1
        if self._stale_run == 1:
            self._stale_episodes += 1
            ev = ModeEvent(tick, self._mode, self._mode, "link stale: no fresh sample, motors off, nothing integrated")
            self._pending.append(ev)
        if self._mode == _CAL:
            self._cal_n = 0
        self._still_run = 0

    def _on_fresh(self, tick: int) -> None:
        """Fresh samples again: resume balancing if the episode was short and the pitch estimate sane, else FALLEN."""
        run = self._stale_run
        self._stale_run = 0
        if self._mode != _BAL:
            self._pending.append(ModeEvent(tick, self._mode, self._mode, f"link fresh again after {run} stale ticks"))
            return
        g = self.gains
        psi = self.core.psi_q24
        if run > g.stale_max_ticks:
            self._fall(tick, f"link stale for {run} ticks (> stale_max_s): pitch estimate not trusted")
        elif psi > g.fall_psi_q24 or psi < -g.fall_psi_q24:
            self._fall(tick, "pitch estimate beyond fall_psi_deg after a stale link")
        else:
            self._pending.append(ModeEvent(tick, _BAL, _BAL, f"link fresh again after {run} stale ticks: balancing resumed"))

    def _supervise(self, tick: int, battery_mv: int) -> None:
        """Supervisor task: battery low-pass (clamped to floor..ceiling), Vmax for the PWM compensation, low-battery stop."""
        g = self.gains
        tr = self.tracker
        if battery_mv < g.battery_floor_mv:
            battery_mv = g.battery_floor_mv
        elif battery_mv > g.battery_ceiling_mv:
            battery_mv = g.battery_ceiling_mv
        x = battery_mv << 16
        b = self._batt_q16
        if b == 0:
            b = x
        else:
            b += ((x - b) * g.battery_k_q30 + (1 << 29)) >> 30
        if not tr.mn[16] <= b <= tr.mx[16]:
            b = tr.track(16, b)
        self._batt_q16 = b
        vmax = ((b * g.battery_gain_q30 + (1 << 29)) >> 30) - g.battery_offset_q16
        if not tr.mn[17] <= vmax <= tr.mx[17]:
            vmax = tr.track(17, vmax)
        self._vmax_q16 = vmax
        if b < g.battery_cutoff_mv << 16:
            self._low_runs += 1
            if self._low_runs >= g.battery_cutoff_runs and self._mode != _STOPPED:
                self._transition(_STOPPED, f"battery below battery_cutoff_mv for {self._low_runs} supervisor runs")
        else:
            self._low_runs = 0
