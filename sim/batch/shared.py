"""Each distinct scenario table validated once per batch: members that share a [robot], [gyro], [battery] or [firmware] table share its config.

Validating a table costs 0.1-0.8 ms, as much as hundreds of the member's
ticks; a sweep's members mostly share the tables it does not vary. A table
is known by its content (sim.scenario.table_key), and the
first member with a bad table raises the error, naming itself.
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

from sim.scenario import table_key

T = TypeVar("T")


class SharedConfigs:
    """The configs made so far, by kind and table content."""

    def __init__(self) -> None:
        self._made: dict[tuple[str, str], Any] = {}
        self._by_id: dict[tuple[str, int], tuple[dict[str, Any], str]] = {}  # the very table seen before: its key (the table kept)

    def get(self, kind: str, table: dict[str, Any], make: Callable[[], T]) -> T:
        """The config of this kind made from an equal table, or make() now."""
        seen = self._by_id.get((kind, id(table)))
        if seen is not None and seen[0] is table:
            key = (kind, seen[1])
        else:
            text = table_key(table)
            self._by_id[(kind, id(table))] = (table, text)
            key = (kind, text)
        made = self._made.get(key)
        if made is None:
            made = self._made[key] = make()
        return made
