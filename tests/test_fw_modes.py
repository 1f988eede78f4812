"""Calibration, the mode machine and the supervisor: every transition, with motors off where they must be."""

from __future__ import annotations

import math

import numpy as np
from test_fw_support import ReplayHal, closed_loop

from core.records import ActuatorCommand, DriveCommand, Mode, ModeEvent, SensorSample, StatusFlag
from firmware_py.config import FirmwareConfig
from firmware_py.firmware import STOP_REQUESTED_REASON, Firmware
from plant.sim import BatteryConfig, GyroConfig

ZERO = DriveCommand(0, 0)


def _feed(fw: Firmware, gyro, battery_mv=8000, enc=None):
    """Run the firmware on a gyro sequence (encoders still unless given); returns the records."""
    samples = [SensorSample(4000 * i, int(g), 0 if enc is None else enc[i], 0 if enc is None else enc[i],
                            battery_mv if np.isscalar(battery_mv) else int(battery_mv[i]), 0)
               for i, g in enumerate(gyro)]
    hal = ReplayHal(samples, [ZERO] * len(samples))
    return [fw.tick(hal) for _ in samples]


def test_calibration_converges_on_a_still_robot():
    """Noise of 0.7 count around 601.3: the offset is the window mean, first window, no restart."""
    rng = np.random.Generator(np.random.PCG64(41))
    gyro = np.floor(601.3 + 0.7 * rng.standard_normal(400) + 0.5)
    fw = Firmware()
    recs = _feed(fw, gyro)
    rep = fw.calibration_report()
    n = fw.config.calib_window_ticks
    assert rep["converged"] and rep["window_restarts"] == 0
    assert rep["offset_q20"] == round(gyro[:n].mean() * 2**20)
    assert abs(rep["offset_counts"] - 601.3) < 0.15
    assert recs[n - 2].actuator.mode == Mode.CALIBRATING and recs[n - 1].actuator.mode == Mode.BALANCING
    assert all(r.actuator.pwm_l == 0 and r.actuator.pwm_r == 0 for r in recs[: n - 1])
    assert recs[n - 1].events[0].from_mode == Mode.CALIBRATING and "calibrated" in recs[n - 1].events[0].reason


def test_calibration_rejects_a_moving_robot():
    """A robot rocked by hand (+-15 deg/s) for 3 s: the window restarts and the offset only comes from the still part."""
    rng = np.random.Generator(np.random.PCG64(42))
    t = np.arange(1500) * 0.004
    moving = 598 + 15 * np.sin(2 * math.pi * 1.5 * t[:750]) + 0.5 * rng.standard_normal(750)
    still = 598 + 0.5 * rng.standard_normal(750)
    gyro = np.floor(np.concatenate([moving, still]) + 0.5)
    fw = Firmware()
    recs = _feed(fw, gyro)
    rep = fw.calibration_report()
    first_bal = next(i for i, r in enumerate(recs) if r.actuator.mode == Mode.BALANCING)
    window = fw.config.calib_window_ticks
    # the accepted window may start in the last slow part of the motion, but only where the spread stays within limits
    assert first_bal >= 750 + window - 1 - 25
    accepted = gyro[first_bal + 1 - window : first_bal + 1]
    assert accepted.max() - accepted.min() <= fw.config.calib_max_spread_counts
    assert rep["window_restarts"] >= 5
    assert rep["offset_q20"] == round(accepted.mean() * 2**20)
    assert abs(rep["offset_counts"] - 598.0) < 0.3


def test_calibration_never_converges_while_moving():
    """Moving all along: never balancing, motors never on, converged stays false."""
    t = np.arange(2000) * 0.004
    gyro = np.floor(600 + 30 * np.sin(2 * math.pi * 0.7 * t) + 0.5)
    fw = Firmware()
    recs = _feed(fw, gyro)
    assert {r.actuator.mode for r in recs} == {Mode.CALIBRATING}
    assert not fw.calibration_report()["converged"]
    assert all(r.actuator.pwm_l == 0 for r in recs)


def test_fall_motors_off_stand_up_recalibrate_balance():
    """A hard shove: FALLEN (motors off) -> the operator stands it up -> CALIBRATING -> BALANCING again, each an event."""
    def shove(tick, plant):
        if tick == 1000:
            plant.set_external(force_n=25.0)
        elif tick == 1050:
            plant.set_external()

    run, fw, plant = closed_loop(3500, seed=43, events=shove, stand_up_after_ticks=250)
    modes = run.modes
    fall = modes.index(Mode.FALLEN)
    assert 1000 < fall < 1100
    recal = modes.index(Mode.CALIBRATING, fall)
    rebal = modes.index(Mode.BALANCING, recal)
    assert all(p == (0, 0) for p in run.pwm[fall:rebal])
    assert not plant.fallen and modes[-1] == Mode.BALANCING
    assert max(abs(p) for p in run.truth_psi[rebal + 250:]) < 0.1
    # the firmware only recalibrated after the robot was upright again (the operator held it)
    assert not any(run.fallen[recal:rebal])
    fresh = Firmware()
    hal = ReplayHal(run.samples, run.commands)
    events = [e for _ in run.samples for e in fresh.tick(hal).events]
    assert [(e.from_mode, e.to_mode) for e in events] == [(0, 1), (1, 2), (2, 0), (0, 1)]
    assert "pitch estimate" in events[1].reason and "stood up" in events[2].reason
    assert fresh.calibration_report()["windows_completed"] == 2


