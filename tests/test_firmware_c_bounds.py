"""The C firmware's int64 intermediates (firmware_c/bounds.py): each one's worst case, from the largest constants a config
allows, is below 2^63."""

from __future__ import annotations

from firmware_c import bounds
from firmware_py.config import FirmwareConfig
from firmware_py.gains import FixedGains


def test_every_intermediate_fits_int64() -> None:
    worst = bounds.worst_cases()
    assert worst and all(v < 2**63 for v in worst.values()), {k: v.bit_length() for k, v in worst.items() if v >= 2**63}
    big = bounds.largest_constants()
    extreme = FixedGains.from_config(FirmwareConfig(k_f=(1e4, -1e4, 1e4, -1e4), k_i=-1e4, k_thetadot=7.9, k_phidot=1000.0, a_d=0.0, a_r=0.0))
    assert max(abs(extreme.kf0_q16), abs(extreme.kf1_q16), abs(extreme.ki_q16)) <= big["gain_q16"]
    assert extreme.rdot_per_cmd_q28 <= big["rdot_per_cmd_q28"] and extreme.one_minus_ar_q30 <= big["one_minus_a_q30"]
    assert extreme.thetadot_gain_q20 <= big["thetadot_gain_q20"] and extreme.turn_per_cmd_q16 <= big["turn_per_cmd_q16"]
