"""The firmware's reactions to the device's status bits (docs/firmware.md, "Device status bits").

On crafted samples (a closed-loop recording with bits set on chosen ticks), in SIL with the scenario
faults that raise each bit, and over HIL: `nxtway device` plays the same scenario behind a pty and the
bridge's log must carry the same mode events as the SIL log; every log replays bit-identical.
"""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import pytest
from test_fw_support import ReplayHal, closed_loop, schedule

import firmware_py.firmware as firmware_module
from core.records import DriveCommand, Mode, SensorSample, StatusFlag
from firmware_py.device_status import (
    BATTERY_LOW_STANDSTILL_TICKS,
    BATTERY_LOW_STOP_TICKS,
    SENSOR_FAULT_MAX_TICKS,
    SENSOR_FAULT_SETTLE_TICKS,
)
from firmware_py.firmware import Firmware
from hil_testing.harness import NXTWAY, bridge_result, start_bridge, start_device
from logs.reader import LogReader
from logs.schemas import MODE_TOPIC
from sim.scenario import load_scenario
from sim.sil import SilHal, run_scenario
from sim.world import CommandSchedule, World

pytestmark = pytest.mark.e2e

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
GYRO, ENC, LOW, OFF = (int(StatusFlag.GYRO_FAULT), int(StatusFlag.ENCODER_FAULT), int(StatusFlag.BATTERY_LOW),
                       int(StatusFlag.MOTORS_DISABLED))
START = 600  # the first flagged tick of the crafted runs: balancing since tick 249


@pytest.fixture(scope="module")
def recorded():
    """A closed-loop run balancing in place and driving (forward 40 from 1.5 s): samples and commands to craft from."""
    run, _, _ = closed_loop(1000, seed=51, commands=schedule((1.5, 40, 0)))
    assert run.modes[START - 1] == Mode.BALANCING and run.modes[-1] == Mode.BALANCING
    return run


def _flag(samples, ticks, bit, **values):
    """The samples with `bit` set (and fields replaced by `values`) on `ticks`."""
    out = list(samples)
    for i in ticks:
        out[i] = dataclasses.replace(out[i], status=out[i].status | bit, **values)
    return out


def _run(samples, commands, fw: Firmware | None = None):
    fw = fw or Firmware()
    hal = ReplayHal(samples, commands)
    return [fw.tick(hal) for _ in samples], fw


def _events(recs):
    return [(e.tick, Mode(e.from_mode).name, Mode(e.to_mode).name, e.reason) for r in recs for e in r.events]


# ---------------------------------------------------------------------------------------------- crafted samples


@pytest.mark.parametrize("bit,garbage", [(GYRO, {"gyro_adc": 1023}), (ENC, {"enc_l_deg": 10**6, "enc_r_deg": -(10**6)})])
def test_a_sensor_fault_of_five_ticks_is_ridden_through_without_using_the_reading(recorded, bit, garbage):
    """5 flagged ticks: still BALANCING, and what the flagged samples read leaves no trace (the same outputs with any values)."""
    ticks = range(START, START + SENSOR_FAULT_MAX_TICKS)
    held = {k: getattr(recorded.samples[START - 1], k) for k in garbage}
    a, _ = _run(_flag(recorded.samples, ticks, bit, **garbage), recorded.commands)
    b, _ = _run(_flag(recorded.samples, ticks, bit, **held), recorded.commands)
    assert [(r.actuator, r.state) for r in a] == [(r.actuator, r.state) for r in b]
    assert all(r.actuator.mode == Mode.BALANCING for r in a[START:])
    name = StatusFlag(bit).name
    assert [e for e in _events(a) if name in e[3]] == [
        (START, "BALANCING", "BALANCING", f"{name} reported by the device: {'gyro reading' if bit == GYRO else 'encoder counts'} not used"),
        (START + 5, "BALANCING", "BALANCING", f"{name} clear again after 5 ticks"),
    ]
    # the balancer kept working: PWM is not forced to 0 during the fault
    assert any(r.actuator.pwm_l != 0 for r in a[START:START + 5])


