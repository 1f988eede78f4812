"""The firmware: a 4 ms scheduler, NXT sensor processing, the mode machine and the fixed-point balancer.

One `tick(hal)` is one 4 ms base period: read the sensors and the drive
command (a stop request comes in with it), run the balance task (every
tick) and the supervisor task (every `supervisor_period_ticks`), write the
PWM, return the TickRecord. The steps live in their own modules
(calibration, drift, encoders, battery, core); this one is the scheduler
and the mode machine. Integers only; the control behaviour depends only on
the samples and commands read and the tick count, never on the time base
(which is only measured).
"""

from __future__ import annotations

from core.records import (
    ActuatorCommand,
    ControllerState,
    Mode,
    ModeEvent,
    StatusFlag,
    TaskTiming,
    TickRecord,
)
from core.timebase import TICKS_PER_S
from firmware_py import reports
from firmware_py.battery import BatteryFilter
from firmware_py.calibration import GyroCalibration
from firmware_py.config import FirmwareConfig
from firmware_py.core import BalanceCore
from firmware_py.device_status import (
    BATTERY_LOW,
    BATTERY_LOW_CLEAR_TICKS,
    BATTERY_LOW_STANDSTILL_TICKS,
    BATTERY_LOW_STOP_TICKS,
    MOTORS_DISABLED,
    SENSOR_FAULT_MAX_TICKS,
    SENSOR_FAULT_SETTLE_TICKS,
    fault_name,
)
from firmware_py.device_status import ENCODER_FAULT as _ENCODER_FAULT
from firmware_py.device_status import GYRO_FAULT as _GYRO_FAULT
from firmware_py.device_status import TICK_FAULTS as _TICK_FAULTS
from firmware_py.drift import DriftTracker
from firmware_py.encoders import Encoders
from firmware_py.gains import FixedGains
from firmware_py.hal import Hal
from firmware_py.ranges import RangeTracker

