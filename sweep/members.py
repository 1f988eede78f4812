"""A sweep's members: member k's varied values and its exact scenario file, the same whatever the chunking or the engine.

Member k sits at grid point k // members_per_point (the grid in file order,
the last grid axis fastest) and takes draw k % members_per_point there; its
random values come from numpy's default_rng seeded with [sweep seed, k],
drawn axis by axis in file order. Members are made one at a time (`members`
is a generator), so no sweep ever holds a list of all of them.
"""

from __future__ import annotations

import copy
import functools
import json
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from core.errors import ConfigError
from sim import tomlw
from sim.scenario import CONFIG_TABLES, ITEM_PARSERS, Scenario, Table, parse_scenario, scenario_from_data
from sim.scenario_keys import set_path
from sweep.spec import Axis, SweepSpec


@dataclass(frozen=True)
class Member:
    """One member: its number, each axis's choice by column (for scale: the factor), and its scenario's tables (`data`)
    with the comment lines of its file (`header`); `text` is that file. `base` is the sweep's typed base scenario where
    the member differs from it only in its seed, in values of config tables (`config_values`: table -> key -> value) and
    in values of command steps, disturbances or faults (`item_tables`: (list, index) -> the item's table)."""

    index: int
    choices: dict[str, Any]
    seed: int
    data: dict[str, Any]
    header: str
    source: str
    base: Scenario | None = field(default=None, repr=False, compare=False)  # base_scenario(spec)
    config_values: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False, compare=False)
    item_tables: dict[tuple[str, int], dict[str, Any]] = field(default_factory=dict, repr=False, compare=False)

    @functools.cached_property
    def text(self) -> str:
        """The member's scenario file, which `nxtway sil` runs alone."""
        return tomlw.dumps(self.data, self.header)

    def scenario(self, with_text: bool = True) -> Scenario:
        """The member's scenario, validated exactly as `nxtway sil` validates its file (a bad value names the member).
        Without text, it carries no TOML text (for runs that log nothing) and skips the file: the base's typed scenario
        with the member's values replaced (each validated as in a file: a config table's key, or the varied item whole),
        where the member varies only those; else made from the member's tables, which are what tomllib parses from that
        file."""
        try:
            if with_text:
                return parse_scenario(self.text, self.source)
            if self.base is not None:
                seed = Table({"seed": self.seed}, self.source).integer("seed", 0, lo=0, hi=2**63 - 1)
                made = self.base.with_config_tables(self.config_values, self.source).with_items(self.item_tables, self.source)
                return replace(made, name=self.data["name"], seed=seed, source=self.source, toml_text="")
            return scenario_from_data(self.data, self.source)
        except ConfigError as exc:
            varied = ", ".join(f"{k} = {json.dumps(v)}" for k, v in self.choices.items())
            raise ConfigError(f"{exc} (member {self.index}: {varied})") from None


def _copy_along(data: dict[str, Any], path: tuple) -> None:
    """Replace the tables and lists on `path` in `data` by copies (those that exist), so that setting the value at its end
    changes no table another member (or the base) shares: members share the base's tables they do not vary."""
    node: Any = data
    for part in path[:-1]:
        if isinstance(node, dict) and isinstance(part, str) and isinstance(node.get(part), (dict, list)):
            node[part] = _shallow(node[part])
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node) and isinstance(node[part], (dict, list)):
            node[part] = _shallow(node[part])
        else:
            return
        node = node[part]


def _shallow(value: dict | list) -> dict | list:
    return dict(value) if isinstance(value, dict) else list(value)


def _draw(axis: Axis, rng: np.random.Generator) -> Any:
    if axis.kind == "per_member":
        return int(rng.integers(0, 2**63 - 1))
    value = float(rng.uniform(axis.low, axis.high)) if axis.kind == "uniform" else float(rng.normal(axis.low, axis.high))
    if axis.clip is not None:
        value = min(max(value, axis.clip[0]), axis.clip[1])
    return int(round(value)) if axis.integer else value


def _scaled(base: Any, factor: float) -> Any:
    """The base value times the factor, elementwise for a list."""
    if isinstance(base, list):
        return [float(x) * factor for x in base]
    return float(base) * factor


def member_choices(spec: SweepSpec, index: int) -> dict[str, Any]:
    """Each axis's choice for member `index`, by column, in file order."""
    if not 0 <= index < spec.members:
        raise ConfigError(f"{spec.source}: no member {index} (the sweep has members 0 to {spec.members - 1})")
    point, draws = divmod(index, spec.members_per_point)
    grid = spec.grid_axes
    picks: dict[str, Any] = {}
    for axis in reversed(grid):
        point, i = divmod(point, len(axis.values))
        picks[axis.column] = axis.values[i]
    randoms = spec.random_axes
    if randoms:
        rng = np.random.default_rng([spec.seed, index])
        for axis in randoms:
            picks[axis.column] = _draw(axis, rng)
    return {a.column: picks[a.column] for a in spec.axes}


def member_name(spec: SweepSpec, index: int) -> str:
    """The member's scenario name (and file stem): the sweep's name and its number."""
    return f"{spec.name}-{index:0{spec.index_width}d}"


