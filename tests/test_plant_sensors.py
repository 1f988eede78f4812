"""The NXT sensor models: gyro ADC, motor encoders and battery reading, with the seeded noise and faults."""

from __future__ import annotations

import math
import statistics

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import ConfigError
from core.records import SensorSample, StatusFlag
from plant.battery import Battery, BatteryConfig
from plant.body import BATTERY_GAIN, BATTERY_OFFSET_V, Body
from plant.sensors import GyroConfig, NxtSensors
from plant.sim import Plant

QUIET_GYRO = GyroConfig(noise_counts=0.0)
QUIET_BATTERY = BatteryConfig(reading_noise_mv=0.0)


def _quiet(**kw) -> Plant:
    return Plant(gyro=kw.pop("gyro", QUIET_GYRO), battery=kw.pop("battery", QUIET_BATTERY), **kw)


def test_sample_type_and_ranges():
    s = Plant().read_sensors()
    assert isinstance(s, SensorSample)
    for spec_, value in zip(SensorSample.FIELDS, s.values()):
        assert type(value) is int
        assert spec_.lo <= value <= spec_.hi


@pytest.mark.parametrize(("rate_dps", "adc"), [(0.0, 600), (10.4, 610), (10.6, 611), (-10.4, 590), (-10.6, 589), (123.49, 723)])
def test_gyro_is_quantized_to_whole_counts(rate_dps, adc):
    p = _quiet()
    p.set_state(psi_dot_rad_s=math.radians(rate_dps))
    assert p.read_sensors().gyro_adc == adc


def test_gyro_sensitivity_and_offset_are_configurable():
    p = _quiet(gyro=GyroConfig(offset_counts=580.0, counts_per_dps=0.8, noise_counts=0.0))
    p.set_state(psi_dot_rad_s=math.radians(100.0))
    assert p.read_sensors().gyro_adc == 660


@pytest.mark.parametrize(("rate_dps", "adc"), [(500.0, 1023), (-700.0, 0), (1e6, 1023)])
def test_gyro_clips_to_the_10_bit_range(rate_dps, adc):
    p = _quiet()
    p.set_state(psi_dot_rad_s=math.radians(rate_dps))
    assert p.read_sensors().gyro_adc == adc


def test_gyro_noise_stays_in_range_and_has_the_configured_spread():
    p = Plant(gyro=GyroConfig(offset_counts=1020.0, noise_counts=3.0))
    p.hold()
    readings = []
    for _ in range(4000):
        readings.append(p.read_sensors().gyro_adc)
        p.step(0, 0)
    assert max(readings) == 1023
    assert min(readings) >= 0
    centred = Plant(gyro=GyroConfig(offset_counts=600.25, noise_counts=2.0))
    centred.hold()
    values = []
    for _ in range(5000):
        values.append(centred.read_sensors().gyro_adc)
        centred.step(0, 0)
    assert statistics.fmean(values) == pytest.approx(600.25, abs=0.1)
    assert statistics.pstdev(values) == pytest.approx(math.sqrt(4.0 + 1 / 12), rel=0.05)


def test_gyro_drift_moves_the_offset_over_time():
    p = _quiet(gyro=GyroConfig(drift_counts_per_s=0.2, noise_counts=0.0))
    p.hold()
    first = p.read_sensors().gyro_adc
    for _ in range(25000):  # 100 s
        p.step(0, 0)
    assert p.truth().gyro_offset_counts == pytest.approx(620.0)
    assert first == 600
    assert p.read_sensors().gyro_adc == 620