_STALE = int(StatusFlag.LINK_STALE)
_CAL = int(Mode.CALIBRATING)
_BAL = int(Mode.BALANCING)
_FALLEN = int(Mode.FALLEN)
_STOPPED = int(Mode.STOPPED)
STOP_REQUESTED_REASON = "stop requested"  # the ModeEvent reason of a stop request (DriveCommand.stop)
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
        offset_slot = tr.add("gyro_offset_q20", "count", 20, 0, _GYRO_MAX_Q20)
        self.encoders = Encoders(tr.add("motor_l_deg", "deg", 0), tr.add("motor_r_deg", "deg", 0))
        self.battery = BatteryFilter(g, tr.add("battery_mv_q16", "mV", 16, g.battery_floor_mv << 16, g.battery_ceiling_mv << 16),
                                     tr.add("vmax_q16", "V", 16))
        self.drift = DriftTracker(g, offset_slot, tr.add("gyro_drift_q50", "count/tick", 50, -_DRIFT_LIMIT_Q50, _DRIFT_LIMIT_Q50))
        self.calibration = GyroCalibration(g)
        self._mode = _CAL
        self._tick = 0
        self._overruns = 0
        self._pending: list[ModeEvent] = []
        self._low_runs = 0
        self._sat_run = 0
        self._still_run = 0
        self._rest_psi_q24 = 0
        self._at_rest = False
        self._rotated = False
        self._stale_run = 0
        self._stale_ticks = 0
        self._stale_episodes = 0
        self._gyro_fault_run = 0  # consecutive fresh ticks with GYRO_FAULT
        self._encoder_fault_run = 0  # ... with ENCODER_FAULT
        self._motors_off_run = 0  # ... with MOTORS_DISABLED
        self._status_active = False  # one of those runs is on, or the battery standstill: the balance task's rare path
        self._watch_hold_ticks = 0  # FALLEN after a sensor fault: ticks until the stand-up watch starts (again)
        self._standstill = False  # BATTERY_LOW lasted BATTERY_LOW_STANDSTILL_TICKS: the drive command is ignored from then on
        self._low_since = -1  # tick of the supervisor run that started the BATTERY_LOW episode, -1: none
        self._low_last = -1  # tick of the last supervisor run that saw BATTERY_LOW

    # ------------------------------------------------------------------ public

    @property
    def mode(self) -> Mode:
        """The current operating mode."""
        return Mode(self._mode)

    @property
    def offset_q20(self) -> int:
        """The gyro offset estimate now (Q20 counts)."""
        return self.drift.offset_q20

    @property
    def drift_q50(self) -> int:
        """The learned gyro offset drift rate now (Q50 counts per tick)."""
        return self.drift.drift_q50

    def range_report(self) -> dict[str, dict]:
        """{variable: {"min", "max", "saturations", "q", "unit"}} of every fixed-point variable since start."""
        return self.tracker.report()

    def calibration_report(self) -> dict:
        """The gyro calibration: offset found, window restarts, converged, and the drift-tracked offset and drift rate now."""
        cal = self.calibration
        drift_q50 = self.drift.drift_q50
        report = reports.calibration_report(cal.offset_q20, self.drift.offset_q20, cal.restarts, cal.windows, cal.converged, cal.window_ticks)
        report["tracked_drift_q50"] = drift_q50
        report["tracked_drift_ucounts_per_s"] = (drift_q50 * TICKS_PER_S * 1_000_000 + (1 << 49)) >> 50
        return report

    def link_report(self) -> dict:
        """Link-stale ticks and episodes seen (HIL)."""
        return {"stale_ticks": self._stale_ticks, "stale_episodes": self._stale_episodes}

    # ------------------------------------------------------------------ tick

    def tick(self, hal: Hal) -> TickRecord:
        """One 4 ms base tick: read, stop request, balance task, supervisor task at its multiple, write; returns the TickRecord.

        Balancing, the balance task is: encoders, balance step, drift tracking, fall checks (one call per step, the checks inline).
        """
        t_start = hal.now_us()
        s = hal.read_sensors()
        c = hal.read_command()
        tb0 = hal.now_us()
        tick = self._tick
        g = self.gains
        if c.stop:
            self._stop()
        pwm_l = pwm_r = 0

        # ---- balance task
        status = s.status
        if status & _STALE:
            self._on_stale(tick)
        else:
            if self._stale_run:
                self._on_fresh(tick)
            gyro = s.gyro_adc
            enc_l = s.enc_l_deg
            enc_r = s.enc_r_deg
            fwd = c.forward
            turn = c.turn
            bits = 0
            if status & _TICK_FAULTS or self._status_active:  # rare: a device fault, or the end of one, or a battery standstill
                bits = self._device_faults(tick, status)
                if bits & _GYRO_FAULT:
                    gyro = (self.drift.offset_q20 + (1 << 19)) >> 20
                if bits & _ENCODER_FAULT:
                    enc_l = self.encoders.enc_l
                    enc_r = self.encoders.enc_r
                if self._standstill:
                    fwd = turn = 0
            mode = self._mode
            if mode == _BAL:
                ml, mr = self.encoders.unwrap(enc_l, enc_r)
                if bits:
                    pwm_l, pwm_r = self._balance_degraded(bits, fwd, turn, gyro, ml, mr)
                else:
                    core = self.core
                    drift = self.drift
                    pwm_l, pwm_r = core.step(fwd, turn, gyro, drift.offset_q20, ml, mr, self.battery.vmax_q16)
                    psi = core.psi_q24
                    drift.update(gyro, fwd, core.r_dot_q28, psi)
                    if psi > g.fall_psi_q24 or psi < -g.fall_psi_q24:
                        self._fall("pitch estimate beyond fall_psi_deg")
                        pwm_l = pwm_r = 0
                    elif core.u_q16 >= _PWM_FULL_Q16 or core.u_q16 <= -_PWM_FULL_Q16:
                        self._sat_run += 1
                        if self._sat_run >= g.fall_saturation_ticks:
                            self._fall("balancing PWM demand saturated for fall_saturation_s")
                            pwm_l = pwm_r = 0
                    else:
                        self._sat_run = 0
            else:
                self.encoders.latch(enc_l, enc_r)
                if mode == _CAL:
                    if not bits:
                        self._calibrate(gyro)
                elif mode == _FALLEN:
                    if self._watch_hold_ticks:
                        self._hold_stand_up_watch(tick)
                    else:
                        self._fallen(gyro)
        tb1 = hal.now_us()
        balance_us = tb1 - tb0
        if balance_us > g.balance_deadline_us:
            self._overruns += 1

        # ---- supervisor task
        supervisor_us = 0
        if tick % g.supervisor_period_ticks == 0:
            if not status & _STALE:
                self._supervise(tick, s.battery_mv, status)
            supervisor_us = hal.now_us() - tb1
            if supervisor_us > g.supervisor_deadline_us:
                self._overruns += 1
            if self._mode != _BAL:
                pwm_l = pwm_r = 0

        actuator = ActuatorCommand(pwm_l, pwm_r, self._mode)
        hal.write_actuators(actuator)
        self._tick = tick + 1
        core = self.core
        drift = self.drift
        state = ControllerState(
            drift.offset_q20,
            drift.drift_q50,
            core.psi_q24,
            core.psi_dot_q16,
            core.theta_q16,
            core.theta_lpf_q16,
            core.theta_dot_q16,
            core.theta_ref_q32,
            core.r_dot_q28,
            core.e_q32,
            self.battery.battery_mv_q16,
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

    def _stop(self) -> ModeEvent | None:
        """STOPPED (motors off), the event stamped with the tick now starting; None if already stopped."""
        if self._mode == _STOPPED:
            return None
        return self._transition(_STOPPED, STOP_REQUESTED_REASON)

    def _calibrate(self, gyro: int) -> None:
        """CALIBRATING: one gyro reading into the window; a completed window starts balancing from its offset."""
        cal = self.calibration
        offset = cal.add(gyro)
        if offset is not None:
            self.drift.restart(offset)
            self.core.reset()
            self.encoders.zero()
            self._sat_run = 0
            self._transition(_BAL, f"calibrated: gyro offset {q20_text(offset)} counts over {cal.window_ticks} ticks")

    def _fall(self, reason: str) -> None:
        self._still_run = 0
        self._at_rest = False
        self._rotated = False
        self._transition(_FALLEN, f"fallen: {reason}")

    def _fallen(self, gyro: int) -> None:
        """FALLEN: motors off; keep integrating the pitch; a rotation from rest followed by stillness = stood up."""
        g = self.gains
        core = self.core
        rate = (gyro << 20) - self.drift.offset_q20
        psi = core.psi_q24 + ((rate * g.psi_per_count_tick_q36 + (1 << 31)) >> 32)
        slot = core.psi_slot
        if not slot.mn <= psi <= slot.mx:
            psi = slot.track(psi)
        core.psi_q24 = psi
        if -g.standup_still_q20 <= rate <= g.standup_still_q20:
            self._still_run += 1
        else:
            self._still_run = 0
        if self._still_run >= g.standup_still_ticks:
            if self._rotated:
                self.calibration.restart()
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
            self.calibration.restart()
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
            self._fall(f"link stale for {run} ticks (> stale_max_s): pitch estimate not trusted")
        elif psi > g.fall_psi_q24 or psi < -g.fall_psi_q24:
            self._fall("pitch estimate beyond fall_psi_deg after a stale link")
        else:
            self._pending.append(ModeEvent(tick, _BAL, _BAL, f"link fresh again after {run} stale ticks: balancing resumed"))

    def _episode(self, tick: int, on: int, bit: int, run: int, onset_text: str) -> int:
        """One tick of a device fault episode: an event when it starts and when it ends; returns the new run length."""
        mode = self._mode
        if on:
            if run == 0:
                self._pending.append(ModeEvent(tick, mode, mode, f"{fault_name(bit)} reported by the device: {onset_text}"))
            return run + 1
        if run:
            self._pending.append(ModeEvent(tick, mode, mode, f"{fault_name(bit)} clear again after {run} ticks"))
        return 0

    def _device_faults(self, tick: int, status: int) -> int:
        """GYRO_FAULT, ENCODER_FAULT, MOTORS_DISABLED on a fresh tick: episode events and the mode's reaction; the bits to honour."""
        episode = self._episode
        self._gyro_fault_run = gyro_run = episode(tick, status & _GYRO_FAULT, _GYRO_FAULT, self._gyro_fault_run, "gyro reading not used")
        self._encoder_fault_run = enc_run = episode(tick, status & _ENCODER_FAULT, _ENCODER_FAULT, self._encoder_fault_run, "encoder counts not used")
        was_off = self._motors_off_run
        self._motors_off_run = off_run = episode(
            tick, status & MOTORS_DISABLED, MOTORS_DISABLED, was_off, "PWM 0, integrator and drive reference frozen"
        )
        bits = status & _TICK_FAULTS
        mode = self._mode
        if mode == _BAL:
            if was_off and not off_run:
                core = self.core  # the robot may have rolled while its motors were off: hold it where it is now
                core.theta_ref_q32 = core.theta_q16 << 16
            if gyro_run > SENSOR_FAULT_MAX_TICKS:
                self._sensor_fault_stop(_GYRO_FAULT, gyro_run)
            elif enc_run > SENSOR_FAULT_MAX_TICKS:
                self._sensor_fault_stop(_ENCODER_FAULT, enc_run)
        elif mode == _CAL:
            if bits:
                self.calibration.restart()
        elif mode == _FALLEN and bits & _GYRO_FAULT:
            self._watch_hold_ticks = SENSOR_FAULT_SETTLE_TICKS
        self._status_active = bool(gyro_run or enc_run or off_run or self._standstill)
        return bits

    def _sensor_fault_stop(self, bit: int, run: int) -> None:
        """A gyro or encoder fault lasting past SENSOR_FAULT_MAX_TICKS while balancing: motors off (FALLEN) until stood up again.

        The robot is still up when its motors go off: the stand-up watch waits SENSOR_FAULT_SETTLE_TICKS for it to fall and lie
        still, or the fall itself (still, rotated, still) would look like a stand-up.
        """
        self._watch_hold_ticks = SENSOR_FAULT_SETTLE_TICKS
        self._transition(
            _FALLEN, f"{fault_name(bit)} reported for {run} ticks (> SENSOR_FAULT_MAX_TICKS = {SENSOR_FAULT_MAX_TICKS}): "
                     "motors off until stood up again"
        )

    def _hold_stand_up_watch(self, tick: int) -> None:
        """FALLEN after a sensor fault: no stand-up watch yet (and no rest pitch) until the robot had time to fall and lie still."""
        self._still_run = 0
        self._at_rest = False
        self._rotated = False
        self._watch_hold_ticks -= 1
        if not self._watch_hold_ticks:
            self._pending.append(ModeEvent(tick, _FALLEN, _FALLEN, f"stand-up watch on: {SENSOR_FAULT_SETTLE_TICKS} ticks to lie still "
                                                                   "since the fault stop or the last GYRO_FAULT"))

    def _balance_degraded(self, bits: int, fwd: int, turn: int, gyro: int, ml: int, mr: int) -> tuple[int, int]:
        """A balancing tick with a tolerated sensor fault (its reading replaced) or the device's motors disabled
        (PWM 0, e, theta_ref, r_dot frozen)."""
        g = self.gains
        core = self.core
        off = bits & MOTORS_DISABLED
        e, tref, r = core.e_q32, core.theta_ref_q32, core.r_dot_q28
        pwm_l, pwm_r = core.step(fwd, turn, gyro, self.drift.offset_q20, ml, mr, self.battery.vmax_q16)
        psi = core.psi_q24
        if off:
            core.e_q32 = e
            core.theta_ref_q32 = tref
            core.r_dot_q28 = r
            pwm_l = pwm_r = 0
        elif not bits & _GYRO_FAULT:
            self.drift.update(gyro, fwd, core.r_dot_q28, psi)
        if psi > g.fall_psi_q24 or psi < -g.fall_psi_q24:
            self._fall("pitch estimate beyond fall_psi_deg")
            return 0, 0
        if off:
            self._sat_run = 0
        elif core.u_q16 >= _PWM_FULL_Q16 or core.u_q16 <= -_PWM_FULL_Q16:
            self._sat_run += 1
            if self._sat_run >= g.fall_saturation_ticks:
                self._fall("balancing PWM demand saturated for fall_saturation_s")
                return 0, 0
        else:
            self._sat_run = 0
        return pwm_l, pwm_r

    def _supervise(self, tick: int, battery_mv: int, status: int) -> None:
        """Supervisor task: the battery filter (Vmax for the PWM compensation), the low-battery stop, the device's BATTERY_LOW."""
        g = self.gains
        if self.battery.update(battery_mv) < g.battery_cutoff_mv << 16:
            self._low_runs += 1
            if self._low_runs >= g.battery_cutoff_runs and self._mode != _STOPPED:
                self._transition(_STOPPED, f"battery below battery_cutoff_mv for {self._low_runs} supervisor runs")
        else:
            self._low_runs = 0
        if status & BATTERY_LOW or self._low_since >= 0:
            self._battery_low(tick, battery_mv, status & BATTERY_LOW)

    def _battery_low(self, tick: int, battery_mv: int, low: int) -> None:
        """The device's BATTERY_LOW, once per supervisor run: reported, then a standstill, then STOPPED if it persists."""
        mode = self._mode
        if low:
            if self._low_since < 0:
                self._low_since = tick
                self._pending.append(ModeEvent(
                    tick, mode, mode,
                    f"BATTERY_LOW reported by the device (reading {battery_mv} mV): standstill in "
                    f"{BATTERY_LOW_STANDSTILL_TICKS} ticks, stop in {BATTERY_LOW_STOP_TICKS} ticks if it persists",
                ))
            self._low_last = tick
        elif tick - self._low_last >= BATTERY_LOW_CLEAR_TICKS:
            self._pending.append(ModeEvent(tick, mode, mode, f"BATTERY_LOW clear for {tick - self._low_last} ticks: episode over"))
            self._low_since = -1
            return
        held = tick - self._low_since
        if mode == _STOPPED:
            return
        if held >= BATTERY_LOW_STOP_TICKS:
            self._transition(_STOPPED, f"BATTERY_LOW reported for {held} ticks (BATTERY_LOW_STOP_TICKS): "
                                       "stopped before the battery reaches battery_floor_mv")
        elif held >= BATTERY_LOW_STANDSTILL_TICKS and not self._standstill:
            self._standstill = self._status_active = True
            self._pending.append(ModeEvent(tick, mode, mode, f"BATTERY_LOW reported for {held} ticks: drive command ignored from now on "
                                                             "(standstill before the stop)"))
