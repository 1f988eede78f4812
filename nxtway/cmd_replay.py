"""`nxtway replay LOG.mcap [--out REPLAY.mcap] [--json] [--set KEY=VALUE ...] [--live [HOST:]PORT] [--speed X|max]`:
rerun the firmware on a log, bit for bit."""

from __future__ import annotations

import argparse
import sys

import orjson

from sim.live_options import add_live_arguments, open_live, speed_of
from sim.replay import ReplayReport, parse_overrides, replay_log
from sim.run import add_firmware_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The replay command's options."""
    parser.epilog = "exit status: 0 identical, 1 diverged, 2 unusable input, 3 identical as far as a damaged log could be read"
    parser.add_argument("log", metavar="LOG.mcap", help="the recorded run")
    parser.add_argument("--out", metavar="REPLAY.mcap", help="write the replayed run as a new MCAP log")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE", dest="overrides",
                        help="override a firmware setting for a what-if run, spelled as nxtway sil --set (firmware.k_i=-0.5, firmware.k_f.1=-30; "
                             "short: k_i=-0.5); reports the differences instead of failing")
    add_firmware_argument(parser)
    add_live_arguments(parser, paced=True)


EXIT_DIVERGED = 1
EXIT_INCOMPLETE = 3


def run(args: argparse.Namespace) -> int:
    """Replay; exit 0 if identical (or a --set what-if run), 1 on a divergence, 3 if identical but the log was damaged."""
    overrides = parse_overrides(args.overrides)
    speed = speed_of(args)
    with open_live(args, "replay") as live:
        report = replay_log(args.log, out=args.out, overrides=overrides, implementation=args.firmware, live=live, speed=speed)
    for problem in report.problems:
        print(f"nxtway replay: warning: {args.log}: {problem}", file=sys.stderr)
    if report.stopped_early:
        print(f"nxtway replay: warning: {report.stopped_early}", file=sys.stderr)
    if args.json:
        sys.stdout.write(orjson.dumps(report.to_json()).decode() + "\n")
    else:
        print("\n".join(format_report(report)))
    if overrides:
        return 0
    if not report.identical:
        return EXIT_DIVERGED
    # A damaged log proves only part of the run: CI must not take that for a full bit-exact check.
    return EXIT_INCOMPLETE if report.problems or report.stopped_early else 0


def format_report(report: ReplayReport) -> list[str]:
    """The human-readable report lines."""
    lines = []
    partial = " (the readable part of a damaged log)" if report.problems or report.stopped_early else ""
    if report.overrides:
        sets = " ".join(f"{k}={v}" for k, v in report.overrides.items())
        lines.append(f"what-if replay with {sets}: {report.ticks} ticks{partial}, {report.diverged_ticks} differ from the recording")
        lines.append("(open loop: the recorded sensor stream is fed back, so the plant does not react to the changed outputs)")
        if report.first_divergence:
            lines.append("first difference: " + _divergence_text(report.first_divergence))
        changed = {k: v for k, v in (report.differences or {}).items() if v["max_abs"] > 0}
        if changed:
            lines.append(f"{'output':<28} {'max |diff|':>14} {'RMS diff':>14}  unit")
            for name, d in changed.items():
                lines.append(f"{name:<28} {d['max_abs']:>14.6g} {d['rms']:>14.6g}  {d['unit']}")
        else:
            lines.append("no output changed")
    elif report.identical:
        lines.append(f"identical: {report.ticks} ticks{partial}")
    else:
        lines.append(f"diverged: {report.diverged_ticks} of {report.ticks} ticks differ{partial}")
        lines.append("first divergence: " + _divergence_text(report.first_divergence))
    if report.out:
        lines.append(f"replayed log: {report.out}")
    return lines


def _divergence_text(d: dict) -> str:
    return f"tick {d['tick']} (t = {d['time_s']:.3f} s), {d['field']}: recorded {d['recorded']}, replayed {d['replayed']}"