def _run_sensors(seed: int, ticks: int = 600) -> list[tuple]:
    p = Plant(seed=seed)
    p.hold()
    out = []
    for k in range(ticks):
        if k == 100:
            p.release(0.02)
        out.append(p.read_sensors().values())
        pwm = 10 if (k // 50) % 2 else -10
        p.step(pwm, pwm)
    return out


def test_same_seed_same_sensor_sequence_other_seed_differs():
    a, b, c = _run_sensors(7), _run_sensors(7), _run_sensors(8)
    assert a == b
    assert a != c
    gyro_a = [s[1] for s in a[:100]]
    gyro_c = [s[1] for s in c[:100]]
    assert gyro_a != gyro_c
    assert len(set(gyro_a)) > 1


def test_noise_survives_the_block_refill_deterministically():
    p, q = Plant(seed=3), Plant(seed=3)
    p.hold(), q.hold()
    seen_p = [p.read_sensors().gyro_adc for _ in range(9000)]
    seen_q = [q.read_sensors().gyro_adc for _ in range(9000)]
    assert seen_p == seen_q
    assert seen_p[4096:4196] != seen_p[:100]


def test_extra_gyro_noise_widens_the_spread_without_shifting_the_base_noise():
    base, noisy = Plant(seed=1), Plant(seed=1)
    base.hold(), noisy.hold()
    plain = [base.read_sensors().gyro_adc for _ in range(2000)]
    noisy.set_gyro_extra_noise(5.0)
    loud = [noisy.read_sensors().gyro_adc for _ in range(2000)]
    noisy.set_gyro_extra_noise(0.0)
    assert statistics.pstdev(loud) > 4 * statistics.pstdev(plain)
    assert [base.read_sensors().gyro_adc for _ in range(50)] == [noisy.read_sensors().gyro_adc for _ in range(50)]


def test_stuck_gyro_reads_a_constant():
    p = Plant()
    p.release(0.3)
    p.set_gyro_stuck(512)
    values = set()
    for _ in range(50):
        values.add(p.read_sensors().gyro_adc)
        p.step(0, 0)
    assert values == {512}
    p.set_gyro_stuck(None)
    assert p.read_sensors().gyro_adc != 512


def test_encoders_count_motor_degrees_wheel_minus_pitch():
    p = _quiet()
    p.set_state(theta_rad=math.radians(30.7), psi_rad=math.radians(10.0))
    s = p.read_sensors()
    assert (s.enc_l_deg, s.enc_r_deg) == (20, 20)
    p.set_state(theta_rad=math.radians(-5.2), psi_rad=0.0)
    s = p.read_sensors()
    assert (s.enc_l_deg, s.enc_r_deg) == (-6, -6)
    # yaw: phi = R/W (theta_r - theta_l), so a left turn (phi > 0) advances the right wheel
    p.set_state(theta_rad=0.0, phi_rad=math.radians(10.0))
    s = p.read_sensors()
    half = 10.0 * 0.14 / (2 * 0.04)
    assert (s.enc_l_deg, s.enc_r_deg) == (math.floor(-half), math.floor(half))


def test_encoder_glitch_jumps_once_and_counters_wrap_at_int32():
    p = _quiet()
    p.hold()
    p.encoder_glitch(90, -45)
    s = p.read_sensors()
    assert (s.enc_l_deg, s.enc_r_deg) == (90, -45)
    p.step(0, 0)
    s = p.read_sensors()
    assert (s.enc_l_deg, s.enc_r_deg) == (90, -45)
    p.encoder_glitch(2**31 - 90, 0)
    assert p.read_sensors().enc_l_deg == -(2**31)


def test_device_time_wraps_at_32_bits():
    p = Plant()
    p.time_us = 2**32 - 2000
    p.step(0, 0)
    assert p.time_us == 2**32 + 2000
    assert p.read_sensors().device_time_us == 2000


def test_battery_sags_under_load_and_recovers():
    p = _quiet()
    p.hold()  # wheels held: the motors stall and draw v / Rm each
    p.step(0, 0)
    idle_mv = p.read_sensors().battery_mv
    for _ in range(250):
        p.step(100, 100)
    loaded_mv = p.read_sensors().battery_mv
    truth = p.truth()
    assert truth.i_l_a == pytest.approx(truth.v_l_v / 6.69)
    assert idle_mv - loaded_mv > 500
    for _ in range(10):
        p.step(0, 0)
    recovered_mv = p.read_sensors().battery_mv
    assert abs(recovered_mv - idle_mv) < 5
    assert recovered_mv < idle_mv  # the charge drawn lowers the no-load voltage a little


def test_battery_no_load_voltage_falls_with_charge_down_to_its_floor():
    p = _quiet(battery=BatteryConfig(reading_noise_mv=0.0, drop_mv_per_mah=200.0, floor_mv=7000.0, internal_resistance_ohm=0.0))
    p.hold()
    readings = []
    for _ in range(2500):
        p.step(100, 100)
        readings.append(p.read_sensors().battery_mv)
    assert all(b <= a for a, b in zip(readings, readings[1:]))
    assert readings[0] > 7900
    assert readings[-1] == 7000


def test_vmax_follows_the_battery_and_pwm_saturates():
    p, q = _quiet(), _quiet()
    p.hold(), q.hold()
    vb_v = p.truth().battery_v
    p.step(150, -300)
    q.step(100, -100)
    vmax = BATTERY_GAIN * vb_v * 1000.0 - BATTERY_OFFSET_V
    assert p.truth().v_l_v == pytest.approx(vmax)
    assert p.truth().v_r_v == pytest.approx(-vmax)
    assert p.truth() == q.truth()
    p.step(-37, 5)
    vmax = BATTERY_GAIN * q.truth().battery_v * 1000.0 - BATTERY_OFFSET_V
    assert p.truth().v_l_v == pytest.approx(-0.37 * vmax)


def test_battery_dip_and_low_flag():
    p = _quiet()
    p.hold()
    normal = p.read_sensors()
    assert normal.status == StatusFlag.NONE
    p.set_battery_dip(1600.0)
    dipped = p.read_sensors()
    assert normal.battery_mv - dipped.battery_mv == 1600
    assert dipped.status & StatusFlag.BATTERY_LOW
    assert p.truth().battery_v == pytest.approx(dipped.battery_mv / 1000.0)
    p.set_battery_dip(0.0)
    assert p.read_sensors().battery_mv == normal.battery_mv


def test_battery_reading_noise_is_seeded():
    readings = []
    for seed in (5, 5, 6):
        p = Plant(seed=seed)
        p.hold()
        readings.append([p.read_sensors().battery_mv for _ in range(200)])
    assert readings[0] == readings[1] != readings[2]
    assert 2 < statistics.pstdev(readings[0]) < 10


def test_the_sensors_read_a_bare_body_at_a_given_time_and_battery_voltage():
    body = Body()
    body.set_state(psi_dot_rad_s=math.radians(50.0), theta_rad=math.radians(30.7), psi_rad=math.radians(10.0))
    sensors = NxtSensors(body, QUIET_GYRO, QUIET_BATTERY)
    s = sensors.read(2**32 + 8000, 7.4321)
    assert (s.device_time_us, s.gyro_adc, s.enc_l_deg, s.enc_r_deg, s.battery_mv) == (8000, 650, 20, 20, 7432)
    assert s.status == StatusFlag.NONE
    assert sensors.read(0, 6.0).status & StatusFlag.BATTERY_LOW


def test_forced_status_bits_are_reported_with_the_battery_low_flag_until_cleared():
    sensors = NxtSensors(Body(), QUIET_GYRO, QUIET_BATTERY)
    gyro, motors = int(StatusFlag.GYRO_FAULT), int(StatusFlag.MOTORS_DISABLED)
    sensors.set_forced_status(gyro | motors)
    assert sensors.read(0, 8.0).status == gyro | motors
    assert sensors.read(0, 6.0).status == gyro | motors | StatusFlag.BATTERY_LOW
    sensors.set_forced_status(0)
    assert sensors.read(0, 8.0).status == 0
    for bad in (-1, 256, True, 1.0, int(StatusFlag.LINK_STALE)):
        with pytest.raises(ConfigError, match="forced status"):
            sensors.set_forced_status(bad)


def test_battery_current_is_idle_plus_motor_power_over_voltage_and_sags_the_terminal():
    battery = Battery(BatteryConfig(internal_resistance_ohm=0.5, idle_current_ma=60.0, drop_mv_per_mah=1.0))
    assert battery.terminal_v() == pytest.approx(8.0 - 0.5 * 0.06)
    battery.draw(12.0, 8.0)  # 12 W at 8 V: 1.5 A on top of the brick's 60 mA
    assert battery.current_a == pytest.approx(1.56)
    assert battery.charge_mah == pytest.approx(1.56 * 0.004 / 3.6)
    assert battery.terminal_v() == pytest.approx((8000.0 - battery.charge_mah - 0.5 * 1560.0) / 1000.0)
    battery.draw(12.0, 0.05)  # a flat battery drives no motor current
    assert battery.current_a == pytest.approx(0.06)
    battery.set_dip(9000.0)
    assert battery.terminal_v() == 0.0


@pytest.mark.parametrize(
    ("cls", "table", "words"),
    [
        (GyroConfig, {"offset": 600}, ["gyro.toml [gyro]", "'offset'"]),
        (GyroConfig, {"counts_per_dps": 0}, ["counts_per_dps", "> 0"]),
        (GyroConfig, {"offset_counts": 1100}, ["offset_counts", "<= 1023", "got 1100"]),
        (GyroConfig, {"noise_counts": "lots"}, ["noise_counts", "expected a number"]),
        (BatteryConfig, {"initial_mv": -1}, ["initial_mv", "> 0"]),
        (BatteryConfig, {"internal_resistance_ohm": True}, ["internal_resistance_ohm", "expected a number"]),
        (BatteryConfig, {"capacity": 3}, ["'capacity'", "unknown"]),
    ],
)
def test_bad_sensor_config_names_the_key(cls, table, words):
    with pytest.raises(ConfigError) as info:
        cls.from_mapping(table, source="gyro.toml [gyro]")
    for word in words[1:]:
        assert word in str(info.value)
    assert str(info.value).startswith("gyro.toml [gyro]: ")


def test_sensor_config_from_mapping_takes_values():
    assert GyroConfig.from_mapping({"offset_counts": 590, "drift_counts_per_s": -0.1}) == GyroConfig(590.0, 1.0, -0.1)
    assert BatteryConfig.from_mapping({"initial_mv": 9000}).initial_mv == 9000.0


_finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(psi=_finite, psi_dot=_finite, theta=st.floats(-1e8, 1e8), phi=_finite, offset=st.floats(0, 1023),
       dip=st.floats(0, 2e4), extra=st.floats(0, 1e3), glitch=st.integers(-(2**40), 2**40))
def test_every_sample_stays_in_its_declared_range(psi, psi_dot, theta, phi, offset, dip, extra, glitch):
    p = Plant(gyro=GyroConfig(offset_counts=offset, noise_counts=2.0))
    p.set_state(psi_rad=psi, psi_dot_rad_s=psi_dot, theta_rad=theta, phi_rad=phi)
    p.set_battery_dip(dip)
    p.set_gyro_extra_noise(extra)
    p.encoder_glitch(glitch, -glitch)
    s = p.read_sensors()
    for spec_, value in zip(SensorSample.FIELDS, s.values()):
        assert type(value) is int
        assert spec_.lo <= value <= spec_.hi, spec_.name
