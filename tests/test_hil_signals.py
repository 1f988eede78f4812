"""The physical meaning of the wire's signals, as docs/protocol.md ('Signals and axes') states it, checked against the plant.

Each check is a short SIL experiment on plant.sim.Plant: the robot driven
or tipped one way, and the sign of what its sensors report.
"""

from __future__ import annotations

import math

import pytest

from plant.sensors import GyroConfig
from plant.sim import Plant

pytestmark = pytest.mark.e2e

TICKS = 50  # 0.2 s


def free_plant() -> Plant:
    """An upright robot at rest, let go, with a noiseless gyro so a sign is never noise."""
    plant = Plant(gyro=GyroConfig(noise_counts=0.0))
    plant.set_state(psi_rad=0.0, psi_dot_rad_s=0.0)
    return plant


def drive(plant: Plant, pwm_l: int, pwm_r: int, ticks: int = TICKS) -> None:
    for _ in range(ticks):
        plant.step(pwm_l, pwm_r)


def test_positive_pwm_on_both_motors_drives_forward_and_both_encoders_count_up():
    plant = free_plant()
    start = plant.read_sensors()
    assert (start.enc_l_deg, start.enc_r_deg) == (0, 0)  # zero where the session starts
    drive(plant, 60, 60)
    s, t = plant.read_sensors(), plant.truth()
    assert s.enc_l_deg > 0 and s.enc_r_deg > 0
    assert t.theta_rad > 0 and t.x_m > 0 and abs(t.y_m) < 1e-3  # forward is +x, the heading at the start


def test_pwm_l_drives_the_left_wheel_and_left_forward_turns_the_robot_right():
    plant = free_plant()
    drive(plant, 60, -60)
    s, t = plant.read_sensors(), plant.truth()
    assert s.enc_l_deg > 0 > s.enc_r_deg
    assert t.phi_rad < 0  # yaw is counter-clockwise seen from above: left wheel forward turns clockwise (right)
    plant = free_plant()
    drive(plant, 60, 0)
    s = plant.read_sensors()
    assert s.enc_l_deg > abs(s.enc_r_deg)


def test_tipping_forward_is_a_positive_pitch_rate_and_a_gyro_reading_above_its_offset():
    plant = free_plant()
    plant.set_state(psi_rad=0.05, psi_dot_rad_s=0.0)  # leaning forward (toward +x), motors off: it falls forward
    offset = plant.gyro_offset_counts()
    drive(plant, 0, 0, 25)
    s, t = plant.read_sensors(), plant.truth()
    assert t.psi_rad > 0.05 and t.psi_dot_rad_s > 0
    assert s.gyro_adc > offset
    # about 1 count per deg/s (HiTechnic gyro; the default sensitivity)
    assert s.gyro_adc - offset == pytest.approx(math.degrees(t.psi_dot_rad_s), abs=1.0)


def test_the_encoders_measure_the_motor_shaft_relative_to_the_body():
    plant = free_plant()
    plant.set_state(psi_rad=0.05, psi_dot_rad_s=0.0)
    drive(plant, 0, 0, 25)
    s, t = plant.read_sensors(), plant.truth()
    # a body that tips forward over still-ish wheels turns the shafts backward relative to it: (theta - psi) in degrees
    assert s.enc_l_deg == math.floor(math.degrees(t.theta_rad - t.psi_rad) - 0.5 * plant.params.W / plant.params.R
                                     * math.degrees(t.phi_rad))
    assert s.enc_l_deg < 0


def test_the_battery_reading_is_the_terminal_voltage_in_millivolts_and_sags_under_load():
    plant = Plant()
    idle_mv = plant.read_sensors().battery_mv
    assert idle_mv == pytest.approx(plant.truth().battery_v * 1000, abs=30)  # reading noise 5 mV
    plant.set_state(psi_rad=0.0)
    plant.step(100, 100)
    loaded_mv = plant.read_sensors().battery_mv
    assert loaded_mv == pytest.approx(plant.truth().battery_v * 1000, abs=30) and loaded_mv < idle_mv - 50
