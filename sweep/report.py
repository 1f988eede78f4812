"""DIR/report.png: pass/fail over the two most varied axes, the pass rate along each axis, the distribution of max |pitch|."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sweep.deps import require
from sweep.results import axis_type
from sweep.spec import SweepSpec

MAX_BINS = 20
PSI_BINS = 30
BATCH_ROWS = 65536


def _numeric_axes(spec: SweepSpec) -> list[str]:
    return [a.column for a in spec.axes if axis_type(a) in ("int64", "float64", "bool") and a.kind != "per_member"]


class _Bins:
    """An axis's bins, found in a first pass over the table: its distinct values if few, else MAX_BINS equal bins."""

    def __init__(self) -> None:
        self.distinct: set[float] = set()
        self.lo, self.hi = np.inf, -np.inf

    def see(self, values: np.ndarray) -> None:
        if len(values):
            self.lo, self.hi = min(self.lo, float(values.min())), max(self.hi, float(values.max()))
        if len(self.distinct) <= MAX_BINS:
            self.distinct.update(np.unique(values)[: MAX_BINS + 1].tolist())

    @property
    def spread(self) -> int:
        return len(self.distinct)

    def centres(self) -> np.ndarray:
        if self.spread <= MAX_BINS:
            return np.array(sorted(self.distinct))
        edges = np.linspace(self.lo, self.hi, MAX_BINS + 1)
        return (edges[:-1] + edges[1:]) / 2

    def which(self, values: np.ndarray) -> np.ndarray:
        if self.spread <= MAX_BINS:
            return np.searchsorted(self.centres(), values)
        edges = np.linspace(self.lo, self.hi, MAX_BINS + 1)
        return np.clip(np.digitize(values, edges) - 1, 0, MAX_BINS - 1)


def _batches(parquet_path: Path, columns: list[str]):
    """The table's columns as float arrays, batch by batch (memory: one batch, whatever the number of members).

    Without pre_buffer: pyarrow's default reads the chosen columns of every row group ahead, which grows with the table
    (12 MiB of buffers for 1,000,000 rows against 3 MiB without).
    """
    import pyarrow.parquet

    for batch in pyarrow.parquet.ParquetFile(parquet_path, pre_buffer=False).iter_batches(batch_size=BATCH_ROWS, columns=columns):
        yield {name: batch.column(name).to_numpy(zero_copy_only=False).astype(float) for name in columns}


def _aggregate(parquet_path: Path, axes: list[str]) -> dict[str, Any]:
    """Two passes over the table: the bins, then the counts per bin (passed and all) and the max |pitch| histogram."""
    columns = ["passed", "max_abs_psi_deg", *axes]
    bins = {name: _Bins() for name in axes}
    psi = _Bins()
    for data in _batches(parquet_path, columns):
        for name in axes:
            bins[name].see(data[name])
        psi.see(data["max_abs_psi_deg"])
    ranked = sorted(axes, key=lambda a: -bins[a].spread)
    lo, hi = (psi.lo, psi.hi) if psi.lo <= psi.hi else (0.0, 1.0)
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, PSI_BINS + 1)
    out: dict[str, Any] = {"ranked": ranked, "bins": bins, "psi_edges": edges, "rows": 0,
                           "psi_passed": np.zeros(PSI_BINS), "psi_failed": np.zeros(PSI_BINS),
                           "along": {a: (np.zeros(len(bins[a].centres())), np.zeros(len(bins[a].centres()))) for a in axes}}
    pair = ranked[:2] if len(ranked) >= 2 else None
    if pair:
        shape = (len(bins[pair[1]].centres()), len(bins[pair[0]].centres()))
        out["map"] = (np.zeros(shape), np.zeros(shape))
    for data in _batches(parquet_path, columns):
        passed = data["passed"].astype(bool)
        out["rows"] += len(passed)
        which_psi = np.clip(np.digitize(data["max_abs_psi_deg"], edges) - 1, 0, PSI_BINS - 1)
        out["psi_passed"] += np.bincount(which_psi[passed], minlength=PSI_BINS)
        out["psi_failed"] += np.bincount(which_psi[~passed], minlength=PSI_BINS)
        which = {a: bins[a].which(data[a]) for a in axes}
        for a in axes:
            ok, total = out["along"][a]
            np.add.at(ok, which[a], passed)
            np.add.at(total, which[a], 1)
        if pair:
            ok, total = out["map"]
            np.add.at(ok, (which[pair[1]], which[pair[0]]), passed)
            np.add.at(total, (which[pair[1]], which[pair[0]]), 1)
    return out


