"""One chunk of members on the ordinary single-run SIL: what the process and dask engines run in their workers."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.timebase import TICK_US
from plant.sim import PlantDiverged
from sim.scenario import Scenario
from sim.sil import run_scenario
from sweep.members import Member, members
from sweep.results import diverged_row, row_of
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


def member_log_path(spec: SweepSpec, task: ChunkTask, member: Member) -> Path | None:
    """Where the member's log goes, if the task asks for logs at all (failures: kept only if it fails)."""
    return log_path(spec, task.log_dir, member.index) if task.logs != "none" and task.log_dir else None


def run_member(member: Member, scenario: Scenario, path: Path | None, logs: str = "none") -> dict[str, Any]:
    """The member run alone, exactly as `nxtway sil` runs its exported file: its row (a diverged plant is a failed row)."""
    try:
        run = run_scenario(scenario, path)
    except PlantDiverged as exc:
        return diverged_row(member, exc.time_us // TICK_US)
    if path is not None and logs == "failures" and run.passed:
        path.unlink(missing_ok=True)
    return row_of(member, run)


def run_chunk(spec: SweepSpec, task: ChunkTask) -> ChunkResult:
    """Run each member of the chunk alone (logs off unless asked)."""
    result = ChunkResult(task.start, task.stop)
    for member in members(spec, task.start, task.stop):
        row = run_member(member, member.scenario(), member_log_path(spec, task, member), task.logs)
        result.rows.append(row)
        result.robot_ticks += row["ticks"]
    return result