def test_lying_still_is_not_a_stand_up():
    """A fallen robot left lying: it stays FALLEN, motors off, however long it lies still."""
    def shove(tick, plant):
        if tick == 600:
            plant.set_external(force_n=25.0)
        elif tick == 650:
            plant.set_external()

    run, _, _ = closed_loop(3000, seed=44, events=shove, stand_up_after_ticks=None)
    fall = run.modes.index(Mode.FALLEN)
    assert set(run.modes[fall:]) == {Mode.FALLEN}
    assert all(p == (0, 0) for p in run.pwm[fall:])


def test_sustained_saturation_is_a_fall():
    """PWM pinned at 100 % (wheel angle running away) for fall_saturation_s with a small pitch: FALLEN."""
    cfg = FirmwareConfig(fall_saturation_s=0.5)
    n = cfg.calib_window_ticks
    ticks = n + 400
    enc = [0] * n + [50 * k for k in range(400)]
    fw = Firmware(cfg)
    recs = _feed(fw, [600] * ticks, enc=enc)
    sat_start = next(i for i, r in enumerate(recs) if abs(r.actuator.pwm_l) == 100)
    fall = next(i for i, r in enumerate(recs) if r.actuator.mode == Mode.FALLEN)
    assert fall - sat_start == 125 - 1
    assert "saturated" in recs[fall].events[0].reason
    assert all(r.actuator.pwm_l == 0 for r in recs[fall:])
    assert abs(recs[fall].state.psi_q24) < 1 << 20


def _stop_from(commands: list[DriveCommand], tick: int) -> list[DriveCommand]:
    """The same commands with the stop flag set from `tick` on."""
    return commands[:tick] + [DriveCommand(c.forward, c.turn, 1) for c in commands[tick:]]


def test_stop_request_through_the_hal():
    """DriveCommand.stop while driving: STOPPED in that very tick, its record carries the event, motors off from then on."""
    from test_fw_support import schedule

    run, _, _ = closed_loop(800, seed=45, commands=schedule((1.5, 40, 20)))
    assert run.pwm[613] != (0, 0)
    fw = Firmware()
    hal = ReplayHal(run.samples, _stop_from(run.commands, 613))  # not a supervisor tick: the stop alone cuts the motors
    recs = [fw.tick(hal) for _ in run.samples]
    assert {r.actuator.mode for r in recs[500:613]} == {Mode.BALANCING} and any(r.actuator.pwm_l for r in recs[500:613])
    assert recs[613].events == (ModeEvent(613, Mode.BALANCING, Mode.STOPPED, STOP_REQUESTED_REASON),)
    assert all(r.actuator == ActuatorCommand(0, 0, Mode.STOPPED) for r in recs[613:])
    assert not any(r.events for r in recs[614:])  # a stop flag held on does not stop again


def _stale_from_600(samples: list[SensorSample]) -> list[SensorSample]:
    """Ticks 600..604 LINK_STALE (last good values, a wild gyro that must not be integrated)."""
    out = list(samples)
    last = out[599]
    for i in range(600, 605):
        out[i] = SensorSample(last.device_time_us, 700, last.enc_l_deg, last.enc_r_deg, last.battery_mv, int(StatusFlag.LINK_STALE))
    return out


def test_stop_request_on_a_stale_tick_is_honoured():
    """A stop that arrives with a LINK_STALE sample stops all the same: the stop event, then the stale event, in that tick."""
    run, _, _ = closed_loop(800, seed=45)
    fw = Firmware()
    hal = ReplayHal(_stale_from_600(run.samples), _stop_from(run.commands, 600))
    recs = [fw.tick(hal) for _ in run.samples]
    assert recs[599].actuator.mode == Mode.BALANCING
    assert recs[600].events == (
        ModeEvent(600, Mode.BALANCING, Mode.STOPPED, STOP_REQUESTED_REASON),
        ModeEvent(600, Mode.STOPPED, Mode.STOPPED, "link stale: no fresh sample, motors off, nothing integrated"),
    )
    assert recs[605].events == (ModeEvent(605, Mode.STOPPED, Mode.STOPPED, "link fresh again after 5 stale ticks"),)
    assert all(r.actuator == ActuatorCommand(0, 0, Mode.STOPPED) for r in recs[600:])