def _rate(ok: np.ndarray, total: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, ok / np.maximum(total, 1), np.nan)


def write_report(spec: SweepSpec, parquet_path: Path, png_path: Path, summary: dict[str, Any]) -> Path:
    """Draw the report from the results file, read in batches (only the columns it needs)."""
    require("matplotlib")
    require("pyarrow")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    axes = _numeric_axes(spec)
    agg = _aggregate(parquet_path, axes)
    ranked, bins = agg["ranked"], agg["bins"]
    has_rows = agg["rows"] > 0
    panels = 2 + max(1, len(axes))
    fig = Figure(figsize=(4.6 * panels, 4.2))
    FigureCanvasAgg(fig)
    cells = fig.subplots(1, panels, squeeze=False)[0]
    title = (f"sweep {spec.name}: {summary['passed']} of {summary['completed']} members passed"
             + (f" (incomplete: {summary['completed']} of {summary['members']} run)" if summary["incomplete"] else ""))
    fig.suptitle(title)
    ax = cells[0]
    if len(ranked) >= 2 and has_rows:
        xs, ys = ranked[0], ranked[1]
        xc, yc = bins[xs].centres(), bins[ys].centres()
        rate = _rate(*agg["map"])
        image = ax.imshow(rate, origin="lower", aspect="auto", cmap="RdYlGn", vmin=0.0, vmax=1.0,
                          extent=(-0.5, len(xc) - 0.5, -0.5, len(yc) - 0.5))
        ax.set_xticks(range(len(xc)), [f"{v:.4g}" for v in xc], rotation=60, fontsize=7)
        ax.set_yticks(range(len(yc)), [f"{v:.4g}" for v in yc], fontsize=7)
        ax.set_xlabel(xs)
        ax.set_ylabel(ys)
        ax.set_title("pass rate (green: all pass, red: all fail)")
        fig.colorbar(image, ax=ax, fraction=0.046)
    else:
        ax.text(0.5, 0.5, "a map needs two varied numeric axes", ha="center", va="center")
        ax.set_axis_off()
    for k, ax in enumerate(cells[1:-1]):
        if k >= len(ranked) or not has_rows:
            ax.text(0.5, 0.5, "no varied numeric axis", ha="center", va="center")
            ax.set_axis_off()
            continue
        name = ranked[k]
        centres, rates = bins[name].centres(), _rate(*agg["along"][name])
        ax.plot(centres, rates, "o-")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(name)
        ax.set_ylabel("pass rate")
        ax.set_title(f"pass rate along {name}")
        ax.grid(True, alpha=0.3)
    ax = cells[-1]
    if has_rows:
        edges, ok, bad = agg["psi_edges"], agg["psi_passed"], agg["psi_failed"]
        ax.stairs(ok, edges, fill=True, color="tab:green", label="passed")
        ax.stairs(ok + bad, edges, baseline=ok, fill=True, color="tab:red", label="failed")
        ax.legend(loc="upper right")
    ax.set_xlabel("max |pitch| after release (deg)")
    ax.set_ylabel("members")
    ax.set_title("distribution of max |pitch|")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.2, top=0.86, wspace=0.35)
    fig.savefig(png_path, dpi=90)
    return png_path