def test_a_gyro_fault_holds_the_pitch_and_the_offset(recorded):
    """A flagged gyro reading is replaced by the offset (rate 0 within half a count) and the drift tracker skips the tick."""
    a, fw = _run(_flag(recorded.samples, range(START, START + 5), GYRO, gyro_adc=0), recorded.commands)
    assert len({r.state.gyro_offset_q20 for r in a[START - 1:START + 5]}) == 1
    half_count_q24 = ((1 << 19) * fw.gains.psi_per_count_tick_q36 + (1 << 31)) >> 32  # one tick at half a count, Q24 rad
    dpsi = [abs(a[i].state.psi_q24 - a[i - 1].state.psi_q24) for i in range(START, START + 5)]
    assert max(dpsi) <= half_count_q24
    real = [abs(a[i].state.psi_q24 - a[i - 1].state.psi_q24) for i in range(START - 50, START)]
    assert max(real) > 4 * half_count_q24  # real readings move it far more: the bound above has teeth


@pytest.mark.parametrize("bit", [GYRO, ENC])
def test_a_sensor_fault_over_five_ticks_puts_the_motors_off(recorded, bit):
    """The 6th consecutive flagged tick: BALANCING -> FALLEN with the fault named, PWM 0 from that tick on."""
    a, _ = _run(_flag(recorded.samples, range(START, START + 40), bit), recorded.commands)
    stop = START + SENSOR_FAULT_MAX_TICKS
    assert a[stop - 1].actuator.mode == Mode.BALANCING and a[stop].actuator.mode == Mode.FALLEN
    name = StatusFlag(bit).name
    assert (stop, "BALANCING", "FALLEN", f"{name} reported for 6 ticks (> SENSOR_FAULT_MAX_TICKS = 5): motors off until stood up again") in _events(a)
    assert all(r.actuator.pwm_l == 0 and r.actuator.pwm_r == 0 for r in a[stop:])


def test_faults_of_five_ticks_separated_by_one_good_tick_never_stop(recorded):
    """The limit is on consecutive ticks: 5 flagged, 1 good, 5 flagged... keeps balancing."""
    ticks = [i for i in range(START, START + 60) if (i - START) % 6 != 5]
    a, _ = _run(_flag(recorded.samples, ticks, GYRO), recorded.commands)
    assert all(r.actuator.mode == Mode.BALANCING for r in a[START:])


@pytest.mark.parametrize("bit", [GYRO, ENC, OFF])
def test_calibration_waits_for_a_whole_window_without_the_fault(bit):
    """CALIBRATING: a flagged sample restarts the window; balancing starts a full window after the last one."""
    samples = [SensorSample(4000 * i, 600, 0, 0, 8000, bit if 100 <= i < 110 else 0) for i in range(500)]
    recs, fw = _run(samples, [DriveCommand(0, 0)] * 500)
    n = fw.config.calib_window_ticks
    first_bal = next(i for i, r in enumerate(recs) if r.actuator.mode == Mode.BALANCING)
    assert first_bal == 110 + n - 1
    assert all(r.actuator.pwm_l == 0 for r in recs[:first_bal])


