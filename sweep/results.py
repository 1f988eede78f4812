"""The results table: its columns (defined here once), one row per member, streamed to Parquet and CSV as chunks finish."""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sim.scenario import Criteria
from sweep.deps import require
from sweep.spec import Axis, SweepSpec

if TYPE_CHECKING:
    from sim.result import RunResult
    from sweep.members import Member

# (column, type, value from a run): the figures `nxtway sil --json` reports for a run, unrounded
METRICS: list[tuple[str, str, Callable[[RunResult], Any]]] = [
    ("passed", "bool", lambda r: r.passed),
    ("ticks", "int64", lambda r: r.ticks),
    ("max_abs_psi_deg", "float64", lambda r: r.summary["max_abs_psi_deg"]),
    ("fell", "bool", lambda r: r.summary["fell"]),
    ("fall_time_s", "float64", lambda r: r.summary["fall_time_s"]),
    ("distance_m", "float64", lambda r: r.summary["distance_m"]),
    ("heading_deg", "float64", lambda r: r.summary["heading_deg"]),
    ("upright_time_s", "float64", lambda r: r.summary["upright_time_s"]),
    ("final_speed_m_s", "float64", lambda r: r.summary["final_speed_m_s"]),
    ("pwm_saturation_pct", "float64", lambda r: r.summary["pwm_saturation_pct"]),
    ("overruns", "int64", lambda r: r.summary["overruns"]),
    ("final_mode", "string", lambda r: r.summary["final_mode"]),
    ("calibration_converged", "bool", lambda r: bool(r.calibration.get("converged"))),
    ("diverged", "bool", lambda r: False),
]

# the type of each criterion's value as sim.criteria.evaluate reports it
CRITERION_VALUE_TYPES = {
    "upright": "bool", "max_abs_psi_deg": "float64", "distance_m": "float64", "heading_deg": "float64",
    "final_speed_m_s": "float64", "calibration_converged": "bool", "no_overrun": "int64",
    "max_pwm_saturation_pct": "float64", "ends_balancing": "string",
}


@functools.cache
def saturation_variables() -> tuple[str, ...]:
    """The firmware variables whose saturations the range report counts (a column each)."""
    from firmware_py.config import FirmwareConfig
    from firmware_py.firmware import Firmware

    return tuple(Firmware(FirmwareConfig()).range_report())


def axis_type(axis: Axis) -> str:
    """The column type of an axis's choices: numbers as numbers, anything else as its JSON text."""
    if axis.kind == "per_member" or (axis.kind in ("uniform", "normal") and axis.integer and not axis.scale):
        return "int64"
    if axis.kind != "values" or axis.scale:
        return "float64"
    values = axis.values
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return "int64"
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return "float64"
    return "string"


def criterion_names(spec: SweepSpec) -> list[str]:
    """The criteria every member is judged on (those its scenario sets), in evaluation order."""
    scenario = _first_scenario(spec)
    return [f.name for f in dataclasses.fields(Criteria) if getattr(scenario.criteria, f.name) is not None]


def _first_scenario(spec: SweepSpec):
    from sweep.members import build_member

    return build_member(spec, 0).scenario()


def columns(spec: SweepSpec) -> list[tuple[str, str]]:
    """Every column of the sweep's table and its type, in order."""
    cols: list[tuple[str, str]] = [("member", "int64")]
    cols += [(a.column, axis_type(a)) for a in spec.axes]
    if "seed" not in {a.column for a in spec.axes}:
        cols.append(("seed", "int64"))
    cols += [(name, kind) for name, kind, _ in METRICS]
    for name in criterion_names(spec):
        cols += [(f"criterion.{name}", CRITERION_VALUE_TYPES[name]), (f"criterion.{name}.passed", "bool")]
    cols += [(f"saturations.{v}", "int64") for v in saturation_variables()]
    return cols


def schema(spec: SweepSpec):
    """The Arrow schema of the sweep's table."""
    pa = require("pyarrow")
    types = {"bool": pa.bool_(), "int64": pa.int64(), "float64": pa.float64(), "string": pa.string()}
    return pa.schema([(name, types[kind]) for name, kind in columns(spec)])


def _cell(value: Any, kind: str) -> Any:
    if kind == "string" and not isinstance(value, str):
        return json.dumps(value)
    if kind == "float64" and value is not None and not isinstance(value, bool):
        return float(value)
    return value


def _member_columns(member: Member) -> dict[str, Any]:
    row: dict[str, Any] = {"member": member.index}
    row.update(member.choices)
    row.setdefault("seed", member.seed)
    return row


def row_of(member: Member, run: RunResult) -> dict[str, Any]:
    """One member's row: its number, choices, seed, the run's figures, each criterion and saturation count."""
    row = _member_columns(member)
    for name, _, get in METRICS:
        row[name] = get(run)
    for c in run.criteria:
        row[f"criterion.{c['name']}"] = c["value"]
        row[f"criterion.{c['name']}.passed"] = c["passed"]
    for v in saturation_variables():
        row[f"saturations.{v}"] = run.firmware_saturations.get(v, 0)
    return row


def diverged_row(member: Member, ticks: int) -> dict[str, Any]:
    """The row of a member whose plant diverged in its tick `ticks` (`nxtway sil` exits 3 there): failed, no figures."""
    row = _member_columns(member)
    row.update(passed=False, ticks=ticks, diverged=True)
    return row


ROW_GROUP_ROWS = 16384  # rows per Parquet row group: few groups (the footer keeps metadata per group) and a few MB buffered


class ResultWriter:
    """DIR/results.csv appended as each chunk finishes, DIR/results.parquet a row group per ROW_GROUP_ROWS rows; each row written once."""

    def __init__(self, out_dir: Path, spec: SweepSpec, row_group_rows: int = ROW_GROUP_ROWS):
        pa = require("pyarrow")
        import pyarrow.csv
        import pyarrow.parquet

        self._pa = pa
        self._columns = columns(spec)
        self.schema = schema(spec)
        self.parquet_path = out_dir / "results.parquet"
        self.csv_path = out_dir / "results.csv"
        self._parquet = pyarrow.parquet.ParquetWriter(self.parquet_path, self.schema)
        self._csv = pyarrow.csv.CSVWriter(self.csv_path, self.schema)
        self.rows = 0
        self._row_group_rows = row_group_rows
        self._pending: list = []
        self._pending_rows = 0

    def write(self, rows: list[dict[str, Any]]) -> None:
        """Append one chunk's rows."""
        if not rows:
            return
        data = {name: [_cell(r.get(name), kind) for r in rows] for name, kind in self._columns}
        table = self._pa.Table.from_pydict(data, schema=self.schema)
        self._csv.write_table(table)
        self._pending.append(table)
        self._pending_rows += table.num_rows
        self.rows += table.num_rows
        if self._pending_rows >= self._row_group_rows:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            self._parquet.write_table(self._pa.concat_tables(self._pending), row_group_size=max(self._pending_rows, 1))
            self._pending, self._pending_rows = [], 0

    def close(self) -> None:
        """Finish both files (a readable table of the rows written so far)."""
        self._flush()
        self._parquet.close()
        self._csv.close()


def read_table(path: str | Path, columns: list[str] | None = None):
    """A results.parquet as an Arrow table sorted by member."""
    require("pyarrow")
    import pyarrow.parquet

    table = pyarrow.parquet.read_table(path, columns=columns)
    return table.sort_by("member") if "member" in table.column_names else table
