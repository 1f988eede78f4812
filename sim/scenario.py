"""SIL/HIL scenarios: a TOML file, validated in full before anything runs.

A scenario names the robot, its sensors and battery (the plant's business),
a command schedule, disturbances and faults over time, firmware settings and
pass/fail criteria. Every problem is reported as a ConfigError that names
the file, the key and what was expected.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from core.errors import ConfigError, is_finite_number, parse_toml, require_regular_file, shown
from core.timebase import TICK_S
from firmware_py.config import FirmwareConfig
from plant.battery import BatteryConfig
from plant.params import RobotParams
from plant.sensors import GyroConfig

MAX_DURATION_S = 86400.0

DISTURBANCE_KINDS = ("push", "slope")
# the device reports a status bit (motors_disabled: and its motors get 0 V)
STATUS_FAULT_KINDS = ("gyro_fault", "encoder_fault", "battery_low", "motors_disabled")
FAULT_KINDS = ("gyro_stuck", "gyro_noise", "encoder_glitch", "battery_dip", *STATUS_FAULT_KINDS)
# The tables the plant and the firmware validate themselves, and the typed, frozen configuration each becomes: every
# config class has from_mapping(table, source, base=None) and to_dict(). The one place that lists them.
CONFIG_TABLES: dict[str, Any] = {"robot": RobotParams, "gyro": GyroConfig, "battery": BatteryConfig, "firmware": FirmwareConfig}


@dataclass(frozen=True, slots=True)
class CommandStep:
    """From `t_s` on (until the next step), drive with these commands."""

    t_s: float
    forward: int
    turn: int


@dataclass(frozen=True, slots=True)
class Disturbance:
    """A push (force and/or pitch torque for a while) or a floor slope from `t_s` on."""

    kind: str
    t_s: float
    duration_s: float
    force_n: float = 0.0
    pitch_torque_nm: float = 0.0
    angle_deg: float = 0.0


@dataclass(frozen=True, slots=True)
class Fault:
    """A sensor or device fault active from `t_s` for `duration_s` (an encoder glitch is a one-off jump; a status fault has no value)."""

    kind: str
    t_s: float
    duration_s: float
    value: float


@dataclass(frozen=True, slots=True)
class Criteria:
    """Pass/fail limits; a None limit is not checked."""

    upright: bool | None = True
    max_abs_psi_deg: float | None = None
    distance_m: tuple[float, float] | None = None
    heading_deg: tuple[float, float] | None = None
    final_speed_m_s: float | None = None
    calibration_converged: bool | None = True
    no_overrun: bool | None = True
    max_pwm_saturation_pct: float | None = None
    ends_balancing: bool | None = None


@dataclass(frozen=True, slots=True)
class Scenario:
    """A fully validated scenario: its plant and firmware tables parsed once into typed, frozen configurations; the file's
    text is kept for the log's metadata."""

    name: str
    description: str
    duration_s: float
    seed: int
    robot: RobotParams
    gyro: GyroConfig
    battery: BatteryConfig
    firmware: FirmwareConfig
    release_tilt_deg: float
    stand_up_after_s: float | None
    commands: tuple[CommandStep, ...]
    disturbances: tuple[Disturbance, ...]
    faults: tuple[Fault, ...]
    criteria: Criteria
    source: str = "<built-in>"
    toml_text: str = field(default="", repr=False)

    @property
    def ticks(self) -> int:
        """Number of 4 ms ticks in the run."""
        return int(round(self.duration_s / TICK_S))

    def with_run_overrides(self, duration_s: float | None = None, seed: int | None = None) -> Scenario:
        """The same scenario with the command line's --duration/--seed applied."""
        changes: dict[str, Any] = {}
        if duration_s is not None:
            if not TICK_S <= duration_s <= MAX_DURATION_S:
                raise ConfigError(f"--duration: expected a number of seconds from {TICK_S} (one tick) to {MAX_DURATION_S:.0f}, got {duration_s}")
            changes["duration_s"] = float(duration_s)
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= 2**63 - 1:
                raise ConfigError(f"--seed: expected an integer from 0 to {2**63 - 1}, got {seed}")
            changes["seed"] = seed
        return replace(self, **changes)

    def with_config_tables(self, tables: dict[str, dict[str, Any]], source: str) -> Scenario:
        """The scenario with values of its config tables changed (table name -> key -> value), each validated over this
        scenario's config as the table would be in a file (errors name `source` and the table); the rest is shared."""
        changes = {name: CONFIG_TABLES[name].from_mapping(values, f"{source}: [{name}]", base=getattr(self, name))
                   for name, values in tables.items()}
        return replace(self, **changes)

    def with_items(self, items: dict[tuple[str, int], dict[str, Any]], source: str) -> Scenario:
        """The scenario with some command steps, disturbances or faults changed ((list, index) -> the item's whole table, as
        a file holds it), each validated as that item of a file would be (errors name `source`, the list and the item), the
        order and end-of-run rules checked again; the other items are shared."""
        if not items:
            return self
        changed: dict[str, list] = {}
        for (name, index), table in sorted(items.items()):
            parsed = changed.setdefault(name, list(getattr(self, name)))
            parsed[index] = ITEM_PARSERS[name](table, f"{source}: [[{name}]] #{index + 1}")
        scenario = replace(self, **{name: tuple(parsed) for name, parsed in changed.items()})
        _check_times(scenario, source)
        return scenario

    def to_metadata(self) -> dict[str, Any]:
        """What the MCAP log records of the scenario."""
        return {"name": self.name, "source": self.source, "duration_s": self.duration_s, "seed": self.seed, "toml": self.toml_text}


