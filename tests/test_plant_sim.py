"""The plant as the SIL runner drives it: time, falling, the operator, disturbances and closed-loop balance."""

from __future__ import annotations

import math

import pytest

from core.errors import ConfigError
from core.timebase import TICK_US
from plant.body import LYING_ANGLE_RAD, Body
from plant.dynamics import derivatives, motor_currents
from plant.gains import design_servo_gains
from plant.params import RobotParams
from plant.sensors import GyroConfig
from plant.sim import Plant
from plant.truth import PlantTruth

DEG2RAD = 0.01745329238


class FloatBalancer:
    """The balancer of facts section 1 in floats, fed only by the raw sensor sample (as the firmware is)."""

    def __init__(self, gyro_offset: float, k_f=None, k_i=None):
        design = design_servo_gains()
        self.k_f = k_f or design.k_f
        self.k_i = design.k_i if k_i is None else k_i
        self.offset = gyro_offset
        self.psi = self.theta_lpf = self.theta_ref = self.r_dot = self.e = 0.0

    def __call__(self, s, forward: float = 0.0) -> tuple[int, int]:
        dt = 0.004
        self.r_dot = forward / 100 * 7.5 * (1 - 0.996) + 0.996 * self.r_dot
        theta = (DEG2RAD * s.enc_l_deg + self.psi + DEG2RAD * s.enc_r_deg + self.psi) / 2
        lpf = 0.2 * theta + 0.8 * self.theta_lpf
        psi_dot = DEG2RAD * (s.gyro_adc - self.offset)
        x = (theta, self.psi, (lpf - self.theta_lpf) / dt, psi_dot)
        ref = (self.theta_ref, 0.0, self.r_dot, 0.0)
        u = (self.k_i * self.e + sum(k * (r - xi) for k, r, xi in zip(self.k_f, ref, x))) / (0.001089 * s.battery_mv - 0.625) * 100
        pwm = int(max(-100.0, min(100.0, u)))
        self.e += dt * (self.theta_ref - theta)
        self.theta_ref += dt * self.r_dot
        self.theta_lpf = lpf
        self.psi += dt * psi_dot
        return pwm, pwm


def _calibrated(plant: Plant, ticks: int = 250) -> FloatBalancer:
    plant.hold()
    total = 0
    for _ in range(ticks):
        total += plant.read_sensors().gyro_adc
        plant.step(0, 0)
    return FloatBalancer(total / ticks)


def test_time_advances_exactly_one_tick_per_step():
    p = Plant()
    for k in range(1, 11):
        p.step(0, 0)
        assert p.time_us == k * TICK_US
    assert p.truth().time_us == 10 * TICK_US
    assert isinstance(p.truth(), PlantTruth)


def test_plant_rejects_bad_fall_angle_and_seed():
    with pytest.raises(ConfigError, match="fall_angle_rad"):
        Plant(fall_angle_rad=0.0)
    with pytest.raises(ConfigError, match="fall_angle_rad"):
        Plant(fall_angle_rad=math.nan)
    for seed in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="seed"):
            Plant(seed=seed)


def test_truth_currents_follow_eq_3_21():
    p = Plant()
    p.release(0.1)
    p.set_state(phi_dot_rad_s=1.0, theta_dot_rad_s=2.0)
    p.step(60, -20)
    t = p.truth()
    expected = motor_currents(p.params, t.psi_dot_rad_s, t.theta_dot_rad_s, t.phi_dot_rad_s, t.v_l_v, t.v_r_v)
    assert (t.i_l_a, t.i_r_a) == pytest.approx(expected, rel=1e-12)
    assert t.i_l_a != pytest.approx(t.i_r_a)


def test_free_robot_falls_lies_down_and_stays():
    p = Plant()
    p.release(0.05)
    ticks = 0
    while not p.fallen:
        assert abs(p.truth().psi_rad) <= p.fall_angle_rad
        p.step(0, 0)
        ticks += 1
        assert ticks < 1000
    assert abs(p.truth().psi_rad) > p.fall_angle_rad
    assert p.truth().fallen
    for _ in range(500):
        p.step(100, 100)
    t = p.truth()
    assert p.fallen
    assert t.psi_rad == pytest.approx(LYING_ANGLE_RAD, abs=1e-6)
    assert abs(t.psi_dot_rad_s) < 1e-6 and abs(t.theta_dot_rad_s) < 1e-6 and abs(t.phi_dot_rad_s) < 1e-6
    theta = t.theta_rad
    p.step(100, 100)
    assert p.truth().theta_rad == pytest.approx(theta, abs=1e-9)


def test_backward_fall_lies_on_the_other_side():
    p = Plant()
    p.release(-0.05)
    for _ in range(500):
        p.step(0, 0)
    assert p.fallen and p.truth().psi_rad == pytest.approx(-LYING_ANGLE_RAD, abs=1e-6)


def test_stand_up_rotates_upright_with_the_gyro_seeing_it_then_holds():
    p = Plant(gyro=GyroConfig(noise_counts=0.0))
    p.release(0.05)
    while not p.fallen:
        p.step(0, 0)
    for _ in range(250):
        p.step(0, 0)
    assert not p.standing_up
    p.stand_up()
    assert not p.fallen and not p.held and p.standing_up
    gyro, psi_integral = [], 0.0
    for _ in range(125):
        s = p.read_sensors()
        gyro.append(s.gyro_adc)
        psi_integral += math.radians(s.gyro_adc - 600) * 0.004
        p.step(0, 0)
    assert p.held and not p.fallen and not p.standing_up
    assert min(gyro) < 600 - 100  # back up from lying forward: a strong negative pitch rate
    assert psi_integral == pytest.approx(-LYING_ANGLE_RAD, abs=0.05)
    t = p.truth()
    assert t.psi_rad == 0.0 and t.psi_dot_rad_s == 0.0 and t.held


