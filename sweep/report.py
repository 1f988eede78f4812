"""DIR/report.png: what the sweep found, in panels of a fixed width that wrap (three to a row), whatever the number of keys.

1. the members over the two keys that matter most (the summary's sensitivity ranking): for two grid keys a map of the
   pass rate (a cell per grid point, k/n written in it while the grid is small; grey: no member there), else a
   scatter coloured by verdict (one key: that key against max |pitch|); members never released (the operator never let
   go: no pitch at all) and diverged plants are marked as such, never drawn as 0 deg;
2. the sensitivity: each key's rank correlation with the verdict and with max |pitch|, with 95 % intervals;
3. failures by criterion, a bar each (a member may fail several), and the members never released;
4. the distribution of max |pitch| of the members that were released (passed and failed stacked);
5. the pass rate along each varied key, most important first, with Wilson 95 % intervals: one point per value for a
   key with few values (a grid), else bins of at least MIN_BIN_MEMBERS members each (quantiles of the key), and the
   overall pass rate with its interval.

The table is read in batches (memory: one batch and the bounded sample, whatever the number of members), twice: the
values and the sample, then the counts per bin.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from sweep import stats
from sweep.deps import require
from sweep.spec import SweepSpec
from sweep.summary import SAMPLE_MAX, numeric_axes

MAX_DISTINCT = 20  # a key with at most this many values gets a point per value, else bins
MAX_BINS = 12
MIN_BIN_MEMBERS = 25
PSI_BINS = 30
BATCH_ROWS = 65536
SCATTER_MAX = 4000  # points drawn in the scatter at most
COLUMNS = 3
PANEL_W, PANEL_H = 4.6, 3.7  # inches; the figure is COLUMNS panels wide whatever the sweep
MAP_LABELS_MAX = 120  # write k/n in each cell while the map has at most this many cells
PASSED, FAILED, HELD, DIVERGED = "#1a9850", "#d73027", "#7f7f7f", "#000000"


def _batches(parquet_path: Path, columns: list[str]):
    """The table's columns as float arrays, batch by batch (memory: one batch, whatever the number of members).

    Without pre_buffer: pyarrow's default reads the chosen columns of every row group ahead, which grows with the table
    (12 MiB of buffers for 1,000,000 rows against 3 MiB without). Nulls are NaN.
    """
    import pyarrow.parquet

    for batch in pyarrow.parquet.ParquetFile(parquet_path, pre_buffer=False).iter_batches(batch_size=BATCH_ROWS, columns=columns):
        yield {name: batch.column(name).to_numpy(zero_copy_only=False).astype(float) for name in columns}


class _Key:
    """A key's values as seen in the first pass: its distinct values while few, its range, and its sampled values."""

    def __init__(self) -> None:
        self.distinct: set[float] = set()
        self.lo, self.hi = math.inf, -math.inf
        self.sampled: list[np.ndarray] = []
        self.edges: np.ndarray | None = None  # inner bin edges, once binned

    def see(self, values: np.ndarray, chosen: np.ndarray) -> None:
        finite = np.isfinite(values)
        self.sampled.append(values[finite & chosen])
        values = values[finite]
        if len(values):
            self.lo, self.hi = min(self.lo, float(values.min())), max(self.hi, float(values.max()))
        if len(self.distinct) <= MAX_DISTINCT:
            self.distinct.update(np.unique(values)[: MAX_DISTINCT + 1].tolist())

    @property
    def few(self) -> bool:
        return len(self.distinct) <= MAX_DISTINCT

    def make_bins(self, rows: int) -> int:
        """Fix the bins (a value each, or quantile bins of at least MIN_BIN_MEMBERS); their number."""
        if self.few:
            self.values = np.array(sorted(self.distinct))
            return len(self.values)
        sample = np.concatenate(self.sampled) if self.sampled else np.zeros(0)
        count = max(1, min(MAX_BINS, rows // MIN_BIN_MEMBERS))
        edges = np.unique(np.quantile(sample, np.linspace(0.0, 1.0, count + 1))) if len(sample) else np.array([self.lo, self.hi])
        self.edges = edges[1:-1]
        return len(self.edges) + 1

    def which(self, values: np.ndarray) -> np.ndarray:
        if self.edges is None:
            return np.clip(np.searchsorted(self.values, values), 0, len(self.values) - 1)
        return np.searchsorted(self.edges, values, side="right")


def _aggregate(parquet_path: Path, axes: list[str], stride: int) -> dict[str, Any]:
    """Two passes over the table: the keys' values and the sample, then the counts per bin and the max |pitch| histogram."""
    columns = ["member", "passed", "max_abs_psi_deg", "fell", "diverged", "upright_time_s", *axes]
    keys = {name: _Key() for name in axes}
    psi_lo, psi_hi, rows = math.inf, -math.inf, 0
    sample: list[np.ndarray] = []
    for data in _batches(parquet_path, columns):
        rows += len(data["member"])
        released = _released(data)
        psi = data["max_abs_psi_deg"][released & np.isfinite(data["max_abs_psi_deg"])]
        if len(psi):
            psi_lo, psi_hi = min(psi_lo, float(psi.min())), max(psi_hi, float(psi.max()))
        chosen = stats.sample_members(data["member"], stride)
        for name in axes:
            keys[name].see(data[name], chosen)
        kind = np.where(data["diverged"] > 0, 3, np.where(~released, 2, np.where(data["passed"] > 0, 0, 1)))
        sample.append(np.column_stack([data["member"], kind, np.where(released, data["max_abs_psi_deg"], np.nan),
                                       *(data[a] for a in axes)])[chosen])
    sizes = {name: keys[name].make_bins(rows) for name in axes}
    if psi_lo > psi_hi:
        psi_lo, psi_hi = 0.0, 1.0
    edges = np.linspace(psi_lo, psi_hi if psi_hi > psi_lo else psi_lo + 1.0, PSI_BINS + 1)
    out: dict[str, Any] = {"keys": keys, "rows": rows, "psi_edges": edges, "psi_passed": np.zeros(PSI_BINS), "psi_failed": np.zeros(PSI_BINS),
                           "along": {a: {"ok": np.zeros(sizes[a]), "n": np.zeros(sizes[a]), "sum": np.zeros(sizes[a]),
                                         "lo": np.full(sizes[a], np.inf), "hi": np.full(sizes[a], -np.inf),
                                         "psi_sum": np.zeros(sizes[a]), "psi_n": np.zeros(sizes[a])} for a in axes},
                           "pairs": {}}
    table = np.concatenate(sample) if sample else np.zeros((0, 3 + len(axes)))
    table = table[np.argsort(table[:, 0], kind="stable")] if len(table) else table
    out["sample"] = {"kind": table[:, 1].astype(int), "psi": table[:, 2], **{a: table[:, 3 + i] for i, a in enumerate(axes)}}
    few = [a for a in axes if keys[a].few]
    for i, x in enumerate(few):
        for y in few[i + 1:]:
            out["pairs"][(x, y)] = (np.zeros((sizes[y], sizes[x])), np.zeros((sizes[y], sizes[x])))
    for data in _batches(parquet_path, columns):
        passed, released = data["passed"] > 0, _released(data)
        which_psi = np.clip(np.digitize(data["max_abs_psi_deg"], edges) - 1, 0, PSI_BINS - 1)
        out["psi_passed"] += np.bincount(which_psi[released & passed], minlength=PSI_BINS)
        out["psi_failed"] += np.bincount(which_psi[released & ~passed], minlength=PSI_BINS)
        which = {a: keys[a].which(data[a]) for a in axes}
        for a in axes:
            along = out["along"][a]
            np.add.at(along["ok"], which[a], passed)
            np.add.at(along["n"], which[a], 1)
            np.add.at(along["sum"], which[a], data[a])
            np.minimum.at(along["lo"], which[a], data[a])
            np.maximum.at(along["hi"], which[a], data[a])
            np.add.at(along["psi_sum"], which[a][released], data["max_abs_psi_deg"][released])
            np.add.at(along["psi_n"], which[a][released], 1)
        for (x, y), (ok, total) in out["pairs"].items():
            np.add.at(ok, (which[y], which[x]), passed)
            np.add.at(total, (which[y], which[x]), 1)
    return out


def _released(data: dict[str, np.ndarray]) -> np.ndarray:
    """Members that were let go and whose plant did not diverge: those whose max |pitch| is a figure (summary.never_released)."""
    diverged = data["diverged"] > 0
    return ~diverged & ((data["fell"] > 0) | (np.nan_to_num(data["upright_time_s"]) > 0))


def _rate(ok: np.ndarray, total: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, ok / np.maximum(total, 1), np.nan)


def _pct(v: float) -> str:
    return f"{100 * v:.0f} %" if v is not None and math.isfinite(v) else "-"


def _title(spec: SweepSpec, summary: dict[str, Any]) -> str:
    title = f"sweep {spec.name}: {summary['passed']} of {summary['completed']} members passed"
    if summary.get("pass_rate_ci") and summary["completed"]:
        lo, hi = summary["pass_rate_ci"]
        title += f" ({_pct(summary['pass_rate'])}, 95 %: {_pct(lo)} to {_pct(hi)})"
    if summary["incomplete"]:
        title += f"; incomplete: {summary['completed']} of {summary['members']} run"
    return title


def _set_title(ax, text: str) -> None:
    """A panel's title, wrapped to the panel's width."""
    ax.set_title("\n".join(textwrap.wrap(text, 58)), fontsize=9)


def _axis_kinds(spec: SweepSpec) -> dict[str, str]:
    return {a.column: a.kind for a in spec.axes}


def _draw_map(ax, fig, x: str, y: str, agg: dict[str, Any]) -> None:
    keys = agg["keys"]
    ok, total = agg["pairs"][(x, y)]
    xc, yc = keys[x].values, keys[y].values
    rate = np.ma.masked_invalid(_rate(ok, total))
    import matplotlib

    cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad="#cccccc")
    image = ax.imshow(rate, origin="lower", aspect="auto", cmap=cmap, vmin=0.0, vmax=1.0,
                      extent=(-0.5, len(xc) - 0.5, -0.5, len(yc) - 0.5), interpolation="nearest")
    _category_ticks(ax.set_xticks, xc, rotate=len(xc) > 6)
    _category_ticks(ax.set_yticks, yc)
    if ok.size <= MAP_LABELS_MAX:
        for (j, i), n in np.ndenumerate(total):
            if n:
                r = ok[j, i] / n
                ax.text(i, j, f"{int(ok[j, i])}/{int(n)}", ha="center", va="center", fontsize=7 if ok.size > 36 else 8,
                        color="white" if r < 0.2 or r > 0.8 else "black")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    empty = " (grey: no member)" if (total == 0).any() else ""
    _set_title(ax, f"pass rate, passed/members per cell{empty}")
    bar = fig.colorbar(image, ax=ax, fraction=0.05, pad=0.02)
    bar.set_label("pass rate", fontsize=8)


def _category_ticks(setter, values: np.ndarray, rotate: bool = False) -> None:
    labels = [f"{v:.4g}" for v in values]
    if rotate:
        setter(range(len(values)), labels, rotation=45, ha="right", fontsize=8)
    else:
        setter(range(len(values)), labels, fontsize=8)


def _jitter(values: np.ndarray, few: bool) -> np.ndarray:
    """Grid values spread a little (seeded: the same picture every time) so that members on one value do not hide each other."""
    if not few or len(values) == 0:
        return values
    distinct = np.unique(values[np.isfinite(values)])
    step = float(np.min(np.diff(distinct))) if len(distinct) > 1 else max(abs(float(distinct[0])) * 0.1, 0.1) if len(distinct) else 1.0
    rng = np.random.default_rng(0)
    return values + rng.uniform(-0.18, 0.18, len(values)) * step


def _draw_scatter(ax, x: str, y: str | None, agg: dict[str, Any]) -> None:
    s = agg["sample"]
    keep = np.arange(len(s["kind"]))
    if len(keep) > SCATTER_MAX:
        keep = keep[:: math.ceil(len(keep) / SCATTER_MAX)]
    kind = s["kind"][keep]
    xs = _jitter(s[x][keep], agg["keys"][x].few)
    if y is not None:
        ys = _jitter(s[y][keep], agg["keys"][y].few)
        ylabel = y
    else:
        ys = s["psi"][keep]
        ylabel = "max |pitch| after release (deg)"
    size = 14 if len(keep) > 1000 else 22
    groups = [(0, PASSED, "o", "passed", size, 0.6), (1, FAILED, "x", "failed", size * 2, 0.9)]
    for code, colour, marker, label, area, alpha in groups:
        m = kind == code
        if m.any():
            ax.scatter(xs[m], ys[m], s=area, c=colour, marker=marker, linewidths=1.5, alpha=alpha, label=f"{label} ({int(m.sum())})",
                       zorder=2 + code)
    floor = 0.0 if y is None else None
    for code, colour, marker, label in ((2, HELD, "s", "never released"), (3, DIVERGED, "+", "plant diverged")):
        m = kind == code
        if m.any():
            yy = ys[m] if floor is None else np.full(int(m.sum()), floor)
            ax.scatter(xs[m], yy, s=size + 6, facecolors="none" if marker == "s" else colour, edgecolors=colour, marker=marker,
                       label=f"{label} ({int(m.sum())})" + (": no pitch, drawn at 0" if floor is not None else ""))
    ax.set_xlabel(x)
    ax.set_ylabel(ylabel)
    sampled = f", {len(keep)} of {agg['rows']} members drawn" if len(keep) < agg["rows"] else ""
    _set_title(ax, f"members by verdict{sampled}")
    ax.legend(fontsize=7, loc="best", framealpha=0.8)
    ax.grid(True, alpha=0.3)


def _draw_sensitivity(ax, sens: dict[str, Any]) -> None:
    entries = sens["keys"]
    ys = np.arange(len(entries))[::-1]
    for offset, what, colour, marker, label in ((0.15, "verdict", "tab:purple", "o", "with the verdict (passed)"),
                                                 (-0.15, "max_abs_psi_deg", "tab:blue", "s", "with max |pitch|")):
        drawn = False
        for y, e in zip(ys, entries):
            r = e[what]
            if r is None:
                ax.text(0.0, y + offset, "n/a", fontsize=6, color=colour, ha="center", va="center")
                continue
            lo, hi = r["ci"]
            ax.errorbar(r["rho"], y + offset, xerr=[[r["rho"] - lo], [hi - r["rho"]]], fmt=marker, color=colour, ms=4, capsize=2,
                        label=None if drawn else label)
            drawn = True
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-0.6, len(entries) - 0.4)
    ax.set_yticks(ys, [e["key"] for e in entries], fontsize=7)
    fit = sens.get("logistic")
    ax.set_xlabel("Spearman rank correlation, 95 %" + ("; the verdict is separable by the keys" if fit and fit.get("separated") else ""),
                  fontsize=8)
    note = f", {sens['members']} sampled members" if sens.get("sampled") else ""
    _set_title(ax, f"which key matters, most first{note}")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, framealpha=0.8)
    ax.grid(True, axis="x", alpha=0.3)


