"""The firmware's configuration: the published float constants and our tuning, validated.

Everything here is configuration-time code: floats are fine. The per-tick
code never sees a float; `firmware_py.gains.FixedGains.from_config` turns
this into integers once.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from core.errors import ConfigError, is_finite_number, shown

FIRMWARE_VERSION = "1.4.0"  # 1.4.0: k_phidot defaults to nxtOSEK's published 25.0 (was 62.5, an EV3 value); docs/firmware.md, "Firmware versions"

# name -> (lower bound, upper bound, meaning with unit); None = unbounded.
_LIMITS: dict[str, tuple[float | None, float | None, str]] = {
    "k_f": (-1e4, 1e4, "state feedback gains on (theta, psi, theta_dot, psi_dot) [V/rad, V/rad, V s/rad, V s/rad]"),
    "k_i": (-1e4, 1e4, "integral feedback gain [V/(rad s)]"),
    "k_phidot": (0.0, 1000.0, "turn command gain [% PWM at full turn]"),
    "k_thetadot": (0.0, 7.9, "wheel speed reference gain [rad/s at full forward]"),
    "a_d": (0.0, 0.999, "low-pass coefficient of the wheel angle"),
    "a_r": (0.0, 0.9999, "low-pass coefficient of the wheel speed reference"),
    "battery_gain": (1e-5, 0.01, "motor voltage model gain [V/mV]"),
    "battery_offset": (0.0, 5.0, "motor voltage model offset [V]"),
    "deg2rad": (0.017, 0.018, "degrees to radians, as the original rounds it"),
    "calib_window_ticks": (16, 5000, "gyro calibration window [4 ms ticks]"),
    "calib_max_spread_counts": (0, 200, "largest max-min gyro spread accepted in a calibration window [counts]"),
    "drift_tau_s": (0.0, 3600.0, "time constant of the gyro offset tracking on the rate, 0 = off [s]"),
    "drift_rate_clip_counts": (1, 1023, ("largest |gyro - offset| the rate term of the drift tracking takes, so that fast motion (a fall) "
                                         "cannot drag the offset [counts]")),
    "drift_rate_filter_s": (0.0, 10.0, ("time constant of the low-pass on gyro - offset before the rate term's clip, "
                                        "so that the clip cannot rectify fast chatter, 0 = unfiltered [s]")),
    "drift_hold_rdot_rad_s": (0.0, 7.9, ("the drift tracking holds (the offset follows only its learned drift rate) "
                                         "while the wheel speed reference r_dot is farther than this from the commanded speed: "
                                         "the robot accelerates and leans, 0 = never hold [rad/s]")),
    "drift_hold_max_s": (0.0, 60.0, "longest continuous hold of the drift tracking in one acceleration [s]"),
    "drift_psi_tau_s": (0.0, 3600.0, "time constant of the offset correction from the mean pitch, 0 = off [s]"),
    "drift_ramp_tau_s": (0.0, 100.0, "time constant of the learned offset drift rate (third tracker term, from the mean pitch), 0 = off [s]"),
    "battery_filter_tau_s": (0.1, 100.0, "time constant of the battery low-pass [s]"),
    "battery_floor_mv": (3000, 9000, "lowest battery value used in the PWM compensation [mV]"),
    "battery_ceiling_mv": (6000, 20000, "highest battery value used in the PWM compensation [mV]"),
    "battery_cutoff_mv": (0, 12000, "filtered battery below this for battery_cutoff_s stops the robot [mV]"),
    "battery_cutoff_s": (0.1, 600.0, "how long the battery must stay below the cutoff [s]"),
    "fall_psi_deg": (5.0, 89.0, "estimated pitch beyond which the robot has fallen [deg]"),
    "fall_saturation_s": (0.05, 60.0, ("how long the balancing PWM demand (before the turn term) may stay at or beyond 100 % "
                                       "before it counts as a fall [s]")),
    "standup_rotation_deg": (10.0, 180.0, "rotation from rest that, followed by stillness, means a fallen robot was stood up [deg]"),
    "standup_still_counts": (1, 200, "largest |gyro - offset| that counts as still [counts]"),
    "standup_still_s": (0.02, 10.0, "how long a stood-up robot must stay still before calibrating [s]"),
    "stale_max_s": (0.0, 10.0, "longest link-stale episode after which balancing resumes [s]"),
    "supervisor_period_ticks": (1, 250, "period of the supervisor task [4 ms ticks]"),
    "balance_deadline_us": (1, 4000, "execution time budget of the balance task [us]"),
    "supervisor_deadline_us": (1, 4000, "execution time budget of the supervisor task [us]"),
}

_INT_KEYS = frozenset(
    {
        "calib_window_ticks",
        "calib_max_spread_counts",
        "drift_rate_clip_counts",
        "battery_floor_mv",
        "battery_ceiling_mv",
        "battery_cutoff_mv",
        "standup_still_counts",
        "supervisor_period_ticks",
        "balance_deadline_us",
        "supervisor_deadline_us",
    }
)


@dataclass(frozen=True)
class FirmwareConfig:
    """The balancer's published constants (facts section 1) plus our sensor processing and supervision settings."""

    k_f: tuple[float, float, float, float] = (-0.870303, -31.9978, -1.1566, -2.78873)
    k_i: float = -0.44721
    k_phidot: float = 25.0  # nxtOSEK balancer_param.c (NXT); 62.5 = 25.0 x 2.5 is the later EV3 files' value
    k_thetadot: float = 7.5
    a_d: float = 0.8
    a_r: float = 0.996
    battery_gain: float = 0.001089
    battery_offset: float = 0.625
    deg2rad: float = 0.01745329238
    calib_window_ticks: int = 250
    calib_max_spread_counts: int = 8
    drift_tau_s: float = 2.0
    drift_psi_tau_s: float = 4.0
    drift_rate_clip_counts: int = 10
    drift_rate_filter_s: float = 0.1
    drift_ramp_tau_s: float = 8.0
    drift_hold_rdot_rad_s: float = 0.5
    drift_hold_max_s: float = 5.0
    battery_filter_tau_s: float = 1.0
    battery_floor_mv: int = 5000
    battery_ceiling_mv: int = 12000
    battery_cutoff_mv: int = 5800
    battery_cutoff_s: float = 2.0
    fall_psi_deg: float = 45.0
    fall_saturation_s: float = 1.0
    standup_rotation_deg: float = 40.0
    standup_still_counts: int = 10
    standup_still_s: float = 0.3
    stale_max_s: float = 0.1
    supervisor_period_ticks: int = 25
    balance_deadline_us: int = 4000
    supervisor_deadline_us: int = 4000

    def __post_init__(self) -> None:
        if isinstance(self.k_f, list):
            object.__setattr__(self, "k_f", tuple(self.k_f))
        self._validate("FirmwareConfig")

    def _validate(self, source: str) -> None:
        for name, (lo, hi, meaning) in _LIMITS.items():
            value = getattr(self, name)
            values = value if name == "k_f" else (value,)
            if name == "k_f" and (not isinstance(value, tuple) or len(value) != 4):
                raise ConfigError(f"{source}: k_f must be a list of 4 numbers ({meaning}), got {value!r}")
            for v in values:
                if name in _INT_KEYS:
                    ok_type = isinstance(v, int) and not isinstance(v, bool)
                else:
                    ok_type = isinstance(v, (int, float)) and not isinstance(v, bool)
                if not ok_type:
                    kind = "an integer" if name in _INT_KEYS else "a number"
                    raise ConfigError(f"{source}: {name} must be {kind} ({meaning}), got {v!r}")
                if not is_finite_number(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
                    raise ConfigError(f"{source}: {name} = {shown(v)} is out of range [{lo}, {hi}] ({meaning})")
        if 0.0 < self.drift_ramp_tau_s < 1.0:
            raise ConfigError(f"{source}: drift_ramp_tau_s = {self.drift_ramp_tau_s!r} must be 0 (off) or at least 1 s "
                              f"({_LIMITS['drift_ramp_tau_s'][2]})")
        if 0 < self.battery_cutoff_mv <= self.battery_floor_mv:
            raise ConfigError(
                f"{source}: battery_cutoff_mv ({self.battery_cutoff_mv}) must be above battery_floor_mv ({self.battery_floor_mv}), "
                "where readings are clamped, or 0 (no cutoff)"
            )
        if self.battery_floor_mv >= self.battery_ceiling_mv:
            raise ConfigError(f"{source}: battery_floor_mv ({self.battery_floor_mv}) must be below battery_ceiling_mv ({self.battery_ceiling_mv})")
        if self.battery_gain * self.battery_floor_mv - self.battery_offset < 0.5:
            raise ConfigError(
                f"{source}: battery_gain x battery_floor_mv - battery_offset must be at least 0.5 V "
                f"(got {self.battery_gain * self.battery_floor_mv - self.battery_offset:.3f} V): the PWM compensation would blow up"
            )

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-able dict (k_f as a list), for the log metadata."""
        d = dataclasses.asdict(self)
        d["k_f"] = list(self.k_f)
        return d

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], source: str, base: FirmwareConfig | None = None) -> FirmwareConfig:
        """A configuration from a TOML/JSON table over `base` (default: the defaults); bad keys or values raise ConfigError
        naming `source`."""
        if not isinstance(table, Mapping):
            raise ConfigError(f"{source}: expected a table of firmware settings, got {type(table).__name__}")
        return (base or _defaults(cls))._replace(dict(table), source, parse_strings=False)

    def with_overrides(self, overrides: Mapping[str, object]) -> FirmwareConfig:
        """A copy with `overrides` applied; string values (from the command line) are parsed, `k_f.1=-30` sets one element."""
        return self._replace(dict(overrides), "--set", parse_strings=True)

    def _replace(self, table: dict[str, Any], source: str, parse_strings: bool) -> FirmwareConfig:
        known = {f.name for f in dataclasses.fields(self)}
        changes: dict[str, Any] = {}
        k_f = list(self.k_f)
        k_f_touched = False
        for key, raw in table.items():
            if not isinstance(key, str):
                raise ConfigError(f"{source}: setting names must be strings, got {key!r}")
            value = _parse(raw, key, source) if parse_strings and isinstance(raw, str) else raw
            if key.startswith("k_f.") or key.startswith("k_f["):
                index_text = key[4:].rstrip("]")
                if not (index_text.isascii() and index_text.isdigit()) or int(index_text) > 3:
                    raise ConfigError(f"{source}: {key}: k_f has elements k_f.0 .. k_f.3")
                k_f[int(index_text)] = _number(value, key, source)
                k_f_touched = True
                continue
            if key not in known:
                raise ConfigError(f"{source}: unknown firmware setting {key!r} (known: {', '.join(sorted(known))})")
            if key == "k_f":
                if not isinstance(value, (list, tuple)) or len(value) != 4:
                    raise ConfigError(f"{source}: k_f must be a list of 4 numbers, got {value!r}")
                k_f = [_number(v, "k_f", source) for v in value]
                k_f_touched = True
                continue
            if key in _INT_KEYS:
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                if not isinstance(value, int) or isinstance(value, bool):
                    raise ConfigError(f"{source}: {key} must be an integer ({_LIMITS[key][2]}), got {value!r}")
                changes[key] = value
            else:
                changes[key] = _number(value, key, source)
        if k_f_touched:
            changes["k_f"] = tuple(k_f)
        if not changes:
            return self  # frozen: the same settings are the same config
        try:
            new = dataclasses.replace(self, **changes)
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("FirmwareConfig", source, 1)) from None
        return new


def _number(value: Any, key: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
    if not is_finite_number(value):
        raise ConfigError(f"{source}: {key} must be finite, got {shown(value)}")
    return float(value)


def _parse(text: str, key: str, source: str) -> Any:
    """A command-line value: a number, or a comma-separated / bracketed list of numbers."""
    s = text.strip()
    if s.startswith("[") and s.endswith("]"):
        s = s[1:-1]
    parts = [p.strip() for p in s.split(",")] if "," in s else [s]
    out: list[Any] = []
    for p in parts:
        try:
            out.append(int(p))
        except ValueError:
            try:
                out.append(float(p))
            except ValueError:
                raise ConfigError(f"{source}: {key}={text!r} is not a number") from None
    return out if len(out) > 1 or key == "k_f" else out[0]


@functools.cache
def _defaults(cls: type[FirmwareConfig]) -> FirmwareConfig:
    """The default configuration, made and validated once (frozen, so shared): each from_mapping starts from it."""
    return cls()
