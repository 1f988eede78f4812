"""The scenario-driven world: events take effect at their tick and end on time; the operator holds,
releases and stands up the robot; the command schedule holds each step until the next."""

from __future__ import annotations

import pytest

from core.records import ActuatorCommand, DriveCommand, Mode, StatusFlag
from sim.scenario import STATUS_FAULT_KINDS, parse_scenario
from sim.world import STATUS_BITS, CommandSchedule, World

BASE = "duration_s = 10.0\nseed = 4\n"
CAL = ActuatorCommand(0, 0, Mode.CALIBRATING)
BAL = ActuatorCommand(0, 0, Mode.BALANCING)


def _world(extra: str) -> World:
    return World(parse_scenario(BASE + extra, "w.toml"))


def _advance_to(world: World, tick: int, command: ActuatorCommand = CAL) -> None:
    while world.tick < tick:
        world.read_sensors()
        world.apply(command)


def test_the_operator_holds_until_the_firmware_balances_then_lets_go():
    w = _world("[operator]\nrelease_tilt_deg = 2.0\n")
    _advance_to(w, 50)
    assert w.truth().held and w.truth().psi_rad == 0.0
    w.read_sensors()
    w.apply(BAL)
    t = w.truth()
    assert not t.held and t.psi_rad > 0.03  # released at 2 deg, falling forward


def test_in_hands_while_held_and_standing_up_not_while_free_or_fallen():
    w = _world("[operator]\nstand_up_after_s = 0.2\n")
    _advance_to(w, 10)
    assert w.in_hands and w.truth().held
    w.read_sensors()
    w.apply(BAL)
    assert not w.in_hands
    w.plant.set_state(psi_rad=1.0)  # past the fall angle: it falls on the next tick
    states = []
    for _ in range(250):
        w.read_sensors()
        w.apply(CAL)  # calibrating: the operator does not let go once it has stood the robot up
        p = w.plant
        states.append((p.fallen, p.held, p.standing_up, w.in_hands))
    assert (True, False, False, False) in states  # lying on the floor: not in the operator's hands
    assert (False, False, True, True) in states  # being stood up: in hands though truth().held is False
    assert all(in_hands == (held or standing) for fallen, held, standing, in_hands in states)
    assert states[-1] == (False, True, False, True) and w.truth().held  # stood up, then held


def test_gyro_stuck_fault_holds_the_adc_for_its_duration_only():
    w = _world("[[faults]]\nkind = 'gyro_stuck'\nt_s = 0.4\nduration_s = 0.2\ncounts = 900\n")
    readings = []
    for _ in range(200):
        readings.append(w.read_sensors().gyro_adc)
        w.apply(CAL)
    assert all(r == 900 for r in readings[100:150])
    assert all(r != 900 for r in readings[:100]) and all(r != 900 for r in readings[150:])


@pytest.mark.parametrize("kind", STATUS_FAULT_KINDS)
def test_a_status_fault_sets_its_bit_for_its_duration_only(kind):
    w = _world(f"[[faults]]\nkind = '{kind}'\nt_s = 0.4\nduration_s = 0.2\n")
    status = []
    for _ in range(200):
        status.append(w.read_sensors().status)
        w.apply(CAL)
    bit = STATUS_BITS[kind]
    assert bit == int(StatusFlag[kind.upper()])
    assert all(s == bit for s in status[100:150]) and all(s == 0 for s in status[:100] + status[150:])


def test_overlapping_status_faults_set_both_bits_and_each_ends_on_its_own_tick():
    w = _world("[[faults]]\nkind = 'gyro_fault'\nt_s = 0.1\nduration_s = 0.2\n[[faults]]\nkind = 'encoder_fault'\nt_s = 0.2\nduration_s = 0.2\n"
               "[[faults]]\nkind = 'gyro_fault'\nt_s = 0.15\nduration_s = 0.02\n")
    status = []
    for _ in range(120):
        status.append(w.read_sensors().status)
        w.apply(CAL)
    g, e = int(StatusFlag.GYRO_FAULT), int(StatusFlag.ENCODER_FAULT)
    assert status[24] == 0 and status[25] == g and status[50] == g | e and status[74] == g | e and status[75] == e
    assert status[99] == e and status[100] == 0


def test_motors_disabled_gives_the_plant_0_v_whatever_the_firmware_writes():
    """The same released robot driven at PWM 60: with the fault its motors get no voltage, without it (and after it) they do."""
    volts = []
    for extra in ("", "[[faults]]\nkind = 'motors_disabled'\nt_s = 0.2\nduration_s = 0.1\n"):
        w = _world(extra)
        _advance_to(w, 10)
        drive = ActuatorCommand(60, 60, Mode.BALANCING)
        _advance_to(w, 70, drive)  # the fault is on from tick 50 to tick 74
        t = w.truth()
        volts.append((t.v_l_v, t.v_r_v))
        _advance_to(w, 76, drive)
        volts.append((w.truth().v_l_v,))
    (free_vl, free_vr), _after_free, (off_vl, off_vr), (after_vl,) = volts
    assert free_vl > 3.0 and free_vr > 3.0 and off_vl == off_vr == 0.0
    assert after_vl > 3.0  # the motors get the firmware's PWM again once the fault ends


