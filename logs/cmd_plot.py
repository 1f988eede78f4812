"""`nxtway plot LOG.mcap [-o FILE.png] [--truth DEVICE.mcap]`: draw a run (pitch, wheels, PWM, battery, gyro offset, modes) to a PNG."""

from __future__ import annotations

import argparse
import sys

from logs.plot import plot_log


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The plot command's options."""
    parser.add_argument("log", metavar="LOG.mcap", help="the log to plot")
    parser.add_argument("-o", "--out", metavar="FILE.png",
                        help="the figure: .png, .svg, .pdf, .jpg or .jpeg (default: the log's name with .png; a name without an extension gets .png)")
    parser.add_argument("--truth", metavar="DEVICE.mcap",
                        help="a HIL run: overlay the plant truth from the device emulator's log of the same session")


def run(args: argparse.Namespace) -> int:
    """Write the figure and say where (the path written, .png added if -o had no extension); damage in the log is warned about on stderr."""
    out, problems = plot_log(args.log, args.out, truth=args.truth)
    for problem in problems:
        print(f"nxtway plot: warning: {args.log}: {problem}", file=sys.stderr)
    print(f"wrote {out}")
    return 0
