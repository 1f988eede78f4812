"""The sweep's running totals, its worst members and the --json / summary.json object, in memory bounded by a few lists."""

from __future__ import annotations

import heapq
from typing import Any

from sweep.runner import ChunkResult
from sweep.spec import SweepSpec

WORST_COUNT = 10
MAX_FAILING_FILES = 1000  # DIR/members/ holds the first failing members by number, at most this many


def badness(row: dict[str, Any]) -> tuple:
    """Sort key, smallest worst: diverged plants first, then fallen members (earliest fall first), then by largest max |pitch|, then by number."""
    if row.get("diverged"):
        return (-1, row["ticks"], row["member"])
    if row["fell"]:
        return (0, row["fall_time_s"] if row["fall_time_s"] is not None else 0.0, row["member"])
    return (1, -row["max_abs_psi_deg"], row["member"])


class Tracker:
    """Counts passed and failed members and keeps the worst ones and the first failing ones."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        self.completed = 0
        self.passed = 0
        self.robot_ticks = 0
        self._worst: list[tuple[tuple, dict[str, Any]]] = []  # max-heap by badness (negated), WORST_COUNT long
        self._failing: list[int] = []  # max-heap (negated) of the smallest failing member numbers
        self._columns = [a.column for a in spec.axes]

    def add(self, chunk: ChunkResult) -> None:
        """Take one chunk's rows."""
        self.robot_ticks += chunk.robot_ticks
        for row in chunk.rows:
            self.completed += 1
            self.passed += bool(row["passed"])
            if not row["passed"]:
                _push_smallest(self._failing, row["member"], MAX_FAILING_FILES)
            key = badness(row)
            entry = {
                "member": row["member"],
                "passed": row["passed"],
                "diverged": bool(row.get("diverged")),
                "fell": row.get("fell"),
                "fall_time_s": row.get("fall_time_s"),
                "max_abs_psi_deg": row.get("max_abs_psi_deg"),
                "varied": {c: row[c] for c in self._columns},
            }
            if len(self._worst) < WORST_COUNT:
                heapq.heappush(self._worst, (_Neg(key), entry))
            elif key < self._worst[0][0].key:
                heapq.heapreplace(self._worst, (_Neg(key), entry))

    @property
    def failed(self) -> int:
        """Members run that failed."""
        return self.completed - self.passed

    def worst(self) -> list[dict[str, Any]]:
        """The worst members, worst first."""
        return [e for _, e in sorted(self._worst, key=lambda p: p[0].key)]

    def failing(self) -> list[int]:
        """The first failing member numbers (at most MAX_FAILING_FILES), in order."""
        return sorted(-i for i in self._failing)

    def summary(self, *, engine: str, workers: int, out: str, wall_time_s: float) -> dict[str, Any]:
        """The --json object (also DIR/summary.json)."""
        members = self.spec.members
        return {
            "sweep": self.spec.name,
            "source": self.spec.source,
            "members": members,
            "completed": self.completed,
            "incomplete": self.completed < members,
            "passed": self.passed,
            "failed": self.failed,
            "pass_rate": self.passed / self.completed if self.completed else None,
            "robot_ticks": self.robot_ticks,
            "wall_time_s": round(wall_time_s, 3),
            "robot_ticks_per_s": round(self.robot_ticks / wall_time_s, 1) if wall_time_s > 0 else None,
            "engine": engine,
            "workers": workers,
            "out": out,
            "worst": self.worst(),
        }


class _Neg:
    """Reverses the order of a key, for a max-heap on heapq."""

    __slots__ = ("key",)

    def __init__(self, key: tuple):
        self.key = key

    def __lt__(self, other: _Neg) -> bool:
        return other.key < self.key


def _push_smallest(heap: list[int], value: int, limit: int) -> None:
    if len(heap) < limit:
        heapq.heappush(heap, -value)
    elif value < -heap[0]:
        heapq.heapreplace(heap, -value)
