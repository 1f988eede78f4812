"""One chunk of members on the ordinary single-run SIL: what the process and dask engines run in their workers."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nxtway.sil import run_scenario
from sweep.members import members
from sweep.results import row_of
from sweep.spec import SweepSpec

LOG_CHOICES = ("none", "failures", "all")


@dataclass(frozen=True)
class ChunkTask:
    """Members start .. stop - 1 of a sweep; logs (none, failures, all) go to `log_dir` as NNNNNN.mcap."""

    start: int
    stop: int
    logs: str = "none"
    log_dir: str | None = None


@dataclass
class ChunkResult:
    """A chunk's rows (one per member, in member order) and the robot-ticks it ran."""

    start: int
    stop: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    robot_ticks: int = 0


def log_path(spec: SweepSpec, log_dir: str | Path, index: int) -> Path:
    """Where member `index`'s log goes: DIR/logs/NNNNNN.mcap."""
    return Path(log_dir) / f"{index:0{spec.index_width}d}.mcap"


def run_chunk(spec: SweepSpec, task: ChunkTask) -> ChunkResult:
    """Run each member of the chunk alone, exactly as `nxtway sil` runs its exported file (logs off unless asked)."""
    result = ChunkResult(task.start, task.stop)
    for member in members(spec, task.start, task.stop):
        scenario = member.scenario()
        path = log_path(spec, task.log_dir, member.index) if task.logs != "none" and task.log_dir else None
        run = run_scenario(scenario, path)
        if path is not None and task.logs == "failures" and run.passed:
            path.unlink(missing_ok=True)
        result.rows.append(row_of(member, run))
        result.robot_ticks += run.ticks
    return result
