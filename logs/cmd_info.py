"""`nxtway info LOG.mcap [--json]`: summarise a log (run, scenario result, channels, modes, faults, saturations)."""

from __future__ import annotations

import argparse
import sys

import orjson

from logs.info import VERDICT_EXIT, format_summary, summarize


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The info command's options."""
    parser.add_argument("log", metavar="LOG.mcap", help="the log to summarise")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.epilog = ("exit status: 0 finished, 3 truncated or corrupt (the readable part summarised), "
                     "2 nothing to summarise (empty, not MCAP, not an nxtway log, nothing readable)")


def run(args: argparse.Namespace) -> int:
    """Print the summary; damage found in the log is listed as problems (and warned about on stderr); exit by the verdict."""
    summary = summarize(args.log)
    for problem in summary["problems"]:
        print(f"nxtway info: warning: {args.log}: {problem}", file=sys.stderr)
    if args.json:
        sys.stdout.write(orjson.dumps(summary).decode() + "\n")
    else:
        print("\n".join(format_summary(summary)))
    return VERDICT_EXIT[summary["verdict"]]
