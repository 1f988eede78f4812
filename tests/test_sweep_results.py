"""The results table: a row per member with the run's figures, streamed a row group per chunk; the summary's worst members (issue 13)."""

from __future__ import annotations

import pyarrow.csv
import pyarrow.parquet as pq
import pytest

from sim.sil import run_scenario
from sweep.members import build_member
from sweep.results import METRICS, ResultWriter, columns, read_table, saturation_variables
from sweep.runner import ChunkResult, ChunkTask, run_chunk
from sweep.spec import parse_sweep
from sweep.summary import WORST_COUNT, Tracker

SWEEP = """
name = "rows"
members = 2
seed = 4
[base]
duration_s = 1.6
[[base.disturbances]]
kind = "push"
t_s = 1.4
duration_s = 0.1
force_n = 1.0
[base.criteria]
upright = true
max_abs_psi_deg = 20.0
distance_m = [-1.0, 1.0]
[[vary]]
key = "battery.initial_mv"
values = [6800, 8000]
[[vary]]
key = "disturbances.0.force_n"
uniform = [0.5, 3.0]
"""


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    path = tmp_path_factory.mktemp("rows") / "rows.toml"
    path.write_text(SWEEP)
    return parse_sweep(SWEEP, str(path))


def test_row_holds_what_sil_reports(spec):
    chunk = run_chunk(spec, ChunkTask(1, 3))
    assert [r["member"] for r in chunk.rows] == [1, 2] and chunk.robot_ticks == 2 * 400
    member = build_member(spec, 2)
    alone = run_scenario(member.scenario(), None)
    row = chunk.rows[1]
    assert set(row) == {name for name, _ in columns(spec)}
    assert row["battery.initial_mv"] == 8000 and row["disturbances.0.force_n"] == member.choices["disturbances.0.force_n"]
    assert row["seed"] == 0
    for name, _, get in METRICS:
        assert row[name] == get(alone), name
    assert row["max_abs_psi_deg"] == alone.summary["max_abs_psi_deg"] > 0.0  # released before the end: a real figure
    for c in alone.criteria:
        assert (row[f"criterion.{c['name']}"], row[f"criterion.{c['name']}.passed"]) == (c["value"], c["passed"])
    assert {"criterion.distance_m", "criterion.upright", "criterion.no_overrun"} <= set(row)
    for v in saturation_variables():
        assert row[f"saturations.{v}"] == alone.firmware_saturations.get(v, 0)


def test_writer_streams_rows_as_chunks_finish(spec, tmp_path):
    writer = ResultWriter(tmp_path, spec, row_group_rows=2)
    parts = [run_chunk(spec, ChunkTask(2, 4)), run_chunk(spec, ChunkTask(0, 2))]
    for part in parts:
        writer.write(part.rows)
        assert (tmp_path / "results.csv").read_text().count("\n") == 1 + writer.rows  # the CSV has each chunk at once
    writer.close()
    meta = pq.ParquetFile(tmp_path / "results.parquet").metadata
    assert meta.num_row_groups == 2 and meta.num_rows == 4
    table = read_table(tmp_path / "results.parquet")
    assert table.column("member").to_pylist() == [0, 1, 2, 3]
    assert table.schema.names == [name for name, _ in columns(spec)]
    rows = sorted((r for p in parts for r in p.rows), key=lambda r: r["member"])
    assert table.to_pylist() == rows
    csv = pyarrow.csv.read_csv(tmp_path / "results.csv", convert_options=pyarrow.csv.ConvertOptions(column_types=table.schema))
    assert csv.sort_by("member").equals(table)


def _row(member: int, *, fell: bool, fall: float | None = None, psi: float = 1.0, passed: bool = True) -> dict:
    return {"member": member, "passed": passed, "fell": fell, "fall_time_s": fall, "max_abs_psi_deg": psi,
            "battery.initial_mv": 7000, "disturbances.0.force_n": 1.0}


def test_worst_members_earliest_fall_then_largest_pitch(spec):
    tracker = Tracker(spec)
    rows = [_row(k, fell=False, psi=float(k)) for k in range(20)]
    rows += [_row(20, fell=True, fall=3.0, passed=False), _row(21, fell=True, fall=2.0, passed=False)]
    tracker.add(ChunkResult(0, 11, rows[:11], 100))
    tracker.add(ChunkResult(11, 22, rows[11:], 100))
    worst = [w["member"] for w in tracker.worst()]
    assert worst == [21, 20, 19, 18, 17, 16, 15, 14, 13, 12] and len(worst) == WORST_COUNT
    assert tracker.failing() == [20, 21]
    s = tracker.summary(engine="process", workers=2, out="o", wall_time_s=2.0)
    assert (s["members"], s["completed"], s["passed"], s["failed"], s["robot_ticks"], s["robot_ticks_per_s"]) == (4, 22, 20, 2, 200, 100.0)
    assert s["worst"][0]["varied"] == {"battery.initial_mv": 7000, "disturbances.0.force_n": 1.0}
    assert set(s) >= {"sweep", "members", "completed", "passed", "failed", "pass_rate", "robot_ticks", "wall_time_s",
                      "robot_ticks_per_s", "engine", "workers", "out", "worst", "incomplete"}


def test_a_missing_extra_is_named(monkeypatch, spec, tmp_path):
    import sys

    from core.errors import NxtwayError

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow now fails as if it were not installed
    with pytest.raises(NxtwayError, match=r"sweeps need pyarrow .*pip install 'nxtway\[sweep\]'"):
        ResultWriter(tmp_path, spec)


def test_the_report_reads_a_large_table_in_memory_bounded_by_one_batch(tmp_path):
    """report._batches holds one batch's buffers, not every row group's (pyarrow pre-buffers the whole file by default)."""
    import subprocess
    import sys

    import numpy as np
    import pyarrow as pa

    n = 48 * 16384
    path = tmp_path / "big.parquet"
    pq.write_table(pa.table({"passed": np.ones(n, bool), "max_abs_psi_deg": np.arange(n, dtype=float), "x": np.zeros(n)}), path,
                   row_group_size=16384)
    script = ("import pyarrow as pa; from sweep import report; "
              f"rows = sum(len(b['passed']) for b in report._batches({str(path)!r}, ['passed', 'max_abs_psi_deg', 'x'])); "
              "print(rows, pa.default_memory_pool().max_memory())")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    rows, peak_bytes = map(int, proc.stdout.split())
    one_batch_bytes = 65536 * 3 * 8
    assert rows == n and peak_bytes < 4 * one_batch_bytes, (peak_bytes, one_batch_bytes)