def _unvaried_tables(spec: SweepSpec, index: int) -> dict[str, Any]:
    """Member `index`'s top-level table before its values are set: the base's, named after the member, without its
    description; its tables are the base's own (a member copies those it varies, along the path)."""
    data = dict(spec.base)
    data["name"] = member_name(spec, index)
    data.pop("description", None)
    return data


def _typed(axis: Axis, base: dict[str, Any]) -> bool:
    """The axis varies the seed, one value of a config table or one value of an item the base has (disturbances.0.force_n):
    a member can be made by replacing it in the base's typed scenario."""
    path = axis.path
    if path == ("seed",) or (len(path) == 2 and path[0] in CONFIG_TABLES):
        return True
    items = base.get(path[0]) if len(path) == 3 and path[0] in ITEM_PARSERS else None
    return isinstance(items, list) and isinstance(path[1], int) and 0 <= path[1] < len(items) and isinstance(items[path[1]], dict)


def base_scenario(spec: SweepSpec) -> Scenario | None:
    """The sweep's base as a typed scenario (parsed once), if its members differ from it only in seeds and values of config
    tables; None if they vary more, or if the base alone is not a valid scenario (its members then are, one by one)."""
    if not spec.axes or not all(_typed(axis, spec.base) for axis in spec.axes):
        return None
    try:
        return scenario_from_data(_unvaried_tables(spec, 0), f"{spec.source}: base")
    except ConfigError:
        return None


PUSH_MAGNITUDES = ("force_n", "pitch_torque_nm")


def _drop_zero_pushes(spec: SweepSpec, data: dict[str, Any]) -> list[int]:
    """Zero is a value (issue 31): a push whose force or pitch torque the sweep varies, and which the member's values leave
    at zero in both, is a member without that push (a scenario file written by hand still refuses a push of zero). The
    pushes are taken out of the member's own copy of the list; the indices of those left out, in the base's numbering."""
    varied = {a.path[1] for a in spec.axes if len(a.path) == 3 and a.path[0] == "disturbances" and a.path[2] in PUSH_MAGNITUDES}
    items = data.get("disturbances")
    if not varied or not isinstance(items, list):
        return []
    zero = [i for i in sorted(varied) if isinstance(i, int) and 0 <= i < len(items) and isinstance(items[i], dict)
            and items[i].get("kind") == "push"
            and all(type(items[i].get(k, 0)) in (int, float) and items[i].get(k, 0) == 0 for k in PUSH_MAGNITUDES)]
    if zero:
        data["disturbances"] = [d for i, d in enumerate(items) if i not in zero]
    return zero


def build_member(spec: SweepSpec, index: int, base: Scenario | None = None) -> Member:
    """Member `index` of the sweep, with its scenario file's text (base: base_scenario(spec), if made already)."""
    choices = member_choices(spec, index)
    data = _unvaried_tables(spec, index)
    config_values: dict[str, dict[str, Any]] = {}
    items: set[tuple[str, int]] = set()
    for axis in spec.axes:
        choice = choices[axis.column]
        value = _scaled(axis.base_value, choice) if axis.scale else copy.deepcopy(choice)
        _copy_along(data, axis.path)
        set_path(data, axis.path, value, f"{spec.source}: member {index}: {axis.key}")
        if base is not None and axis.path[0] in CONFIG_TABLES:
            config_values.setdefault(axis.path[0], {})[axis.path[1]] = value
        elif base is not None and axis.path[0] in ITEM_PARSERS:
            items.add((axis.path[0], axis.path[1]))
    left_out = _drop_zero_pushes(spec, data)
    if left_out:
        base = None  # an item the base has is not the member's: it is made from its own tables
    varied = "".join(f"\n  {k} = {json.dumps(v)}" for k, v in choices.items())
    header = (f"member {index} of {spec.members} of the sweep {spec.name!r} ({spec.source}; base {spec.base_source})"
              f"\nvaried:{varied or ' nothing'}\nrun it alone: nxtway sil THIS_FILE")
    header += "".join(f"\nleft out: the base's disturbances.{i}, a push varied to zero (in a sweep, a member without it)" for i in left_out)
    seed = data.get("seed", 0)
    return Member(index, choices, seed if isinstance(seed, int) and not isinstance(seed, bool) else -1, data, header,
                  f"{spec.source}: member {index}", base, config_values, {key: data[key[0]][key[1]] for key in items})


def members(spec: SweepSpec, start: int, stop: int) -> Iterator[Member]:
    """Members start .. stop - 1, made one at a time."""
    base = base_scenario(spec) if start < min(stop, spec.members) else None
    for index in range(start, min(stop, spec.members)):
        yield build_member(spec, index, base)


def check_axes(spec: SweepSpec) -> None:
    """Validate every grid value (and member 0) now, before any run: a bad value names the member, the key and the value."""
    build_member(spec, 0).scenario()
    grid = spec.grid_axes
    stride = spec.members_per_point
    for axis in reversed(grid):
        for i in range(1, len(axis.values)):
            build_member(spec, i * stride).scenario()
        stride *= len(axis.values)