def _draw_failures(ax, summary: dict[str, Any]) -> None:
    counts = dict(summary.get("failures_by_criterion") or {})
    names = list(counts)
    values = [counts[n] for n in names]
    names.append("(never released)")
    values.append(summary.get("never_released", 0))
    ys = np.arange(len(names))[::-1]
    colours = [FAILED if v else "#bbbbbb" for v in values[:-1]] + [HELD]
    ax.barh(ys, values, color=colours)
    for y, v in zip(ys, values):
        ax.text(v, y, f" {v}", va="center", fontsize=7)
    ax.set_yticks(ys, names, fontsize=7)
    ax.set_xlim(0, max(1, *values) * 1.15)
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("members")
    _set_title(ax, f"failures by criterion ({summary['failed']} of {summary['completed']} failed; a member may fail several)")
    ax.grid(True, axis="x", alpha=0.3)


def _draw_psi(ax, agg: dict[str, Any], summary: dict[str, Any]) -> None:
    edges, ok, bad = agg["psi_edges"], agg["psi_passed"], agg["psi_failed"]
    ax.stairs(ok, edges, fill=True, color=PASSED, label="passed")
    ax.stairs(ok + bad, edges, baseline=ok, fill=True, color=FAILED, label="failed")
    ax.set_xlabel("max |pitch| after release (deg)")
    ax.set_ylabel("members")
    from matplotlib.ticker import MaxNLocator

    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    held, diverged = summary.get("never_released", 0), (summary.get("failures_by_criterion") or {}).get("diverged", 0)
    notes = ([f"{held} never released"] if held else []) + ([f"{diverged} diverged"] if diverged else [])
    _set_title(ax, "max |pitch|" + (f" (not shown: {', '.join(notes)})" if notes else ""))
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, alpha=0.3)


