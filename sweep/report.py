"""DIR/report.png: pass/fail over the two most varied axes, the pass rate along each axis, the distribution of max |pitch|."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sweep.deps import require
from sweep.results import axis_type, read_table
from sweep.spec import SweepSpec

MAX_BINS = 20


def _numeric_axes(spec: SweepSpec) -> list[str]:
    return [a.column for a in spec.axes if axis_type(a) in ("int64", "float64", "bool") and a.kind != "per_member"]


def _spread(values: np.ndarray) -> int:
    return len(np.unique(values))


def _binned(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each value's bin and the bins' centres: the distinct values if few, else MAX_BINS equal bins."""
    distinct = np.unique(values)
    if len(distinct) <= MAX_BINS:
        return np.searchsorted(distinct, values), distinct
    edges = np.linspace(values.min(), values.max(), MAX_BINS + 1)
    which = np.clip(np.digitize(values, edges) - 1, 0, MAX_BINS - 1)
    return which, (edges[:-1] + edges[1:]) / 2


def write_report(spec: SweepSpec, parquet_path: Path, png_path: Path, summary: dict[str, Any]) -> Path:
    """Draw the report from the results file (only the columns it needs are read)."""
    require("matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    axes = _numeric_axes(spec)
    table = read_table(parquet_path, columns=["member", "passed", "max_abs_psi_deg", *axes])
    data = {name: table.column(name).to_numpy(zero_copy_only=False).astype(float) for name in axes}
    passed = table.column("passed").to_numpy(zero_copy_only=False).astype(bool)
    psi = table.column("max_abs_psi_deg").to_numpy(zero_copy_only=False).astype(float)
    ranked = sorted(axes, key=lambda a: -_spread(data[a]))
    panels = 2 + max(1, len(axes))
    fig = Figure(figsize=(4.6 * panels, 4.2))
    FigureCanvasAgg(fig)
    cells = fig.subplots(1, panels, squeeze=False)[0]
    title = (f"sweep {spec.name}: {summary['passed']} of {summary['completed']} members passed"
             + (f" (incomplete: {summary['completed']} of {summary['members']} run)" if summary["incomplete"] else ""))
    fig.suptitle(title)
    ax = cells[0]
    if len(ranked) >= 2 and len(passed):
        xs, ys = ranked[0], ranked[1]
        xi, xc = _binned(data[xs])
        yi, yc = _binned(data[ys])
        rate = np.full((len(yc), len(xc)), np.nan)
        for j in range(len(yc)):
            for i in range(len(xc)):
                sel = (xi == i) & (yi == j)
                if sel.any():
                    rate[j, i] = passed[sel].mean()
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
        if k >= len(ranked) or not len(passed):
            ax.text(0.5, 0.5, "no varied numeric axis", ha="center", va="center")
            ax.set_axis_off()
            continue
        name = ranked[k]
        which, centres = _binned(data[name])
        rates = [passed[which == i].mean() if (which == i).any() else np.nan for i in range(len(centres))]
        ax.plot(centres, rates, "o-")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(name)
        ax.set_ylabel("pass rate")
        ax.set_title(f"pass rate along {name}")
        ax.grid(True, alpha=0.3)
    ax = cells[-1]
    if len(psi):
        ax.hist([psi[passed], psi[~passed]], bins=30, stacked=True, label=["passed", "failed"], color=["tab:green", "tab:red"])
        ax.legend(loc="upper right")
    ax.set_xlabel("max |pitch| after release (deg)")
    ax.set_ylabel("members")
    ax.set_title("distribution of max |pitch|")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.2, top=0.86, wspace=0.35)
    fig.savefig(png_path, dpi=90)
    return png_path
