"""The vector engine's chunk runner: a sweep chunk's members as one batch of the batch engine (sim.batch.engine.run_batch).

A member whose log is asked for is run again alone with its log, and the two
rows must agree to the bit. Where the C engine cannot be had, the chunk's
members run alone (the reference code): the same rows.
"""

from __future__ import annotations

from typing import Any

from core.errors import NxtwayError
from sim.batch import ckernel
from sim.batch.engine import Diverged, run_batch
from sweep.members import members
from sweep.results import diverged_row, row_of
from sweep.runner import ChunkResult, ChunkTask, member_log_path, run_chunk, run_member
from sweep.spec import SweepSpec

SMALLEST_BATCH = 32  # below this many members a batch (about 2 ms of Python a tick) costs more than running them alone


def run_vector_chunk(spec: SweepSpec, task: ChunkTask) -> ChunkResult:
    """The chunk's members as one batch; a member whose log is asked for is run again alone, and must give the same row.
    A chunk of fewer than SMALLEST_BATCH members runs them alone (the rows are the same; it is only faster)."""
    if task.stop - task.start < SMALLEST_BATCH or ckernel.unavailable_reason() is not None:
        return run_chunk(spec, task)  # the same rows (a Dask worker without the C engine runs the reference code)
    batch = list(members(spec, task.start, task.stop))
    scenarios = [m.scenario(with_text=False) for m in batch]  # the batch logs nothing; a logged member's file is parsed below
    result = ChunkResult(task.start, task.stop)
    for member, outcome in zip(batch, run_batch(scenarios)):
        row = diverged_row(member, outcome.ticks) if isinstance(outcome, Diverged) else row_of(member, outcome)
        path = member_log_path(spec, task, member)
        if path is not None and (task.logs == "all" or not row["passed"]):
            _same_row(member.index, row, run_member(member, member.scenario(), path, task.logs))
        result.rows.append(row)
        result.robot_ticks += row["ticks"]
    return result


def _same_row(index: int, vector: dict[str, Any], single: dict[str, Any]) -> None:
    """NxtwayError unless the vector engine's row is the single run's, value for value (no tolerance)."""
    for name in sorted(set(vector) | set(single)):
        a, b = vector.get(name), single.get(name)
        if not (a == b or (a != a and b != b)):
            raise NxtwayError(f"vector engine: member {index}: {name} is {a!r}, but {b!r} when the member runs alone "
                              "(a bit-identity bug: please report it; --engine process gives the single runs' results)")
