"""The --live and --speed options of `nxtway sil`, `hil` and `replay`, and the live view they open."""

from __future__ import annotations

import argparse
import contextlib
import sys

from logs.live import DEFAULT_ADDRESS, ChannelSpec, LiveServer, parse_address
from sim.pacing import parse_speed

LAYOUT = "docs/foxglove/nxtway-layout.json"


def add_live_arguments(parser: argparse.ArgumentParser, paced: bool) -> None:
    """--live [HOST:]PORT, and (`paced`: runs that are not paced by a device) --speed X|max."""
    parser.add_argument("--live", nargs="?", const=DEFAULT_ADDRESS, metavar="[HOST:]PORT",
                        help=f"serve the run live to Foxglove over WebSocket (default {DEFAULT_ADDRESS}, loopback only; port 0 picks a free one); "
                             "needs the live extra")
    if paced:
        parser.add_argument("--speed", metavar="X|max",
                            help="pace the run at X times real time, or 'max' for as fast as it runs (default: 1 with --live, else max)")


def speed_of(args: argparse.Namespace) -> float | None:
    """The pace the options ask for: None runs as fast as it can."""
    if getattr(args, "speed", None) is not None:
        return parse_speed(args.speed)
    return 1.0 if args.live is not None else None


def open_live(args: argparse.Namespace, command: str) -> contextlib.AbstractContextManager[LiveServer | None]:
    """The live view the options ask for (a context that stops it), announced on stderr; a null context without --live."""
    if args.live is None:
        return contextlib.nullcontext()
    host, port = parse_address(args.live)
    server = LiveServer(host, port, name=f"nxtway {command}", channels=run_channels(args, command))
    print(f"nxtway {command}: live view on {server.url} (Foxglove: Open connection, Foxglove WebSocket, this URL; layout {LAYOUT})",
          file=sys.stderr, flush=True)
    return server


def run_channels(args: argparse.Namespace, command: str) -> list[ChannelSpec]:
    """Every channel `command`'s runs publish, for the live view to make before it listens (see logs.live.LiveServer)."""
    from logs import recorder

    if command == "sil":
        from plant.truth import PlantTruth

        return recorder.run_channels(truth=PlantTruth)
    if command == "hil":
        return recorder.run_channels(link=True)
    if command == "replay":
        from sim.live_replay import recorded_channels

        return recorder.run_channels() + recorded_channels(args.log)
    return []