def test_low_battery_stops_after_sustained_time():
    """Battery below the cutoff for battery_cutoff_s: STOPPED; a short dip below it is not enough."""
    cfg = FirmwareConfig()
    n = 2500
    mv = np.full(n, 7500)
    mv[600:700] = 5000  # 0.4 s dip: the filtered value dips, but not for long enough
    mv[1200:] = 5400
    fw = Firmware(cfg)
    recs = _feed(fw, [600] * n, battery_mv=mv)
    modes = [r.actuator.mode for r in recs]
    stop = modes.index(Mode.STOPPED)
    assert Mode.STOPPED not in modes[:1200]
    # filter (1 s) to reach the cutoff plus 2 s below it, in 100 ms supervisor runs
    assert 1200 + 500 <= stop <= 1200 + 500 + 350
    assert "battery" in recs[stop].events[0].reason
    assert all(r.actuator.pwm_l == 0 for r in recs[stop:])


def test_low_battery_plant_still_balances():
    """A 6.9 V battery under load: no stop, PWM compensation keeps it upright."""
    run, fw, plant = closed_loop(4000, seed=46, battery=BatteryConfig(initial_mv=6900.0))
    assert run.modes[-1] == Mode.BALANCING and not any(run.fallen)


def test_drift_compensation_keeps_it_up_for_five_minutes():
    """SIL: a gyro drifting 0.05 counts/s (15 counts in 5 min) stays balanced, near where it started, and the estimate stays close."""
    run, fw, plant = closed_loop(75000, seed=47, gyro=GyroConfig(offset_counts=598.0, drift_counts_per_s=0.05))
    assert not any(run.fallen) and run.modes[-1] == Mode.BALANCING
    assert max(abs(p) for p in run.truth_psi[1000:]) < math.radians(3)
    assert abs(plant.truth().x_m) < 0.2
    # the tracked offset follows 15 counts of drift to within a count (it also absorbs the robot's slow real rocking)
    true_offset = plant.gyro_offset_counts()
    assert abs(fw.offset_q20 / 2**20 - true_offset) < 1.0


def test_without_drift_compensation_the_same_robot_fails():
    """The counter-experiment: tracking off, the same drifting gyro brings the robot down within the 5 minutes."""
    cfg = FirmwareConfig(drift_tau_s=0.0, drift_psi_tau_s=0.0)
    run, _, _ = closed_loop(75000, seed=47, config=cfg, gyro=GyroConfig(offset_counts=598.0, drift_counts_per_s=0.05))
    assert Mode.FALLEN in run.modes


def test_a_wheel_saturated_by_the_turn_term_is_not_a_fall():
    """Full forward and full turn on a fresh battery with a turn gain of 62.5 (the EV3 files'; the NXT default 25.0 gives a
    full turn 25 % and saturates no wheel): one wheel sits at 100 % for seconds, the robot balances, no fall declared."""
    from test_fw_support import schedule

    run, _, _ = closed_loop(4000, seed=5, config=FirmwareConfig(k_phidot=62.5), commands=schedule((1.5, 100, 100)))
    assert sum(1 for p in run.pwm if 100 in map(abs, p)) > 1000
    assert Mode.FALLEN not in run.modes and not any(run.fallen)


def test_drift_tracking_holds_while_the_robot_accelerates():
    """A forward step of 50 at 8 s: for the 2 s the speed reference needs to come within 0.5 rad/s of the commanded
    3.75 rad/s the learned drift rate stays frozen and the offset advances by exactly that rate (the remainder carried);
    before and after, the tracker runs. A turn command alone does not hold (turning does not lean the body)."""
    from test_fw_support import schedule

    gyro = GyroConfig(offset_counts=601.0, drift_counts_per_s=0.04)
    run, _, _ = closed_loop(4000, seed=48, gyro=gyro, commands=schedule((4.0, 0, 60), (6.0, 0, 0), (8.0, 50, 0)))
    fw = Firmware()
    hal = ReplayHal(run.samples, run.commands)
    drift, offset = [], []
    for _ in run.samples:
        fw.tick(hal)
        drift.append(fw.drift_q50)
        offset.append(fw.offset_q20)
    step = 2000
    held = [k for k in range(1000, 4000) if drift[k] == drift[k - 1]]
    # after the n-th tick of the step r_dot = 3.75 (1 - 0.996^n): 3.75 x 0.996^n > 0.5 for n = 1 .. 502 (n < 502.7)
    assert held[0] == step and held[-1] == step + 501 and len(held) == 502
    d = drift[step]
    assert d != 0
    moved = (offset[step + 501] - offset[step - 1]) << 30
    assert abs(moved - 502 * d) <= 1 << 30  # the offset followed only the learned drift, to one Q20 LSB
    assert all(drift[k] != drift[k - 1] for k in range(1000, 1500))  # the turn (4..6 s) did not hold
    off = FirmwareConfig(drift_hold_rdot_rad_s=0.0)
    fw_off = Firmware(off)
    hal = ReplayHal(run.samples, run.commands)
    frozen = 0
    prev = None
    for _ in run.samples:
        fw_off.tick(hal)
        frozen += fw_off.drift_q50 == prev and fw_off.mode == Mode.BALANCING
        prev = fw_off.drift_q50
    assert frozen < 20  # with the hold off, the learned drift rate moves nearly every tick
