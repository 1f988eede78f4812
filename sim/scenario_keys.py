"""A scenario's dotted keys (robot.M, battery.initial_mv, firmware.k_f, disturbances.0.force_n): read and set in a
scenario's tables, with the defaults of the config tables where the file leaves a value out. The spelling of a sweep's
[set] and [[vary]] keys and of `--set KEY=VALUE` on `nxtway sil`, `nxtway sweep` and `nxtway replay`."""

from __future__ import annotations

import copy
import tomllib
from typing import Any

from core.errors import ConfigError, parse_toml
from sim import tomlw
from sim.scenario import CONFIG_TABLES, Scenario, parse_scenario, scenario_text

PathPart = str | int


def parse_path(key: str) -> tuple[PathPart, ...]:
    """A dotted key as its parts; a part made of digits is a list index (disturbances.0.force_n)."""
    return tuple(int(p) if p.isascii() and p.isdigit() else p for p in key.split("."))  # "²" is a digit, but no index


def _section_defaults(data: dict[str, Any], section: str) -> dict[str, Any] | None:
    """The full table of a plant/firmware section with the defaults filled in, for values the base does not set."""
    config = CONFIG_TABLES.get(section)
    return None if config is None else config.from_mapping(data.get(section, {}), f"[{section}]").to_dict()


_TOP_DEFAULTS = {"seed": 0}


def get_path(data: dict[str, Any], path: tuple[PathPart, ...], where: str) -> Any:
    """The value at `path` in a scenario's table, the default where the table leaves it out."""
    node: Any = data
    for i, part in enumerate(path):
        if isinstance(node, list):
            if not isinstance(part, int) or part >= len(node):
                raise ConfigError(f"{where}: {'.'.join(map(str, path[:i]))} has {len(node)} item(s), no item {part}")
            node = node[part]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        elif i == 0 and part in CONFIG_TABLES:
            node = {}
        elif i == 0 and part in _TOP_DEFAULTS:
            node = _TOP_DEFAULTS[part]
        elif i == 1 and isinstance(path[0], str) and (defaults := _section_defaults(data, path[0])) is not None and part in defaults:
            node = defaults[part]
        else:
            raise ConfigError(f"{where}: the scenario has no value at '{'.'.join(map(str, path[: i + 1]))}' (and no default)")
    return node


def set_path(data: dict[str, Any], path: tuple[PathPart, ...], value: Any, where: str) -> None:
    """Set the value at `path` in a scenario's table, creating tables (and lists from their defaults) on the way."""
    node: Any = data
    for i, part in enumerate(path[:-1]):
        nxt = path[i + 1]
        if isinstance(node, list):
            if not isinstance(part, int) or part >= len(node):
                raise ConfigError(f"{where}: {'.'.join(map(str, path[:i]))} has {len(node)} item(s), no item {part}")
            node = node[part]
            continue
        if not isinstance(node, dict) or isinstance(part, int):
            raise ConfigError(f"{where}: '{'.'.join(map(str, path[:i + 1]))}' is not a table")
        if part not in node:
            node[part] = copy.deepcopy(get_path(data, path[: i + 1], where)) if isinstance(nxt, int) else {}
        node = node[part]
    last = path[-1]
    if isinstance(node, list):
        if not isinstance(last, int) or last >= len(node):
            raise ConfigError(f"{where}: {'.'.join(map(str, path[:-1]))} has {len(node)} item(s), no item {last}")
        node[last] = value
    elif isinstance(node, dict) and isinstance(last, str):
        node[last] = value
    else:
        raise ConfigError(f"{where}: '{'.'.join(map(str, path[:-1]))}' is not a table")


def parse_set_option(text: str) -> tuple[str, Any]:
    """A --set KEY=VALUE option: the dotted key and its TOML value."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set: expected KEY=VALUE (a dotted scenario key and a TOML value, e.g. duration_s=2.0), got {text!r}")
    try:
        return key.strip(), tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        raise ConfigError(f"--set {key.strip()}: expected a TOML value (a number, true/false, \"text\" or [a list]), got {raw!r}") from None


def scenario_with_settings(path: str | None, settings: list[tuple[str, Any]]) -> Scenario:
    """The scenario file at `path` (None: the built-in demo) with `--set KEY=VALUE` settings applied, as a sweep's [set]
    applies them. Its text, which the log records, is the file with the settings in, named in its first comment, so the
    log says what ran and the text alone runs it again."""
    text, source = scenario_text(path)
    if not settings:
        return parse_scenario(text, source)
    data = parse_toml(text, source)
    for key, value in settings:
        set_path(data, parse_path(key), value, f"--set {key}")
    header = f"{source} with " + ", ".join(f"{key} = {tomlw.value_text(value)}" for key, value in settings)
    return parse_scenario(tomlw.dumps(data, header), source)
