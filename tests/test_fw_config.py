"""FirmwareConfig: published defaults, validation naming source and key, overrides from the command line, conversion to fixed point."""

from __future__ import annotations

import json

import pytest

from core.errors import ConfigError
from firmware_py.config import FIRMWARE_VERSION, FirmwareConfig
from firmware_py.gains import FixedGains


def test_defaults_are_the_published_constants():
    c = FirmwareConfig()
    assert c.k_f == (-0.870303, -31.9978, -1.1566, -2.78873)
    assert (c.k_i, c.k_phidot, c.k_thetadot, c.a_d, c.a_r) == (-0.44721, 25.0, 7.5, 0.8, 0.996)
    assert (c.battery_gain, c.battery_offset) == (0.001089, 0.625)
    assert isinstance(FIRMWARE_VERSION, str) and FIRMWARE_VERSION


def test_to_dict_is_json_and_round_trips():
    c = FirmwareConfig().with_overrides({"k_i": "-0.5", "calib_window_ticks": "300"})
    d = c.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert FirmwareConfig.from_mapping(d, source="log") == c


@pytest.mark.parametrize(
    "table, words",
    [
        ({"k_q": 1.0}, ["scenario.toml: [firmware]", "k_q", "unknown"]),
        ({"k_i": "abc"}, ["scenario.toml: [firmware]", "k_i", "number"]),
        ({"k_i": True}, ["k_i", "number"]),
        ({"k_f": [1.0, 2.0]}, ["k_f", "4"]),
        ({"a_r": 1.5}, ["a_r", "out of range"]),
        ({"calib_window_ticks": 2.5}, ["calib_window_ticks", "integer"]),
        ({"battery_floor_mv": 100}, ["battery_floor_mv", "out of range"]),
        ({"drift_tau_s": float("nan")}, ["drift_tau_s", "finite"]),
        ({"battery_gain": 0.0001}, ["battery_gain"]),
        ({"drift_ramp_tau_s": 0.5}, ["drift_ramp_tau_s", "0 (off) or at least 1 s"]),
        ({"drift_rate_filter_s": -0.1}, ["drift_rate_filter_s", "out of range"]),
        ({"drift_hold_rdot_rad_s": 9.0}, ["drift_hold_rdot_rad_s", "out of range"]),
        ({"drift_hold_max_s": "long"}, ["drift_hold_max_s", "number"]),
    ],
)
def test_bad_tables_name_source_and_key(table, words):
    with pytest.raises(ConfigError) as exc:
        FirmwareConfig.from_mapping(table, source="scenario.toml: [firmware]")
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_not_a_table():
    with pytest.raises(ConfigError, match="expected a table"):
        FirmwareConfig.from_mapping([1, 2], source="x.toml")


def test_overrides_parse_strings_and_elements():
    c = FirmwareConfig().with_overrides({"k_i": "-0.5", "k_f.1": "-30", "fall_psi_deg": "40"})
    assert c.k_i == -0.5 and c.k_f[1] == -30.0 and c.k_f[0] == -0.870303 and c.fall_psi_deg == 40.0
    c2 = FirmwareConfig().with_overrides({"k_f": "-1,-35,-1.2,-3"})
    assert c2.k_f == (-1.0, -35.0, -1.2, -3.0)
    c3 = FirmwareConfig().with_overrides({"k_f": "[-1, -35, -1.2, -3]"})
    assert c3 == c2
    assert FirmwareConfig().with_overrides({"k_f": [-1, -35, -1.2, -3]}) == c2
    with pytest.raises(ConfigError, match="k_f.7"):
        FirmwareConfig().with_overrides({"k_f.7": "1"})
    with pytest.raises(ConfigError, match="--set.*k_i"):
        FirmwareConfig().with_overrides({"k_i": "fast"})


def test_conversion_to_fixed_point_happens_once_and_rounds_to_nearest():
    g = FixedGains.from_config(FirmwareConfig())
    assert g.kf1_q16 == round(-31.9978 * 65536)
    assert g.ki_q16 == round(-0.44721 * 65536)
    assert g.turn_per_cmd_q16 == 16384  # 0.25 exactly
    assert g.deg2rad_q30 == round(0.01745329238 * 2**30)
    assert g.one_minus_ar_q30 == round(0.004 * 2**30)
    assert g.fall_saturation_ticks == 250
    assert g.drift_rate_lpf_k_q30 == round(0.004 / 0.1 * 2**30)
    assert g.drift_ramp_k_q36 == round(0.004**2 / (0.01745329238 * 8.0**3) * 2**36)
    assert FixedGains.from_config(FirmwareConfig(drift_rate_filter_s=0.0)).drift_rate_lpf_k_q30 == 1 << 30  # unfiltered
    assert FixedGains.from_config(FirmwareConfig(drift_ramp_tau_s=0.0)).drift_ramp_k_q36 == 0  # second-order tracker
    assert FixedGains.from_config(FirmwareConfig(drift_ramp_tau_s=1.0)).drift_ramp_k_q36 < 2**31  # the shortest allowed fits int32
    assert (g.drift_hold_rdot_q28, g.drift_hold_max_ticks) == (1 << 27, 1250)  # 0.5 rad/s in Q28, 5 s
    assert FixedGains.from_config(FirmwareConfig(drift_hold_rdot_rad_s=0.0)).drift_hold_max_ticks == 0  # never hold
    assert all(type(v) is int for v in (getattr(g, f) for f in g.__slots__))


def test_every_allowed_config_converts_and_an_unfit_constant_is_a_config_error():
    """The config limits keep every gain inside int32 at its Q format; to_fixed itself refuses what does not fit."""
    from firmware_py.gains import to_fixed

    extreme = FirmwareConfig(k_f=(-1e4, 1e4, -1e4, 1e4), k_i=1e4, k_phidot=1000.0, k_thetadot=7.9)
    g = FixedGains.from_config(extreme)
    assert g.kf0_q16 == -10000 * 65536
    with pytest.raises(ConfigError, match="k_x"):
        to_fixed(40000.0, 16, "k_x")