def _draw_along(ax, name: str, agg: dict[str, Any], summary: dict[str, Any], legend: bool) -> None:
    key, along = agg["keys"][name], agg["along"][name]
    n, ok = along["n"], along["ok"]
    has = n > 0
    rate = _rate(ok, n)
    lo, hi = stats.wilson(ok, n)
    if key.edges is None:
        xs = key.values
        xerr = None
        what = "a point per value"
    else:
        with np.errstate(invalid="ignore"):
            xs = along["sum"] / np.maximum(n, 1)
        xerr = np.vstack([xs - along["lo"], along["hi"] - xs])[:, has]
        what = f"{int(has.sum())} bins of {int(n[has].min()) if has.any() else 0}+ members"
    if summary.get("pass_rate_ci") and summary["completed"]:
        plo, phi = summary["pass_rate_ci"]
        ax.axhspan(plo, phi, color="0.85", zorder=0)
        ax.axhline(summary["pass_rate"], color="0.5", lw=0.8, ls="--", zorder=0, label="overall (95 %)")
    ax.errorbar(xs[has], rate[has], yerr=np.vstack([rate - lo, hi - rate])[:, has], xerr=xerr, fmt="o-", ms=4, capsize=2,
                color="tab:blue", label="pass rate (95 %)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(name)
    ax.set_ylabel("pass rate")
    _set_title(ax, f"pass rate along {name} ({what})")
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    psi_n = along["psi_n"]
    if (psi_n > 0).any():  # the mean max |pitch| of the released members, on its own axis: it moves where the verdict does not
        twin = ax.twinx()
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(psi_n > 0, along["psi_sum"] / np.maximum(psi_n, 1), np.nan)
        line = twin.plot(xs[has], mean[has], "s--", ms=3, lw=1.0, color="tab:orange", label="mean max |pitch| (right)")
        twin.set_ylabel("mean max |pitch| of released (deg)", fontsize=8, color="tab:orange")
        twin.tick_params(axis="y", labelsize=7, colors="tab:orange")
        twin.set_ylim(bottom=0.0)
        handles, labels = handles + line, labels + ["mean max |pitch| (right)"]
    if key.edges is None and len(xs) <= 8:  # a few values (a grid): ticks at the values themselves
        ax.set_xticks(xs, [f"{v:.4g}" for v in xs])
    if legend:
        ax.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, framealpha=0.8)


