"""`nxtway plot`: one figure of a run: pitch, wheel angle and speed, PWM, battery, gyro offset, modes.

Read in one streaming pass; each series is kept as a min/max envelope over
at most MAX_BINS bins, so memory stays flat however long the log is and
short spikes (a saturated PWM, a push) still show. A HIL bridge's log has no
truth of its own: `--truth DEVICE.mcap` takes it from the device emulator's
log of the same session, each firmware tick matched to the plant's state
when the sample it read was taken (by the sample's device time stamp), in a
second stream read alongside.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import orjson

from core.errors import NxtwayError, refuse_output_over_input
from core.records import Mode, StatusFlag
from logs.reader import LogReader
from logs.schemas import DEVICE_SENSOR_TOPIC, INPUT_TOPIC, MODE_TOPIC, OUTPUT_TOPIC, TRUTH_TOPIC

MAX_BINS = 4000
FIGURE_FORMATS = ("png", "svg", "pdf", "jpg", "jpeg")  # the -o extensions; a name without one gets .png
_DEG = 180.0 / math.pi
_STALE = int(StatusFlag.LINK_STALE)
_MODE_COLORS = {Mode.CALIBRATING: "#d9d9d9", Mode.FALLEN: "#f4b6b6", Mode.STOPPED: "#b6cdf4"}


class Envelope:
    """A time series reduced to min/max per bin; the bin width doubles whenever the bins run out."""

    def __init__(self, max_bins: int = MAX_BINS) -> None:
        self.max_bins = max_bins
        self.width = 1
        self.t: list[float] = []
        self.lo: list[float] = []
        self.hi: list[float] = []
        self._n_in_bin = 0

    def add(self, t: float, v: float) -> None:
        """Add one sample (samples come in time order)."""
        if self._n_in_bin and self._n_in_bin < self.width:
            if v < self.lo[-1]:
                self.lo[-1] = v
            elif v > self.hi[-1]:
                self.hi[-1] = v
            self._n_in_bin += 1
            return
        if len(self.t) >= self.max_bins:
            self._halve()
        self.t.append(t)
        self.lo.append(v)
        self.hi.append(v)
        self._n_in_bin = 1

    def _halve(self) -> None:
        self.t = self.t[::2]
        self.lo = [min(pair) for pair in zip(self.lo[::2], self.lo[1::2] + self.lo[-1:])]
        self.hi = [max(pair) for pair in zip(self.hi[::2], self.hi[1::2] + self.hi[-1:])]
        self.width *= 2
        self._n_in_bin = self.width  # the merged last bin is full: start a new one

    def xy(self) -> tuple[list[float], list[float]]:
        """Points tracing the envelope (min and max of each bin in turn), for one line plot."""
        if self.width == 1:
            return self.t, self.lo
        xs, ys = [], []
        for t, lo, hi in zip(self.t, self.lo, self.hi):
            xs += (t, t)
            ys += (lo, hi)
        return xs, ys

    def __bool__(self) -> bool:
        return bool(self.t)


class _Unwrap32:
    """Unwraps a 32-bit microsecond time stamp that goes on counting past 2**32 (71 minutes)."""

    def __init__(self) -> None:
        self._last = 0
        self._offset = 0

    def __call__(self, stamp_us: int) -> int:
        """The stamp as a count that keeps growing."""
        if stamp_us < self._last - (1 << 31):
            self._offset += 1 << 32
        self._last = stamp_us
        return stamp_us + self._offset


def device_truth(reader: LogReader) -> Iterator[tuple[int, dict]]:
    """(device time of each sample a device emulator sent [us, unwrapped], the plant's truth when it was taken), in order."""
    unwrap = _Unwrap32()
    truth: dict | None = None
    for topic, _log_time, _seq, payload in reader.raw_messages((TRUTH_TOPIC, DEVICE_SENSOR_TOPIC)):
        try:
            d = orjson.loads(payload)
            if topic == TRUTH_TOPIC:
                truth = d
            elif truth is not None and truth["tick"] == d["tick"]:
                yield unwrap(d["device_time_us"]), truth
        except (orjson.JSONDecodeError, KeyError, TypeError):
            continue


def _add_truth(series: dict[str, Envelope], t: float, d: dict) -> None:
    series["psi_true"].add(t, d["psi_rad"] * _DEG)
    series["theta_true"].add(t, d["theta_rad"] * _DEG)
    series["theta_dot_true"].add(t, d["theta_dot_rad_s"] * _DEG)
    series["battery_true"].add(t, d["battery_v"])
    series["offset_true"].add(t, d["gyro_offset_counts"])


def collect(reader: LogReader, truth: Iterator[tuple[int, dict]] | None = None) -> dict[str, Any]:
    """Read the series the figure needs from a log, in one pass; the truth from `truth` (device_truth) if given, else the log's own."""
    series = {name: Envelope() for name in (
        "psi_est", "psi_true", "theta_est", "theta_true", "theta_dot_est", "theta_dot_true",
        "pwm_l", "pwm_r", "battery_raw", "battery_filt", "battery_true", "offset_est", "offset_true")}
    modes: list[tuple[float, int]] = []
    events: list[tuple[float, str]] = []
    skipped: dict[str, int] = {}
    loads = orjson.loads
    unwrap = _Unwrap32()
    matched = next(truth, None) if truth is not None else None
    topics = (INPUT_TOPIC, OUTPUT_TOPIC, MODE_TOPIC) if truth is not None else (INPUT_TOPIC, OUTPUT_TOPIC, TRUTH_TOPIC, MODE_TOPIC)
    for topic, log_time, _seq, payload in reader.raw_messages(topics):
        t = log_time / 1e9
        try:
            d = loads(payload)
            if topic == OUTPUT_TOPIC:
                phys, act = d["phys"], d["actuator"]
                values = [_number(v) for v in (phys["psi"], phys["theta"], phys["theta_dot"], act["pwm_l"], act["pwm_r"],
                                                 phys["battery_mv"], phys["gyro_offset"], act["mode"])]  # all, or none of the message
                psi, theta, theta_dot, pwm_l, pwm_r, battery_mv, gyro_offset, mode = values
                series["psi_est"].add(t, psi * _DEG)
                series["theta_est"].add(t, theta * _DEG)
                series["theta_dot_est"].add(t, theta_dot * _DEG)
                series["pwm_l"].add(t, pwm_l)
                series["pwm_r"].add(t, pwm_r)
                series["battery_filt"].add(t, battery_mv / 1000.0)
                if mode != Mode.CALIBRATING:
                    series["offset_est"].add(t, gyro_offset)
                if not modes or modes[-1][1] != mode:
                    modes.append((t, mode))
            elif topic == INPUT_TOPIC:
                series["battery_raw"].add(t, d["sensor"]["battery_mv"] / 1000.0)
                if matched is not None and not d["sensor"]["status"] & _STALE:  # a stale tick's sample is an old one
                    stamp_us = unwrap(d["sensor"]["device_time_us"])
                    while matched is not None and matched[0] < stamp_us:
                        matched = next(truth, None)
                    if matched is not None and matched[0] == stamp_us:
                        _add_truth(series, t, matched[1])
            elif topic == TRUTH_TOPIC:
                _add_truth(series, t, d)
            elif len(events) < 200:
                events.append((t, str(d.get("reason", ""))))
        except (orjson.JSONDecodeError, KeyError, TypeError, AttributeError, ValueError):  # not of the shape nxtway writes
            skipped[topic] = skipped.get(topic, 0) + 1
    end = max((e.t[-1] for e in series.values() if e), default=0.0)
    return {"series": series, "modes": modes, "events": events, "end_s": end, "skipped": skipped}


def _number(value: Any) -> float | int:
    """A logged number as it is; TypeError for anything else (a string, a list, null), so that its message is skipped."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"not a number: {value!r}")
    return value


def plot_log(path: str | os.PathLike, out: str | os.PathLike | None = None, truth: str | os.PathLike | None = None) -> tuple[Path, list[str]]:
    """Draw the figure of a log to a PNG (default: next to the log), the truth from a device log if given; returns its path and the problems."""
    try:
        import matplotlib
    except ImportError as exc:
        raise NxtwayError("nxtway plot needs matplotlib: pip install 'nxtway[plot]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    inputs = {path: "the log being plotted", **({truth: "the device log"} if truth is not None else {})}
    given = Path(out) if out is not None else path.with_suffix(".png")
    refuse_output_over_input(given, inputs, "-o")  # an input named as the output: say so, whatever its extension
    out = figure_path(given)
    refuse_output_over_input(out, inputs, "-o")
    with LogReader(path) as reader:
        reader.require_readable()
        meta = reader.metadata()
        if truth is None:
            data = collect(reader)
            problems = list(reader.problems)
        else:
            with LogReader(truth) as truth_reader:
                truth_reader.require_readable()
                if (truth_reader.metadata().get("nxtway.run") or {}).get("kind") != "device":
                    raise NxtwayError(f"--truth {truth}: not a device emulator's log (nxtway device --out); it holds no device samples to match")
                data = collect(reader, device_truth(truth_reader))
                problems = list(reader.problems) + [f"{truth}: {p}" for p in truth_reader.problems]
    problems += [f"{n} message(s) on {topic} are not of the shape nxtway writes and were left out of the figure"
                 for topic, n in data["skipped"].items()]
    s = data["series"]
    if not s["pwm_l"] and (meta.get("nxtway.run") or {}).get("kind") == "device":
        raise NxtwayError(f"{path}: a device emulator's log has no firmware output to plot: plot the bridge's log with --truth {path}")
    if not s["pwm_l"]:
        raise NxtwayError(f"{path}: nothing to plot: no /firmware/output message could be read" + (f" ({problems[0]})" if problems else ""))

    fig, axes = plt.subplots(5, 1, figsize=(12, 13), sharex=True, constrained_layout=True)
    _line(axes[0], s["psi_est"], "estimated (firmware)", "tab:blue")
    _line(axes[0], s["psi_true"], "true (plant)", "black", lw=0.8, ls="--")
    axes[0].set_ylabel("pitch psi [deg]")

    ax = axes[1]
    _line(ax, s["theta_est"], "angle, firmware", "tab:blue")
    _line(ax, s["theta_true"], "angle, true", "black", lw=0.8, ls="--")
    ax.set_ylabel("wheel angle theta [deg]")
    ax2 = ax.twinx()
    _line(ax2, s["theta_dot_est"], "speed, firmware", "tab:orange", lw=0.8)
    _line(ax2, s["theta_dot_true"], "speed, true", "tab:red", lw=0.6, ls="--")
    ax2.set_ylabel("wheel speed [deg/s]")
    _legend(ax, ax2)

    ax = axes[2]
    _line(ax, s["pwm_l"], "left", "tab:green", lw=1.8)
    _line(ax, s["pwm_r"], "right", "tab:purple", lw=0.7)
    for limit in (-100, 100):
        ax.axhline(limit, color="red", lw=0.8, ls=":")
    ax.set_ylim(-110, 110)
    ax.set_ylabel("PWM [%] (limits +-100)")

    ax = axes[3]
    _line(ax, s["battery_raw"], "reading", "tab:gray", lw=0.6)
    _line(ax, s["battery_filt"], "filtered (firmware)", "tab:blue")
    _line(ax, s["battery_true"], "true terminal voltage", "black", lw=0.8, ls="--")
    ax.set_ylabel("battery [V]")

    ax = axes[4]
    _line(ax, s["offset_est"], "estimate (firmware)", "tab:blue")
    _line(ax, s["offset_true"], "true offset incl. drift", "black", lw=0.8, ls="--")
    ax.set_ylabel("gyro offset [counts]")
    ax.set_xlabel("time [s]")

    for ax in axes:
        _shade_modes(ax, data["modes"], data["end_s"])
        for t, _reason in data["events"]:
            ax.axvline(t, color="0.35", lw=0.7, ls="-.")
        if ax is not axes[1]:
            ax.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3)
    _mode_legend(axes[0], data["modes"])
    fig.suptitle(_title(path, meta, problems), fontsize=11)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=100, format=out.suffix[1:].lower())
    except OSError as exc:
        raise NxtwayError(f"cannot write {out}: {exc.strerror or exc}") from exc
    finally:
        plt.close(fig)
    return out, problems


def figure_path(out: str | os.PathLike) -> Path:
    """The file the figure goes to: `out`, with .png added when it has no extension.

    Checked before anything is drawn: an extension not in FIGURE_FORMATS, a directory or a path under a file is an
    NxtwayError; missing folders are created when the figure is written, as for logs."""
    out = Path(out)
    if out.is_dir():
        raise NxtwayError(f"cannot write {out}: it is a directory; give a file name")
    if not out.suffix:
        out = out.with_name(out.name + ".png")
    if out.suffix[1:].lower() not in FIGURE_FORMATS:
        raise NxtwayError(f"-o {out}: cannot write a {out.suffix} figure; give a file ending in " + ", ".join(f".{f}" for f in FIGURE_FORMATS))
    if out.is_dir():
        raise NxtwayError(f"cannot write {out}: it is a directory; give a file name")
    existing = next((p for p in out.parents if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise NxtwayError(f"cannot write {out}: {existing} is not a directory")
    return out


def _line(ax, env: Envelope, label: str, color: str, lw: float = 1.2, ls: str = "-") -> None:
    if env:
        xs, ys = env.xy()
        ax.plot(xs, ys, color=color, lw=lw, ls=ls, label=label)


def _legend(*axes) -> None:
    handles, labels = [], []
    for ax in axes:
        h, lab = ax.get_legend_handles_labels()
        handles += h
        labels += lab
    axes[0].legend(handles, labels, loc="best", fontsize=8, framealpha=0.8)


def _shade_modes(ax, modes: list[tuple[float, int]], end_s: float) -> None:
    for (t0, mode), nxt in zip(modes, modes[1:] + [(end_s, None)]):
        color = _MODE_COLORS.get(mode)
        if color:
            ax.axvspan(t0, nxt[0], color=color, alpha=0.5, lw=0)


def _mode_legend(ax, modes: list[tuple[float, int]]) -> None:
    seen = sorted({m for _, m in modes if m in _MODE_COLORS})
    if seen:
        import matplotlib.patches as mpatches

        patches = [mpatches.Patch(color=_MODE_COLORS[m], alpha=0.5, label=Mode(m).name) for m in seen]
        ax.add_artist(ax.legend(handles=patches, loc="lower left", fontsize=8, title="mode (unshaded: BALANCING)", title_fontsize=8))


def _title(path: Path, meta: dict, problems: list[str]) -> str:
    run = meta.get("nxtway.run", {})
    result = meta.get("nxtway.result")
    name = (meta.get("nxtway.scenario") or {}).get("name", run.get("scenario_name", ""))
    verdict = "" if not isinstance(result, dict) else (" PASSED" if result.get("passed") else " FAILED")
    title = f"{path.name}: {run.get('kind', '?')} run {name}{verdict}  (dashed: plant truth, dash-dot lines: mode changes)"
    if problems:
        title += f"\nlog damaged, plotted what could be read: {problems[0]}"
    return title