def test_push_starts_and_ends_on_its_ticks():
    w = _world("[[disturbances]]\nkind = 'push'\nt_s = 0.2\nduration_s = 0.04\npitch_torque_nm = 0.5\n")
    w.plant.release(0.0)
    w.plant.set_state(psi_rad=0.0)
    seen = []
    for _ in range(70):
        w.read_sensors()
        seen.append(w.truth().psi_dot_rad_s)
        w.apply(ActuatorCommand(0, 0, Mode.BALANCING))
    assert all(abs(v) < 1e-9 for v in seen[:51])
    assert seen[55] > seen[51]  # the push accelerates the body while it lasts


def test_encoder_glitch_is_a_one_off_jump():
    w = _world("[[faults]]\nkind = 'encoder_glitch'\nt_s = 0.1\ncounts = 45\n")
    before = w.read_sensors()
    w.apply(CAL)
    _advance_to(w, 25)
    after = w.read_sensors()
    assert after.enc_l_deg - before.enc_l_deg == 45 and after.enc_r_deg - before.enc_r_deg == 45


def test_battery_dip_lowers_the_reading_while_it_lasts():
    w = _world("[[faults]]\nkind = 'battery_dip'\nt_s = 0.2\nduration_s = 0.2\ndip_mv = 1500\n")
    mv = []
    for _ in range(150):
        mv.append(w.read_sensors().battery_mv)
        w.apply(CAL)
    assert max(mv[55:95]) < min(mv[:45]) - 1000
    assert min(mv[110:]) > max(mv[55:95]) + 1000


def test_command_schedule_holds_each_step_until_the_next():
    s = parse_scenario(BASE + "[[commands]]\nt_s = 1.0\nforward = 30\n[[commands]]\nt_s = 2.0\nturn = -20\n", "c.toml")
    sched = CommandSchedule(s)
    assert sched.at(0) == DriveCommand(0, 0)
    assert sched.at(249) == DriveCommand(0, 0)
    assert sched.at(250) == DriveCommand(30, 0)
    assert sched.at(499) == DriveCommand(30, 0)
    assert sched.at(500) == DriveCommand(0, -20)
    assert sched.at(2499) == DriveCommand(0, -20)


def test_a_push_or_fault_shorter_than_a_tick_lasts_one_tick_and_ends():
    w = _world(
        "[[disturbances]]\nkind = 'push'\nt_s = 0.2\nduration_s = 0.001\nforce_n = 3.0\n"
        "[[faults]]\nkind = 'gyro_stuck'\nt_s = 0.2\nduration_s = 0.001\ncounts = 900\n"
    )
    seen = []
    for _ in range(60):
        seen.append((w.read_sensors().gyro_adc, w.plant.body.force_n))
        w.apply(CAL)
    assert seen[50] == (900, 3.0)
    assert all(adc != 900 and force == 0.0 for adc, force in seen[:50] + seen[51:])


def test_overlapping_pushes_and_faults_add_up_and_each_ends_on_its_own_tick():
    w = _world(
        "[[disturbances]]\nkind = 'push'\nt_s = 0.2\nduration_s = 0.4\nforce_n = 2.0\n"
        "[[disturbances]]\nkind = 'push'\nt_s = 0.3\nduration_s = 0.1\nforce_n = 1.0\npitch_torque_nm = 0.5\n"
        "[[faults]]\nkind = 'battery_dip'\nt_s = 0.2\nduration_s = 0.4\ndip_mv = 1000\n"
        "[[faults]]\nkind = 'battery_dip'\nt_s = 0.3\nduration_s = 0.1\ndip_mv = 500\n"
    )
    seen = []
    for _ in range(200):
        w.read_sensors()
        body, battery = w.plant.body, w.plant.battery
        seen.append((body.force_n, body.pitch_torque_nm, battery.dip_mv))
        w.apply(CAL)
    assert seen[49] == (0.0, 0.0, 0.0)
    assert seen[50] == seen[74] == (2.0, 0.0, 1000.0)
    assert seen[75] == seen[99] == (3.0, 0.5, 1500.0)
    assert seen[100] == seen[149] == (2.0, 0.0, 1000.0)  # the short one's end leaves the long one on
    assert seen[150] == seen[199] == (0.0, 0.0, 0.0)
