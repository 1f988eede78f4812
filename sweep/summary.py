"""The sweep's running totals, its worst members and the --json / summary.json object, in memory bounded by a few lists."""

from __future__ import annotations

import heapq
import math
from array import array
from typing import Any

import numpy as np

from sweep import stats
from sweep.results import axis_type
from sweep.runner import ChunkResult
from sweep.spec import SweepSpec

WORST_COUNT = 10
MAX_FAILING_FILES = 1000  # DIR/members/ holds the first failing members by number, at most this many
SAMPLE_MAX = 50_000  # the sensitivity (and the report's scatter) use about this many members at most, chosen by number


def numeric_axes(spec: SweepSpec) -> list[str]:
    """The columns of the varied keys that have a numeric value (numbers, booleans, scale factors), per_member seeds not."""
    return [a.column for a in spec.axes if axis_type(a) in ("int64", "float64", "bool") and a.kind != "per_member"]


def never_released(row: dict[str, Any]) -> bool:
    """A member the operator never let go of (calibration never converged, say): it never balanced, and its max |pitch|
    (measured only after release) is no figure at all, not 0 deg."""
    return not row.get("diverged") and not row.get("fell") and not row.get("upright_time_s")


def badness(row: dict[str, Any]) -> tuple:
    """Sort key, smallest worst: diverged plants first, then fallen members (earliest fall first), then the other failed
    members (largest max |pitch| first, those never released last), then passed ones by largest max |pitch|, then by number."""
    if row.get("diverged"):
        return (-1, row["ticks"], row["member"])
    if row["fell"]:
        return (0, row["fall_time_s"] if row["fall_time_s"] is not None else 0.0, row["member"])
    return (1 if not row["passed"] else 2, -row["max_abs_psi_deg"], row["member"])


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
        self._numeric = numeric_axes(spec)
        self._stride = max(1, math.ceil(spec.members / SAMPLE_MAX))
        self._sample = array("d")  # per sampled member: its number, passed, max |pitch| (NaN: diverged or never released), the keys
        self.failures_by_criterion: dict[str, int] = {}
        self.diverged = 0
        self.never_released = 0

    def add(self, chunk: ChunkResult) -> None:
        """Take one chunk's rows."""
        self.robot_ticks += chunk.robot_ticks
        for row in chunk.rows:
            self.completed += 1
            self.passed += bool(row["passed"])
            if not row["passed"]:
                _push_smallest(self._failing, row["member"], MAX_FAILING_FILES)
            held = never_released(row)
            self.never_released += held
            self.diverged += bool(row.get("diverged"))
            failed_criteria = self._count_criteria(row)
            if stats.sample_member(row["member"], self._stride):
                psi = row.get("max_abs_psi_deg")
                self._sample.extend([row["member"], float(bool(row["passed"])), math.nan if held or psi is None else float(psi),
                                     *(_number(row.get(c)) for c in self._numeric)])
            key = badness(row)
            entry = {
                "member": row["member"],
                "passed": row["passed"],
                "diverged": bool(row.get("diverged")),
                "fell": row.get("fell"),
                "fall_time_s": row.get("fall_time_s"),
                "max_abs_psi_deg": row.get("max_abs_psi_deg"),
                "never_released": held,
                "failed_criteria": failed_criteria,
                "varied": {c: row[c] for c in self._columns},
            }
            if len(self._worst) < WORST_COUNT:
                heapq.heappush(self._worst, (_Neg(key), entry))
            elif key < self._worst[0][0].key:
                heapq.heapreplace(self._worst, (_Neg(key), entry))

    def _count_criteria(self, row: dict[str, Any]) -> list[str]:
        """Count the row's failed criteria (every criterion is listed, failed by none or not); their names."""
        failed = []
        for name, value in row.items():
            if name.startswith("criterion.") and name.endswith(".passed"):
                criterion = name[len("criterion."):-len(".passed")]
                self.failures_by_criterion.setdefault(criterion, 0)
                if value is False:
                    self.failures_by_criterion[criterion] += 1
                    failed.append(criterion)
        return failed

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
            "pass_rate_ci": [float(v) for v in stats.wilson(self.passed, self.completed)] if self.completed else None,
            "failures_by_criterion": {**self.failures_by_criterion, "diverged": self.diverged},
            "never_released": self.never_released,
            "robot_ticks": self.robot_ticks,
            "wall_time_s": round(wall_time_s, 3),
            "robot_ticks_per_s": round(self.robot_ticks / wall_time_s, 1) if wall_time_s > 0 else None,
            "engine": engine,
            "workers": workers,
            "out": out,
            "worst": self.worst(),
            "sensitivity": self.sensitivity(),
        }

    def sample(self) -> dict[str, np.ndarray]:
        """The sampled members' columns, sorted by member (the same arrays whatever order the chunks came in)."""
        names = ["member", "passed", "max_abs_psi_deg", *self._numeric]
        data = np.frombuffer(self._sample, dtype=float).reshape(-1, len(names))
        data = data[np.argsort(data[:, 0], kind="stable")]
        return {name: data[:, i] for i, name in enumerate(names)}

    def sensitivity(self) -> dict[str, Any]:
        """Which varied key matters: per numeric key, its rank correlation with the verdict (1 passed, 0 failed) and with
        max |pitch| (members that were released and did not diverge), and its coefficient in the verdict's logistic
        regression on all the keys (sweep/stats.py); keys ranked by how surely they move the verdict, then max |pitch|
        (_importance)."""
        data = self.sample()
        n = len(data["member"])
        fit = stats.logistic({k: data[k] for k in self._numeric}, data["passed"])
        keys = []
        for k in self._numeric:
            keys.append({"key": k,
                         "verdict": stats.spearman(data[k], data["passed"]),
                         "max_abs_psi_deg": stats.spearman(data[k], data["max_abs_psi_deg"]),
                         "logistic": fit["coef"].get(k) if fit else None})
        keys.sort(key=_importance)
        return {
            "members": n,
            "sampled": self._stride > 1,
            "ranked": [e["key"] for e in keys],
            "keys": keys,
            "logistic": None if fit is None else {k: fit[k] for k in ("separated", "ridge", "converged", "intercept")},
        }


class _Neg:
    """Reverses the order of a key, for a max-heap on heapq."""

    __slots__ = ("key",)

    def __init__(self, key: tuple):
        self.key = key

    def __lt__(self, other: _Neg) -> bool:
        return other.key < self.key


def _clear_of_zero(r: dict[str, Any] | None) -> float:
    """How far a correlation's 95 % interval stays from 0 (0 if it spans 0, or there is no correlation)."""
    if r is None:
        return 0.0
    lo, hi = r["ci"]
    return max(lo, -hi, 0.0)


def _importance(entry: dict[str, Any]) -> tuple:
    """Sort key, most important first: the verdict's correlation interval's distance from 0 (a key that surely moves the
    verdict), then max |pitch|'s, then the size of the verdict's and max |pitch|'s correlations, then the key's name. So
    one failure in a hundred members (every verdict interval across 0) ranks the keys by what they do to the pitch."""
    verdict, psi = entry["verdict"], entry["max_abs_psi_deg"]
    return (-_clear_of_zero(verdict), -_clear_of_zero(psi), -abs(verdict["rho"]) if verdict else 0.0,
            -abs(psi["rho"]) if psi else 0.0, entry["key"])


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _push_smallest(heap: list[int], value: int, limit: int) -> None:
    if len(heap) < limit:
        heapq.heappush(heap, -value)
    elif value < -heap[0]:
        heapq.heapreplace(heap, -value)