def test_motors_disabled_freeze_the_integrator_and_the_references_and_balancing_resumes(recorded):
    """MOTORS_DISABLED while driving: PWM 0, e, theta_ref and r_dot frozen, the pitch still estimated; then theta_ref re-anchored."""
    end = START + 25
    a, fw = _run(_flag(recorded.samples, range(START, end), OFF), recorded.commands)
    before = a[START - 1].state
    during = a[START:end]
    assert all(r.actuator.mode == Mode.BALANCING and r.actuator.pwm_l == r.actuator.pwm_r == 0 for r in during)
    assert all((r.state.e_q32, r.state.theta_ref_q32, r.state.r_dot_q28) == (before.e_q32, before.theta_ref_q32, before.r_dot_q28) for r in during)
    assert len({r.state.psi_q24 for r in during}) > 1 and len({r.state.theta_q16 for r in during}) > 1
    # resumed: theta_ref starts again from the wheel angle of the last disabled tick, plus one tick of r_dot
    g = fw.gains
    r_dot = a[end].state.r_dot_q28
    assert a[end].state.theta_ref_q32 == (a[end - 1].state.theta_q16 << 16) + ((r_dot * g.dt_q34 + (1 << 29)) >> 30)
    assert a[end].actuator.pwm_l != 0 and all(r.actuator.mode == Mode.BALANCING for r in a[end:])
    assert [e[3] for e in _events(a) if "MOTORS_DISABLED" in e[3]] == [
        "MOTORS_DISABLED reported by the device: PWM 0, integrator and drive reference frozen",
        "MOTORS_DISABLED clear again after 25 ticks",
    ]
    # the commanded speed still reaches the reference afterwards
    assert a[-1].state.r_dot_q28 > r_dot


def test_without_the_freeze_the_integrator_winds_up(recorded):
    """Counter-experiment: the same ticks with the bit cleared (what 1.2.0 saw) move e and theta_ref during the episode."""
    a, _ = _run(recorded.samples, recorded.commands)
    before, last = a[START - 1].state, a[START + 24].state
    assert last.e_q32 != before.e_q32 and last.theta_ref_q32 != before.theta_ref_q32


def _battery_loop(low_ticks, ticks):
    """Closed loop driving at forward 50 from 1.5 s, the device reporting BATTERY_LOW on `low_ticks`."""
    def events(tick, plant):
        plant.sensors.set_forced_status(LOW if tick in low_ticks else 0)

    return closed_loop(ticks, seed=52, commands=schedule((1.5, 50, 0)), events=events)


def test_battery_low_is_reported_then_the_robot_stands_still_then_stops():
    """BATTERY_LOW from tick 1000: reported at once, drive command ignored 2 s later, STOPPED 5 s later with the robot at rest."""
    start = 1000
    run, fw, plant = _battery_loop(set(range(start, 4000)), 2400)
    recs, _ = _run(run.samples, run.commands)  # the same inputs again, to read the records
    ev = _events(recs)
    assert ev[1][:3] == (start, "BALANCING", "BALANCING") and ev[1][3].startswith("BATTERY_LOW reported by the device (reading ")
    assert ev[2] == (start + BATTERY_LOW_STANDSTILL_TICKS, "BALANCING", "BALANCING",
                     "BATTERY_LOW reported for 500 ticks: drive command ignored from now on (standstill before the stop)")
    stop = start + BATTERY_LOW_STOP_TICKS
    assert ev[3] == (stop, "BALANCING", "STOPPED",
                     "BATTERY_LOW reported for 1250 ticks (BATTERY_LOW_STOP_TICKS): stopped before the battery reaches battery_floor_mv")
    assert recs[stop - 1].actuator.mode == Mode.BALANCING and all(r.actuator.mode == Mode.STOPPED and r.actuator.pwm_l == 0 for r in recs[stop:])
    assert all(c.forward == 50 for c in run.commands[start:])  # the command read is unchanged; the firmware ignores it
    r_dot_driving = recs[start + BATTERY_LOW_STANDSTILL_TICKS].state.r_dot_q28
    assert r_dot_driving > (3 << 28)  # about 3.75 rad/s at forward 50
    assert 0 <= recs[stop - 1].state.r_dot_q28 < r_dot_driving // 10  # 3 s of the 1 s filter: about 5 % left
    assert not any(run.fallen[:stop])