def test_hold_keeps_the_robot_still_while_sensors_keep_reading():
    p = Plant(seed=2)
    p.release(0.2)
    for _ in range(20):
        p.step(50, 50)
    p.hold()
    enc = p.read_sensors().enc_l_deg
    gyro = set()
    for _ in range(200):
        s = p.read_sensors()
        gyro.add(s.gyro_adc)
        assert s.enc_l_deg == enc
        p.step(80, -80)
    t = p.truth()
    assert t.held and t.psi_rad == 0.0 and t.theta_dot_rad_s == 0.0 and t.phi_dot_rad_s == 0.0
    assert len(gyro) > 1
    p.release(0.1)
    assert not p.held and p.truth().psi_rad == 0.1
    p.step(0, 0)
    assert p.truth().psi_rad > 0.1


def test_pitch_torque_and_push_force_tip_the_body_forward():
    for kwargs in ({"pitch_torque_nm": 0.05}, {"force_n": 1.0}):
        p = Plant()
        p.set_external(**kwargs)
        p.step(0, 0)
        assert p.truth().psi_dot_rad_s > 0.0
        q = Plant()
        q.set_external(**{k: -v for k, v in kwargs.items()})
        q.step(0, 0)
        assert q.truth().psi_dot_rad_s == pytest.approx(-p.truth().psi_dot_rad_s)


def test_slope_pulls_the_robot_downhill():
    uphill = derivatives([0.0] * 8, 0.0, 0.0, slope_rad=0.1)
    assert uphill[2] < 0.0  # the floor rises ahead: the wheels roll back
    turned = derivatives([0, 0, 0, 0, math.pi, 0, 0, 0], 0.0, 0.0, slope_rad=0.1)
    assert turned[2] == pytest.approx(-uphill[2])  # facing the other way it is downhill
    side = derivatives([0, 0, 0, 0, math.pi / 2, 0, 0, 0], 0.0, 0.0, slope_rad=0.1)
    assert side[2] == pytest.approx(0.0, abs=1e-12)
    p = Plant()
    p.set_slope(0.1)
    for _ in range(25):
        p.step(0, 0)
    assert p.truth().theta_rad < 0.0 and p.truth().x_m < 0.0


def test_designed_gains_balance_the_robot_from_its_sensors():
    p = Plant(seed=4)
    bal = _calibrated(p)
    p.release(0.05)
    for _ in range(2500):
        p.step(*bal(p.read_sensors()))
        assert not p.fallen
    t = p.truth()
    assert abs(t.psi_rad) < 0.05
    assert abs(t.theta_rad) < 0.5


def test_balanced_robot_survives_a_push_and_drives_forward():
    p = Plant(seed=5)
    bal = _calibrated(p)
    p.release()
    for k in range(3000):
        p.set_external(force_n=2.0 if 500 <= k < 525 else 0.0)
        p.step(*bal(p.read_sensors(), forward=50.0 if k >= 1500 else 0.0))
        assert not p.fallen
        if k == 530:
            assert p.truth().theta_rad > 0.2  # the push moved it forward
    assert p.truth().x_m > 0.3
    assert p.truth().theta_dot_rad_s > 2.0


def test_payload_and_wheel_friction_change_the_motion():
    base, heavy, sticky = Plant(), Plant(RobotParams.from_mapping({"M": 0.9, "L": 0.12})), Plant(RobotParams(fw=0.05))
    for p in (base, heavy, sticky):
        p.release(0.05)
        for _ in range(40):
            p.step(0, 0)
    assert heavy.truth().psi_rad < base.truth().psi_rad  # a taller, heavier body falls more slowly
    assert abs(sticky.truth().theta_rad) < abs(base.truth().theta_rad)


def test_the_body_alone_moves_exactly_as_inside_the_plant():
    """The physics needs no sensors, battery or operator: fed the plant's battery voltage it follows bit for bit."""
    p, body = Plant(seed=3), Body()
    p.release(0.05)
    body.place(0.05, 0.0)
    for k in range(400):
        p.read_sensors()
        pwm = 40 if (k // 30) % 2 else -40
        battery_v = p.battery_v()
        p.step(pwm, -pwm)
        body.step(pwm, -pwm, battery_v, False)
    t = p.truth()
    assert body.fallen == t.fallen
    assert (body.theta_rad, body.psi_rad, body.theta_dot_rad_s, body.psi_dot_rad_s, body.phi_rad, body.phi_dot_rad_s,
            body.x_m, body.y_m, body.i_l_a, body.i_r_a) == (t.theta_rad, t.psi_rad, t.theta_dot_rad_s, t.psi_dot_rad_s,
                                                         t.phi_rad, t.phi_dot_rad_s, t.x_m, t.y_m, t.i_l_a, t.i_r_a)
    assert t.phi_rad != 0.0 and t.x_m != 0.0


def test_a_held_body_stays_put_while_its_stalled_motors_draw_power():
    body = Body()
    body.set_state(psi_rad=0.1, theta_rad=2.0, phi_rad=0.5)
    power_w = body.step(100, -50, 8.0, True)
    assert (body.psi_rad, body.theta_rad, body.phi_rad, body.x_m) == (0.1, 2.0, 0.5, 0.0)
    assert (body.i_l_a, body.i_r_a) == (body.v_l_v / body.params.Rm, body.v_r_v / body.params.Rm)
    assert body.v_l_v == pytest.approx(-2 * body.v_r_v) and body.v_l_v > 8.0
    assert power_w == pytest.approx(body.v_l_v * body.i_l_a + body.v_r_v * body.i_r_a) and power_w > 10.0
