"""The sweep file: a base scenario, settings fixed for all members and the axes to vary, validated before anything runs.

Errors are ConfigErrors in the scenario files' style: "FILE: key: expected ..., got ...".
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import ConfigError, is_finite_number, parse_toml, require_regular_file
from sim.scenario import REQUIRED, Table
from sim.scenario_keys import PathPart, get_path, parse_path, set_path

MAX_MEMBERS = 10**9
AXIS_KINDS = ("values", "uniform", "normal", "scale", "per_member")
SCALE_KINDS = ("values", "uniform", "normal")


@dataclass(frozen=True)
class Axis:
    """One [[vary]] table: a dotted key of the scenario and how its value is chosen per member."""

    key: str
    path: tuple[PathPart, ...]
    kind: str  # values (a grid axis), uniform, normal, per_member (the seed)
    scale: bool = False  # the chosen number is a factor on the base value
    values: tuple[Any, ...] = ()
    low: float = 0.0  # uniform [low, high] / normal [mean, std]
    high: float = 0.0
    clip: tuple[float, float] | None = None
    integer: bool = False
    base_value: Any = None  # the base scenario's value (for scale)

    @property
    def is_grid(self) -> bool:
        """A grid axis (values): the sweep is the product of all of them."""
        return self.kind == "values"

    @property
    def column(self) -> str:
        """The results column holding this axis's choice (for scale: the factor)."""
        return f"scale({self.key})" if self.scale else self.key


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: `base` is the base scenario's raw table with [set] applied (never changed: members share its
    tables). Its derived figures are computed once (each member asks for them)."""

    source: str
    name: str
    description: str
    base: dict[str, Any]
    base_source: str
    members_per_point: int
    seed: int
    axes: tuple[Axis, ...]

    @functools.cached_property
    def grid_axes(self) -> tuple[Axis, ...]:
        """The grid axes, in file order (the last one varies fastest)."""
        return tuple(a for a in self.axes if a.is_grid)

    @functools.cached_property
    def random_axes(self) -> tuple[Axis, ...]:
        """The axes drawn at random per member, in file order (the order of the draws)."""
        return tuple(a for a in self.axes if not a.is_grid)

    @functools.cached_property
    def grid_points(self) -> int:
        """The number of grid points (1 without grid axes)."""
        return math.prod(len(a.values) for a in self.grid_axes)

    @functools.cached_property
    def members(self) -> int:
        """The number of members: each grid point times the random draws per point."""
        return self.grid_points * self.members_per_point

    @functools.cached_property
    def index_width(self) -> int:
        """Digits of a member's number in file names (NNNNNN.toml)."""
        return max(6, len(str(self.members - 1)))


def _is_number(v: Any) -> bool:
    return is_finite_number(v)


def _pair(t: Table, key: str, expected: str, ok: Any) -> tuple[float, float] | None:
    value = t._get(key, None, expected, lambda v: isinstance(v, list) and len(v) == 2 and all(map(_is_number, v)) and ok(*v))
    return None if value is None else (float(value[0]), float(value[1]))


def _choice(t: Table, where: str, allowed: tuple[str, ...]) -> tuple[str, dict[str, Any]]:
    """Which one of `allowed` the table gives, and its fields."""
    given = [k for k in allowed if k in t.data]
    if len(given) != 1:
        raise ConfigError(f"{where}: expected exactly one of {', '.join(allowed)}, got {', '.join(given) or 'none'}")
    kind = given[0]
    fields: dict[str, Any] = {}
    if kind == "values":
        values = t._get("values", None, "a non-empty array of values", lambda v: isinstance(v, list) and len(v) > 0)
        fields["values"] = tuple(values)
    elif kind == "uniform":
        fields["low"], fields["high"] = _pair(t, "uniform", "a range [low, high] of two numbers with low <= high, high - low finite",
                                              lambda a, b: a <= b and math.isfinite(float(b) - float(a)))
    elif kind == "normal":
        fields["low"], fields["high"] = _pair(t, "normal", "[mean, std] with std >= 0", lambda a, b: b >= 0)
    if kind in ("uniform", "normal"):
        fields["clip"] = _pair(t, "clip", "a range [low, high] of two numbers with low <= high", lambda a, b: a <= b)
        fields["integer"] = t.boolean("integer", False)
    for extra in ("clip", "integer"):
        if kind not in ("uniform", "normal") and extra in t.data:
            raise ConfigError(f"{where}: key '{extra}' goes with uniform or normal, not {kind}")
    return kind, fields