def test_a_flickering_battery_low_is_one_episode_and_a_clear_second_ends_it():
    """One supervisor run in four flagged: one episode, STOPPED 5 s after its start; a bit clear for 1 s ends an episode."""
    flicker = {t for t in range(1000, 4000) if (t // 25) % 4 == 0}
    run, _, _ = _battery_loop(flicker, 2400)
    recs, _ = _run(run.samples, run.commands)
    assert sum("BATTERY_LOW reported by the device" in e[3] for e in _events(recs)) == 1
    assert recs[1000 + BATTERY_LOW_STOP_TICKS].actuator.mode == Mode.STOPPED
    short = set(range(1000, 1100))  # 0.4 s, then clear
    run, _, _ = _battery_loop(short, 2400)
    recs, _ = _run(run.samples, run.commands)
    ev = [e for e in _events(recs) if "BATTERY_LOW" in e[3]]
    assert len(ev) == 2 and ev[1][0] == 1075 + 250 and ev[1][3] == "BATTERY_LOW clear for 250 ticks: episode over"
    assert recs[-1].actuator.mode == Mode.BALANCING and run.commands[-1].forward == 50 and recs[-1].state.r_dot_q28 > (3 << 28)


def test_a_stale_tick_neither_advances_nor_ends_a_fault_episode(recorded):
    """LINK_STALE samples carry the last good bits: 3 flagged + 10 stale + 2 flagged = 5 consecutive fault ticks, ridden through."""
    samples = _flag(recorded.samples, list(range(START, START + 3)) + list(range(START + 13, START + 15)), GYRO)
    samples = _flag(samples, range(START + 3, START + 13), int(StatusFlag.LINK_STALE) | GYRO)
    a, _ = _run(samples, recorded.commands)
    gyro_events = [e for e in _events(a) if "GYRO_FAULT" in e[3]]
    assert [e[0] for e in gyro_events] == [START, START + 15] and "after 5 ticks" in gyro_events[1][3]


# ---------------------------------------------------------------------------------------------- SIL


def _mode_events(path) -> list[tuple[int, str, str, str]]:
    with LogReader(path) as reader:
        out = [(m.data["tick"], m.data["from_name"], m.data["to_name"], m.data["reason"]) for m in reader.messages([MODE_TOPIC])]
        assert reader.problems == []
    return out


def _replays_identical(path) -> None:
    proc = subprocess.run([*NXTWAY, "replay", str(path), "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert '"identical":true' in proc.stdout, proc.stdout


@pytest.fixture(scope="module")
def sil_faults(tmp_path_factory):
    path = tmp_path_factory.mktemp("sil") / "device_faults.mcap"
    result = run_scenario(load_scenario(SCENARIOS / "device_faults.toml"), path)
    return result, path


@pytest.fixture(scope="module")
def sil_battery(tmp_path_factory):
    path = tmp_path_factory.mktemp("sil") / "device_battery_low.mcap"
    result = run_scenario(load_scenario(SCENARIOS / "device_battery_low.toml"), path)
    return result, path


def test_sil_device_faults_scenario_reacts_as_documented(sil_faults):
    """Motors disabled 0.1 s and a 3-tick gyro fault ridden through; 0.5 s gyro and 0.3 s encoder faults: FALLEN, stood up, balancing."""
    result, path = sil_faults
    assert result.passed, result.criteria
    ev = _mode_events(path)
    names = [(t, f, to) for t, f, to, _r in ev]
    assert (1000, "BALANCING", "BALANCING") in names and (1025, "BALANCING", "BALANCING") in names  # motors off at 4.0 s, back at 4.1 s
    assert (1500, "BALANCING", "BALANCING") in names and (1503, "BALANCING", "BALANCING") in names
    falls = [(t, r) for t, f, to, r in ev if to == "FALLEN" and f == "BALANCING"]
    assert [t for t, _ in falls] == [2005, 4505]
    assert falls[0][1].startswith("GYRO_FAULT reported for 6 ticks") and falls[1][1].startswith("ENCODER_FAULT reported for 6 ticks")
    watch = [t for t, f, to, r in ev if r.startswith("stand-up watch on")]
    # SENSOR_FAULT_SETTLE_TICKS counted from the last GYRO_FAULT tick (2124) and from the encoder fault stop (4505), that tick included
    assert watch == [2124 + SENSOR_FAULT_SETTLE_TICKS - 1, 4505 + SENSOR_FAULT_SETTLE_TICKS - 1]
    assert [to for _t, _f, to, _r in ev][-1] == "BALANCING"
    assert result.summary["fall_time_s"] > 8.0  # the first fall is the gyro fault's: motors disabled for 0.1 s did not drop it


def test_without_the_stand_up_wait_a_fault_stop_balances_a_lying_robot(monkeypatch):
    """Counter-experiment: with SENSOR_FAULT_SETTLE_TICKS = 0 the fall after an encoder fault stop reads as a stand-up."""
    monkeypatch.setattr(firmware_module, "SENSOR_FAULT_SETTLE_TICKS", 0)
    scenario = load_scenario(SCENARIOS / "device_faults.toml")
    world = World(scenario)
    hal = SilHal(world, CommandSchedule(scenario))
    fw = Firmware()
    started_lying = 0
    for _ in range(scenario.ticks):
        rec = fw.tick(hal)
        if any(e.to_mode == Mode.BALANCING for e in rec.events) and world.plant.fallen:
            started_lying += 1
    assert started_lying >= 1  # it did after the encoder fault at 18 s (found so by the first version of this scenario)


def test_sil_battery_low_scenario_stops_the_robot_at_rest(sil_battery):
    result, path = sil_battery
    assert result.passed, result.criteria
    ev = _mode_events(path)
    assert [(t, to) for t, _f, to, r in ev if "BATTERY_LOW" in r] == [(1500, "BALANCING"), (2000, "BALANCING"), (2750, "STOPPED")]
    with LogReader(path) as reader:
        theta = {m.data["tick"]: m.data["theta_rad"] for m in reader.messages(["/plant/truth"]) if m.data["tick"] in (1375, 1500, 2625, 2750)}
    driving, stopping = (theta[1500] - theta[1375]) / 0.5, (theta[2750] - theta[2625]) / 0.5  # mean wheel speeds over 0.5 s, rad/s
    assert driving > 3.0 and abs(stopping) < 0.2 * driving  # measured 3.32 and 0.55 rad/s


def test_sil_gyro_fault_too_long_is_an_expected_failure(tmp_path):
    result = run_scenario(load_scenario(SCENARIOS / "expected_fail" / "too_long_a_gyro_fault.toml"), tmp_path / "x.mcap")
    assert not result.passed
    assert {c["name"]: c["passed"] for c in result.criteria}["upright"] is False


def test_sil_logs_replay_bit_identical(sil_faults, sil_battery):
    _replays_identical(sil_faults[1])
    _replays_identical(sil_battery[1])


# ---------------------------------------------------------------------------------------------- HIL


@pytest.mark.parametrize("name", ["device_faults", "device_battery_low"])
def test_over_hil_the_device_raises_the_faults_and_the_firmware_reacts_the_same(tmp_path, name, sil_faults, sil_battery):
    """`nxtway device --scenario` raises the bits behind a pty; the bridge's log has the SIL run's mode events, and replays identical."""
    scenario = SCENARIOS / f"{name}.toml"
    out = tmp_path / "hil.mcap"
    device = start_device("--scenario", str(scenario))
    # --stale-timeout 1: only a machine stall of 100 ms could otherwise make a tick stale, and this test is not about that
    rc, result, err = bridge_result(start_bridge(device.port, "--scenario", str(scenario), "--out", str(out), "--stale-timeout", "1"), timeout_s=300)
    drc, dres = device.result(timeout_s=60)
    assert result["ended"] == "completed", err
    assert drc == 0 and dres["ended"] == "stopped: the host sent STOP"
    sil_path = (sil_faults if name == "device_faults" else sil_battery)[1]
    hil_events = _mode_events(out)
    assert hil_events == _mode_events(sil_path)
    wanted = (("GYRO_FAULT reported for 6", "ENCODER_FAULT reported for 6", "MOTORS_DISABLED clear again") if name == "device_faults"
              else ("BATTERY_LOW reported for 1250",))
    for text in wanted:
        assert any(r.startswith(text) for _t, _f, _to, r in hil_events), text
    _replays_identical(out)