def write_report(spec: SweepSpec, parquet_path: Path, png_path: Path, summary: dict[str, Any]) -> Path:
    """Draw the report from the results file, read in batches (only the columns it needs)."""
    require("matplotlib")
    require("pyarrow")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    axes = numeric_axes(spec)
    sens = summary.get("sensitivity") or {}
    ranked = [k for k in sens.get("ranked", []) if k in axes] + [k for k in axes if k not in sens.get("ranked", [])]
    agg = _aggregate(parquet_path, ranked, max(1, math.ceil(spec.members / SAMPLE_MAX)))
    has_rows = agg["rows"] > 0
    kinds = _axis_kinds(spec)
    panels: list[tuple[str, Any]] = []
    if has_rows and ranked:
        panels.append(("overview", None))
    if has_rows and ranked and sens.get("keys"):
        panels.append(("sensitivity", None))
    if has_rows:
        panels += [("failures", None), ("psi", None)]
        panels += [("along", name) for name in ranked]
    count = max(1, len(panels))
    rows = math.ceil(count / COLUMNS)
    fig = Figure(figsize=(PANEL_W * COLUMNS, PANEL_H * rows + 0.5), layout="constrained")
    FigureCanvasAgg(fig)
    cells = fig.subplots(rows, COLUMNS, squeeze=False).ravel()
    fig.suptitle(_title(spec, summary), fontsize=11)
    for ax, (what, name) in zip(cells, panels):
        if what == "overview":
            x = ranked[0]
            y = ranked[1] if len(ranked) > 1 else None
            if y is not None and (x, y) not in agg["pairs"] and (y, x) in agg["pairs"]:
                x, y = y, x
            grids = y is not None and kinds.get(x) == "values" and kinds.get(y) == "values" and (x, y) in agg["pairs"]
            if grids:
                _draw_map(ax, fig, x, y, agg)
            else:
                _draw_scatter(ax, ranked[0], ranked[1] if len(ranked) > 1 else None, agg)
        elif what == "sensitivity":
            _draw_sensitivity(ax, sens)
        elif what == "failures":
            _draw_failures(ax, summary)
        elif what == "psi":
            _draw_psi(ax, agg, summary)
        else:
            _draw_along(ax, name, agg, summary, legend=name == ranked[0])  # one legend serves every such panel
            if agg["keys"][name].edges is not None:
                ax.xaxis.set_major_locator(MaxNLocator(6))
        if what == "psi" or (what == "overview" and not grids):
            ax.xaxis.set_major_locator(MaxNLocator(6))
    for ax in cells[len(panels):]:
        ax.set_axis_off()
    if not panels:
        cells[0].text(0.5, 0.5, "no member ran", ha="center", va="center")
    fig.savefig(png_path, dpi=100)
    return png_path
