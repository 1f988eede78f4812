"""Writes scenario tables back to TOML text that tomllib reads to the same values (floats exactly, via repr)."""

from __future__ import annotations

import json
import math
import re
from typing import Any

from core.errors import ConfigError

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(key: str) -> str:
    return key if _BARE_KEY.match(key) else _string(key)


def _string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(value: Any, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(c in text for c in ".eE") else text + ".0"
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v, where) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v, where)}" for k, v in value.items()) + " }"
    raise ConfigError(f"{where}: cannot write a {type(value).__name__} value to a scenario file: {value!r}")


def value_text(value: Any, where: str = "a value") -> str:
    """One value as TOML writes it (for messages and comments that show a setting as the file would)."""
    return _value(value, where)


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _emit(table: dict[str, Any], prefix: str, lines: list[str]) -> None:
    for k, v in table.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_key(k)} = {_value(v, prefix + k)}")
    for k, v in table.items():
        name = prefix + _key(k)
        if isinstance(v, dict):
            lines.extend(["", f"[{name}]"])
            _emit(v, name + ".", lines)
        elif _is_table_array(v):
            for item in v:
                lines.extend(["", f"[[{name}]]"])
                _emit(item, name + ".", lines)


def dumps(data: dict[str, Any], header: str = "") -> str:
    """TOML text of `data` (nested tables and arrays of tables), preceded by `header` as comment lines."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    _emit(data, "", lines)
    return "\n".join(lines).lstrip("\n") + "\n"