def _axis(data: Any, where: str, base: dict[str, Any]) -> Axis:
    t = Table(data, where)
    key = t.string("key", REQUIRED)
    path = parse_path(key)
    if not key or any(p == "" for p in path) or isinstance(path[0], int):
        raise ConfigError(f"{where}: key 'key': expected a dotted path into the scenario (robot.M, disturbances.0.force_n), got {key!r}")
    if path[0] in ("name", "description"):
        raise ConfigError(f"{where}: key 'key': the member's {path[0]} is the sweep's, it cannot be varied")
    kind, fields = _choice(t, where, AXIS_KINDS)
    if kind == "per_member":
        t._get("per_member", None, "true", lambda v: v is True)
        if path != ("seed",):
            raise ConfigError(f"{where}: per_member draws the scenario seed: it needs key = \"seed\", got {key!r}")
        axis = Axis(key, path, "per_member")
    elif kind == "scale":
        sub = Table(t.table("scale"), f"{where}: scale")
        scale_kind, fields = _choice(sub, f"{where}: scale", SCALE_KINDS)
        sub.done()
        if scale_kind == "values" and not all(map(_is_number, fields["values"])):
            raise ConfigError(f"{where}: scale: key 'values': expected an array of numbers (factors), got {list(fields['values'])!r}")
        base_value = get_path(base, path, where)
        numbers = base_value if isinstance(base_value, list) else [base_value]
        if not numbers or not all(map(_is_number, numbers)):
            raise ConfigError(f"{where}: scale needs a number (or a list of numbers) at '{key}', the base scenario has {base_value!r}")
        axis = Axis(key, path, scale_kind, scale=True, base_value=copy.deepcopy(base_value), **fields)
    else:
        if kind != "values" and path == ("seed",):
            raise ConfigError(f"{where}: the seed is an integer: vary it with values = [...] or per_member = true")
        axis = Axis(key, path, kind, **fields)
    t.done()
    return axis


def _load_base(top: Table, sweep_path: Path, where: str) -> tuple[dict[str, Any], str]:
    """The base scenario's raw table and its source: a file relative to the sweep file, or the inline [base] table."""
    if "base" not in top.data and "duration_s" in top.data:
        raise ConfigError(f"{where}: this is a scenario file, not a sweep file (it has duration_s and no base): run it with "
                          f"nxtway sil, or sweep it from a sweep file that says base = \"{Path(where).name}\"")
    value = top._get("base", REQUIRED, 'a scenario file name ("scenarios/push_recover.toml", relative to the sweep file) or a [base] table',
                     lambda v: isinstance(v, (str, dict)))
    if isinstance(value, dict):
        return copy.deepcopy(value), f"{where}: [base]"
    path = (sweep_path.parent / value)
    require_regular_file(path, "a base scenario")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{where}: key 'base': no such scenario file {str(path)!r}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: key 'base': cannot read {str(path)!r}: {exc}") from None
    return parse_toml(text, str(path)), str(path)


def parse_sweep(text: str, source: str, *, members: int | None = None, settings: list[tuple[str, Any]] = ()) -> SweepSpec:
    """Parse and validate a sweep file's text; `members` and `settings` are the command line's --members/--set overrides."""
    top = Table(parse_toml(text, source), source)
    base, base_source = _load_base(top, Path(source), source)
    name = top.string("name", Path(source).stem)
    description = top.string("description", "")
    seed = top.integer("seed", 0, lo=0, hi=2**63 - 1)
    count = top.integer("members", None, lo=1, hi=MAX_MEMBERS)
    fixed = top.table("set")
    for key, value in _flatten(fixed):
        set_path(base, parse_path(key), value, f"{source}: [set] {key}")
    for key, value in settings:
        set_path(base, parse_path(key), value, f"--set {key}")
    axes = tuple(_axis(v, f"{source}: [[vary]] #{i + 1}", base) for i, v in enumerate(top.array_of_tables("vary")))
    top.done()
    seen: dict[str, int] = {}
    for i, axis in enumerate(axes):
        if axis.key in seen:
            raise ConfigError(f"{source}: [[vary]] #{i + 1}: key {axis.key!r} is already varied by [[vary]] #{seen[axis.key] + 1}")
        seen[axis.key] = i
    if members is not None:
        count = members
    has_random = any(not a.is_grid for a in axes)
    if has_random and count is None:
        raise ConfigError(f"{source}: missing key 'members' (the number of random draws per grid point; the sweep has random axes)")
    if not has_random and count not in (None, 1):
        raise ConfigError(f"{source}: key 'members': {count} members would repeat identical runs: add a random [[vary]] "
                          "(uniform, normal, or key = \"seed\" with per_member = true)")
    spec = SweepSpec(source, name, description, base, base_source, count or 1, seed, axes)
    if spec.members > MAX_MEMBERS:
        raise ConfigError(f"{source}: the sweep has {spec.members} members ({spec.grid_points} grid points x {spec.members_per_point}), "
                          f"at most {MAX_MEMBERS}")
    return spec


def _flatten(table: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """[set]'s entries as (dotted key, value): `robot.M = 0.9` and `[set.robot] M = 0.9` alike (in file order; a loop, not a
    recursion, so a key thousands of parts deep is only a long key)."""
    items: list[tuple[str, Any]] = []
    stack: list[tuple[str, Any]] = [(prefix, table)]
    while stack:
        at, node = stack.pop()
        for key, value in reversed(list(node.items())):
            if isinstance(value, dict):
                stack.append((f"{at}{key}.", value))
            else:
                stack.append((f"{at}{key}", value))
        while stack and not isinstance(stack[-1][1], dict):
            items.append(stack.pop())
    return items


def load_sweep(path: str | Path, *, members: int | None = None, settings: list[tuple[str, Any]] = ()) -> SweepSpec:
    """Read and validate a sweep file."""
    p = Path(path)
    require_regular_file(p, "a sweep")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such sweep file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read the sweep: {exc}") from None
    return parse_sweep(text, str(p), members=members, settings=list(settings))