class Table:
    """Reads one TOML table, checking each key once and remembering which were read."""

    def __init__(self, data: Any, where: str):
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
        self.data = data
        self.where = where
        self.seen: set[str] = set()

    def _get(self, key: str, default: Any, expected: str, check: Callable[[Any], bool]) -> Any:
        self.seen.add(key)
        if key not in self.data:
            if default is REQUIRED:
                near = difflib.get_close_matches(key, [k for k in self.data if isinstance(k, str)], n=1, cutoff=0.75)
                typo = f"; the table has '{near[0]}': a typo?" if near else ""
                raise ConfigError(f"{self.where}: missing key '{key}' ({expected}){typo}")
            return default
        value = self.data[key]
        if not check(value):
            raise ConfigError(f"{self.where}: key '{key}': expected {expected}, got {shown(value)}")
        return value

    def number(self, key: str, default: Any = None, *, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> Any:
        bound = f"{'>' if lo_open else '>='} {lo}" if lo > -math.inf else ""
        expected = "a number" + (f" {bound}" if bound else "") + (f" and <= {hi}" if hi < math.inf else "")

        def ok(v: Any) -> bool:
            if not is_finite_number(v):
                return False
            return (v > lo if lo_open else v >= lo) and v <= hi

        value = self._get(key, default, expected, ok)
        return float(value) if value is not None and value is not REQUIRED else value

    def integer(self, key: str, default: Any = None, *, lo: int | None = None, hi: int | None = None) -> Any:
        expected = "an integer" + (f" from {lo} to {hi}" if lo is not None and hi is not None else f" >= {lo}" if lo is not None else "")

        def ok(v: Any) -> bool:
            return isinstance(v, int) and not isinstance(v, bool) and (lo is None or v >= lo) and (hi is None or v <= hi)

        return self._get(key, default, expected, ok)

    def string(self, key: str, default: Any = None, choices: tuple[str, ...] | None = None) -> Any:
        expected = f"one of {', '.join(choices)}" if choices else "a string"
        return self._get(key, default, expected, lambda v: isinstance(v, str) and (choices is None or v in choices))

    def boolean(self, key: str, default: Any = None) -> Any:
        return self._get(key, default, "true or false", lambda v: isinstance(v, bool))

    def range(self, key: str) -> tuple[float, float] | None:
        def ok(v: Any) -> bool:
            return (
                isinstance(v, list)
                and len(v) == 2
                and all(map(is_finite_number, v))
                and v[0] <= v[1]
            )

        value = self._get(key, None, "a range [low, high] of two numbers with low <= high", ok)
        return None if value is None else (float(value[0]), float(value[1]))

    def table(self, key: str) -> dict[str, Any]:
        self.seen.add(key)
        value = self.data.get(key, {})
        if not isinstance(value, dict):
            raise ConfigError(f"{self.where}: key '{key}': expected a table [{key}], got {type(value).__name__}")
        return value

    def array_of_tables(self, key: str) -> list[dict[str, Any]]:
        self.seen.add(key)
        value = self.data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise ConfigError(f"{self.where}: key '{key}': expected an array of tables [[{key}]]")
        return value

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            near = difflib.get_close_matches(unknown[0], sorted(self.seen), n=1, cutoff=0.75)
            hint = f"; did you mean '{near[0]}'?" if near else ""
            raise ConfigError(f"{self.where}: unknown key(s): {', '.join(unknown)} (known: {', '.join(sorted(self.seen))}){hint}")


REQUIRED = object()


def _command(data: Any, where: str) -> CommandStep:
    t = Table(data, where)
    step = CommandStep(t.number("t_s", REQUIRED, lo=0.0), t.integer("forward", 0, lo=-100, hi=100), t.integer("turn", 0, lo=-100, hi=100))
    t.done()
    return step


def _disturbance(data: Any, where: str) -> Disturbance:
    t = Table(data, where)
    kind = t.string("kind", REQUIRED, DISTURBANCE_KINDS)
    t_s = t.number("t_s", REQUIRED, lo=0.0)
    if kind == "push":
        d = Disturbance(
            kind,
            t_s,
            t.number("duration_s", REQUIRED, lo=0.0, lo_open=True),
            force_n=t.number("force_n", 0.0, lo=-1000.0, hi=1000.0),
            pitch_torque_nm=t.number("pitch_torque_nm", 0.0, lo=-100.0, hi=100.0),
        )
        t.done()  # a misspelt force (force_N) is named as such, not taken for a push of zero
        if d.force_n == 0.0 and d.pitch_torque_nm == 0.0:
            raise ConfigError(f"{where}: a push needs 'force_n' or 'pitch_torque_nm' (non-zero): a push of zero does nothing, so "
                              "leave it out (in a sweep, a push varied to zero is a member without it)")
    else:
        d = Disturbance(kind, t_s, t.number("duration_s", math.inf, lo=0.0, lo_open=True),
                        angle_deg=t.number("angle_deg", REQUIRED, lo=-30.0, hi=30.0))
    t.done()
    return d


def _fault(data: Any, where: str) -> Fault:
    t = Table(data, where)
    kind = t.string("kind", REQUIRED, FAULT_KINDS)
    t_s = t.number("t_s", REQUIRED, lo=0.0)
    if kind == "encoder_glitch":
        f = Fault(kind, t_s, 0.0, float(t.integer("counts", REQUIRED, lo=-(2**31), hi=2**31 - 1)))
    else:
        duration = t.number("duration_s", REQUIRED, lo=0.0, lo_open=True)
        if kind == "gyro_stuck":
            value = float(t.integer("counts", REQUIRED, lo=0, hi=1023))
        elif kind == "gyro_noise":
            value = t.number("noise_counts", REQUIRED, lo=0.0, lo_open=True, hi=500.0)
        elif kind in STATUS_FAULT_KINDS:
            value = 0.0
        else:
            value = t.number("dip_mv", REQUIRED, lo=0.0, lo_open=True, hi=10000.0)
        f = Fault(kind, t_s, duration, value)
    t.done()
    return f


def _criteria(data: Any, where: str) -> Criteria:
    t = Table(data, where)
    c = Criteria(
        upright=t.boolean("upright", True),
        max_abs_psi_deg=t.number("max_abs_psi_deg", None, lo=0.0, lo_open=True, hi=180.0),
        distance_m=t.range("distance_m"),
        heading_deg=t.range("heading_deg"),
        final_speed_m_s=t.number("final_speed_m_s", None, lo=0.0),
        calibration_converged=t.boolean("calibration_converged", True),
        no_overrun=t.boolean("no_overrun", True),
        max_pwm_saturation_pct=t.number("max_pwm_saturation_pct", None, lo=0.0, hi=100.0),
        ends_balancing=t.boolean("ends_balancing", None),
    )
    t.done()
    return c


# the lists of a scenario whose items are tables, and each item's parser (Scenario.with_items, sweep members)
ITEM_PARSERS: dict[str, Callable[[Any, str], Any]] = {"commands": _command, "disturbances": _disturbance, "faults": _fault}


def parse_scenario(text: str, source: str) -> Scenario:
    """Parse and validate a scenario's TOML text; `source` names it in error messages."""
    return scenario_from_data(parse_toml(text, source), source, text)


def scenario_from_data(data: dict[str, Any], source: str, text: str = "") -> Scenario:
    """Validate a scenario's tables as tomllib parses them from its file (`text`, the file itself, if at hand: logs keep
    it); parse_scenario without the parse, for a sweep's members, whose tables are made, not read."""
    top = Table(data, source)
    duration_s = top.number("duration_s", REQUIRED, lo=TICK_S, hi=MAX_DURATION_S)
    operator = Table(top.table("operator"), f"{source}: [operator]")
    scenario = Scenario(
        name=top.string("name", Path(source).stem),
        description=top.string("description", ""),
        duration_s=duration_s,
        seed=top.integer("seed", 0, lo=0, hi=2**63 - 1),
        **{name: config.from_mapping(top.table(name), f"{source}: [{name}]") for name, config in CONFIG_TABLES.items()},
        release_tilt_deg=operator.number("release_tilt_deg", 0.0, lo=-20.0, hi=20.0),
        stand_up_after_s=operator.number("stand_up_after_s", None, lo=0.0, lo_open=True),
        commands=tuple(_command(c, f"{source}: [[commands]] #{i + 1}") for i, c in enumerate(top.array_of_tables("commands"))),
        disturbances=tuple(_disturbance(d, f"{source}: [[disturbances]] #{i + 1}") for i, d in enumerate(top.array_of_tables("disturbances"))),
        faults=tuple(_fault(f, f"{source}: [[faults]] #{i + 1}") for i, f in enumerate(top.array_of_tables("faults"))),
        criteria=_criteria(top.table("criteria"), f"{source}: [criteria]"),
        source=source,
        toml_text=text,
    )
    operator.done()
    top.done()
    _check_times(scenario, source)
    return scenario


def _check_times(scenario: Scenario, source: str) -> None:
    """The command steps in order, and no step, disturbance or fault after the end of the run."""
    times = [c.t_s for c in scenario.commands]
    if times != sorted(times):
        raise ConfigError(f"{source}: [[commands]]: 't_s' must not decrease from one step to the next, got {times}")
    t_max = scenario.duration_s
    for what, items in (("commands", scenario.commands), ("disturbances", scenario.disturbances), ("faults", scenario.faults)):
        for i, item in enumerate(items):
            if item.t_s > t_max:
                raise ConfigError(f"{source}: [[{what}]] #{i + 1}: 't_s' = {item.t_s} is after the end of the run (duration_s = {t_max})")


DEFAULT_SOURCE = "<built-in default scenario>"


def scenario_text(path: str | Path | None) -> tuple[str, str]:
    """(the text, its source name) of a scenario file, or of the built-in demo for None; a ConfigError names a file that
    cannot be read."""
    if path is None:
        return resources.files("sim").joinpath("default_scenario.toml").read_text(encoding="utf-8"), DEFAULT_SOURCE
    p = Path(path)
    require_regular_file(p, "a scenario")
    try:
        return p.read_text(encoding="utf-8"), str(p)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read the scenario: {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    return parse_scenario(*scenario_text(path))


def default_scenario() -> Scenario:
    """The built-in demo: calibrate, balance, drive forward, turn, stop; drifting gyro, real battery."""
    return parse_scenario(*scenario_text(None))
