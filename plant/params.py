"""The robot's physical parameters (seed section 3.1), validated, with the derived values.

The base parameters are the seed's table; Jw, L, Jpsi and Jphi are derived
from them unless a table sets them explicitly (a payload moves L, say).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import ConfigError, require_regular_file

# name -> (lowest, highest, unit, meaning): inclusive ranges wide enough for any small two-wheeled robot
_BASE: dict[str, tuple[float, float, str, str]] = {
    "g": (0.1, 100.0, "m/s^2", "gravity acceleration"),
    "m": (1e-3, 100.0, "kg", "wheel mass"),
    "R": (1e-3, 10.0, "m", "wheel radius"),
    "M": (1e-3, 100.0, "kg", "body mass"),
    "W": (1e-3, 10.0, "m", "body width"),
    "D": (1e-3, 10.0, "m", "body depth"),
    "H": (1e-3, 10.0, "m", "body height"),
    "Jm": (0.0, 1.0, "kg m^2", "DC motor inertia"),
    "Rm": (0.01, 1000.0, "ohm", "DC motor resistance"),
    "Kb": (1e-3, 10.0, "V s/rad", "DC motor back-EMF constant"),
    "Kt": (1e-3, 10.0, "N m/A", "DC motor torque constant"),
    "n": (0.01, 1000.0, "1", "gear ratio"),
    "fm": (0.0, 1.0, "N m s/rad", "friction coefficient between body and DC motor"),
    "fw": (0.0, 1.0, "N m s/rad", "friction coefficient between wheel and floor"),
}
# the derived ranges hold every default computed from base values in range (tests/test_plant_params.py checks it)
_DERIVED: dict[str, tuple[float, float, str, str]] = {
    "Jw": (1e-10, 1e4, "kg m^2", "wheel inertia (default m R^2 / 2)"),
    "L": (1e-4, 10.0, "m", "distance of the body's centre of mass from the axle (default H / 2)"),
    "Jpsi": (1e-11, 1e4, "kg m^2", "body pitch inertia (default M L^2 / 3)"),
    "Jphi": (1e-11, 1e4, "kg m^2", "body yaw inertia (default M (W^2 + D^2) / 12)"),
}
_LIMITS = {**_BASE, **_DERIVED}


def parameter_ranges() -> dict[str, tuple[float, float, str, str]]:
    """Every robot parameter's (lowest, highest, unit, meaning), base then derived: the table of docs/robot-parameters.md."""
    return dict(_LIMITS)


@dataclass(frozen=True)
class RobotParams:
    """NXTway-GS physical parameters in SI units; derived ones filled in when not given."""

    g: float = 9.81
    m: float = 0.03
    R: float = 0.04
    M: float = 0.6
    W: float = 0.14
    D: float = 0.04
    H: float = 0.144
    Jm: float = 1e-5
    Rm: float = 6.69
    Kb: float = 0.468
    Kt: float = 0.317
    n: float = 1.0
    fm: float = 0.0022
    fw: float = 0.0
    Jw: float | None = None
    L: float | None = None
    Jpsi: float | None = None
    Jphi: float | None = None
    explicit: frozenset[str] = dataclasses.field(default=frozenset(), repr=False, compare=False)

    def __post_init__(self) -> None:
        explicit = set(self.explicit) | {k for k in _DERIVED if getattr(self, k) is not None}
        set_ = object.__setattr__
        set_(self, "explicit", frozenset(explicit))
        if self.Jw is None:
            set_(self, "Jw", self.m * self.R**2 / 2.0)
        if self.L is None:
            set_(self, "L", self.H / 2.0)
        if self.Jpsi is None:
            set_(self, "Jpsi", self.M * self.L**2 / 3.0)
        if self.Jphi is None:
            set_(self, "Jphi", self.M * (self.W**2 + self.D**2) / 12.0)

    @property
    def alpha(self) -> float:
        """Motor voltage to torque gain n Kt / Rm of eq. 3.25 [N m/V]."""
        return self.n * self.Kt / self.Rm

    @property
    def beta(self) -> float:
        """Back-EMF plus body/motor friction damping n Kt Kb / Rm + fm of eq. 3.25 [N m s/rad]."""
        return self.n * self.Kt * self.Kb / self.Rm + self.fm

    def with_changes(self, **changes: float) -> RobotParams:
        """A copy with some values changed; derived values not set explicitly are recomputed."""
        return RobotParams.from_mapping(changes, source="with_changes", base=self)

    def _values(self) -> dict[str, float]:
        """The base values and the derived ones set explicitly: what makes these parameters again."""
        values = {k: getattr(self, k) for k in _BASE}
        values.update({k: getattr(self, k) for k in self.explicit})
        return values

    def to_dict(self) -> dict[str, float]:
        """All base and derived parameters as a flat name -> value dict."""
        return {k: float(getattr(self, k)) for k in _LIMITS}

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], source: str = "parameters", base: RobotParams | None = None) -> RobotParams:
        """Validated parameters from a table (e.g. TOML); missing keys take `base`'s values, by default the seed's (derived
        values not set explicitly are recomputed)."""
        if not isinstance(table, Mapping):
            raise ConfigError(f"{source}: expected a table of robot parameters, got {type(table).__name__}")
        values: dict[str, float] = {}
        for key, value in table.items():
            if key not in _LIMITS:
                known = ", ".join(_LIMITS)
                raise ConfigError(f"{source}: unknown robot parameter {key!r} (known: {known})")
            values[key] = _parameter(value, f"{source}: {key}", *_LIMITS[key])
        params = cls(**({**base._values(), **values} if base is not None else values))
        for key in _DERIVED:
            if key not in values:
                _parameter(getattr(params, key), f"{source}: {key} (derived)", *_LIMITS[key])
        return params


