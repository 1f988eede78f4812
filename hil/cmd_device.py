"""`nxtway device`: emulate the device side of the HIL link (scenario plant + NXT sensors) on serial, TCP or CAN."""

from __future__ import annotations

import argparse
import json

from core.errors import ConfigError, refuse_output_over_input
from hil import transports
from hil.cpu_latency import CpuLatencyHold, add_cpu_sleep_argument, warn_if_not_held
from hil.device import DeviceResult, run_device
from hil.link import DeviceLink, TimingMode
from hil.pacer import set_realtime_priority
from hil.report import format_link_stats
from plant import cbody
from sim.scenario import default_scenario, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `nxtway device`."""
    transports.add_arguments(parser, device=True)
    parser.add_argument("--scenario", metavar="FILE", help="scenario TOML: robot, sensors, battery, disturbances, faults (default: built-in demo)")
    parser.add_argument("--mode", choices=("lockstep", "realtime", "any"), default="any", help="timing modes to accept (default any)")
    parser.add_argument("--handshake-timeout", type=float, default=None, metavar="S",
                        help="give up when no host said HELLO within S seconds (default: wait)")
    parser.add_argument("--rt-priority", type=int, default=None, metavar="N",
                        help="run under SCHED_FIFO priority N (1..99; needs root or CAP_SYS_NICE), for steadier real-time ticks")
    parser.add_argument("--out", metavar="LOG.mcap", help="log the session: plant truth, samples sent, commands applied, link statistics "
                        "(default: no log; the bridge logs the firmware's side)")
    parser.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    add_cpu_sleep_argument(parser)


def open_link(args: argparse.Namespace) -> tuple[DeviceLink, str]:
    """The DeviceLink the options ask for (a TCP listener waits for the host's connection up to --handshake-timeout), and its name."""
    return transports.open_device(args, args.handshake_timeout)


def format_result(r: DeviceResult) -> str:
    """The human summary of a device session."""
    return "\n".join([f"device: session ended ({r.ended}), {r.mode}, {r.ticks} plant ticks", *format_link_stats(r.stats)])


def run(args: argparse.Namespace) -> int:
    """Serve one session; exit 0 when the host sent STOP, 1 when the host fell silent or vanished, 130 interrupted."""
    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    if args.out and args.scenario:
        refuse_output_over_input(args.out, {args.scenario: "the scenario file"}, "--out")
    modes = (TimingMode.LOCKSTEP, TimingMode.REALTIME) if args.mode == "any" else (TimingMode[args.mode.upper()],)
    timeout = float("inf") if args.handshake_timeout is None else args.handshake_timeout
    if not 0 < timeout <= 86400.0 and args.handshake_timeout is not None:
        raise ConfigError("--handshake-timeout must be a positive number of seconds, at most 86400 (a day; unset: wait for a host forever)")
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    with CpuLatencyHold(enabled=not args.allow_cpu_sleep) as hold:
        warn_if_not_held(hold, "nxtway device")
        cbody.selected()  # the C plant loaded (built on first use) before the port is announced: a host's HELLO is answered at once
        link, link_name = open_link(args)
        try:
            result = run_device(link, scenario, handshake_timeout_s=timeout, modes=modes, log_path=args.out, link_name=link_name)
        finally:
            link.close()
        result.stats["cpu_latency_held"] = int(hold.held)
    print(json.dumps(result.to_json()) if args.json else format_result(result), flush=True)
    if result.ended == "interrupted":
        return 130
    return 0 if result.ended.startswith("stopped") else 1