def _parameter(value: Any, where: str, lo: float, hi: float, unit: str, meaning: str) -> float:
    """A robot parameter from a TOML value, in lo..hi; anything else is a ConfigError naming `where`, the value and the range."""
    number = number_in_range(value, where, f"{meaning}, {unit}", -math.inf, True)
    if not lo <= number <= hi:
        raise ConfigError(f"{where}: expected a value in {lo:g}..{hi:g} {unit} ({meaning}), got {value!r}")
    return number


def number_in_range(value: Any, where: str, meaning: str, lo: float, inclusive: bool) -> float:
    """A finite float >= (or >) lo from a TOML value; anything else is a ConfigError naming `where`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number ({meaning}), got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        raise ConfigError(f"{where}: expected a finite number ({meaning}), got an integer of {len(str(abs(value)))} digits") from None
    if not math.isfinite(number):
        raise ConfigError(f"{where}: expected a finite number ({meaning}), got {value!r}")
    if number < lo or (number == lo and not inclusive):
        bound = ">=" if inclusive else ">"
        raise ConfigError(f"{where}: expected a value {bound} {lo:g} ({meaning}), got {value!r}")
    return number


def config_from_mapping(cls: type, table: Mapping[str, Any], source: str, limits: dict[str, tuple], base: Any = None) -> Any:
    """cls(**table), or `base` with the table's values, every value checked against limits: key -> (lo, lo inclusive,
    meaning[, hi])."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{source}: expected a table, got {type(table).__name__}")
    values = {}
    for key, value in table.items():
        if key not in limits:
            raise ConfigError(f"{source}: unknown key {key!r} (known: {', '.join(limits)})")
        lo, inclusive, meaning, *hi = limits[key]
        values[key] = number_in_range(value, f"{source}: {key}", meaning, lo, inclusive)
        if hi and values[key] > hi[0]:
            raise ConfigError(f"{source}: {key}: expected a value <= {hi[0]:g} ({meaning}), got {value!r}")
    return dataclasses.replace(base, **values) if base is not None else cls(**values)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing file or bad syntax is a ConfigError naming the file."""
    path = Path(path)
    require_regular_file(path, "a TOML file")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: invalid TOML: nested too deeply to read (arrays or tables thousands of levels deep)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a TOML file: byte {exc.start} is not UTF-8 text") from None


def load_params_toml(path: str | Path) -> RobotParams:
    """Robot parameters from a TOML file's [robot] table, or from its top-level table if it has none."""
    data = load_toml(path)
    if "robot" in data:
        return RobotParams.from_mapping(data["robot"], source=f"{path} [robot]")
    return RobotParams.from_mapping(data, source=str(path))
