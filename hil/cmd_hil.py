"""`nxtway hil`: run the firmware against a device over a serial or CAN link, log the run, report the link."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from core.errors import ConfigError, refuse_output_over_input
from hil import transports
from hil.bridge import ON_LINK_LOSS, BridgeResult, run_bridge
from hil.cpu_latency import CpuLatencyHold, add_cpu_sleep_argument, warn_if_not_held
from hil.link import LINK_LOST_S, LOCKSTEP_STALE_S, HostLink, LinkError, TimingMode
from hil.pacer import set_realtime_priority
from hil.report import format_link_stats
from sim.live_options import add_live_arguments, open_live
from sim.run import add_firmware_argument
from sim.scenario import default_scenario, load_scenario

EXIT_LINK_LOST = 3
EXIT_INTERRUPTED = 130


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `nxtway hil`."""
    transports.add_arguments(parser, device=False)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="timing mode (default lockstep)")
    parser.add_argument("--duration", type=float, metavar="S", help="run length in seconds (default: the scenario's)")
    parser.add_argument("--scenario", metavar="FILE", help="scenario TOML: command schedule, firmware settings, criteria (default: built-in demo)")
    parser.add_argument("--out", metavar="LOG.mcap", help="log file (default runs/hil-<scenario>.mcap)")
    parser.add_argument("--json", action="store_true", help="print the result and statistics as one JSON object")
    parser.add_argument("--on-link-loss", choices=ON_LINK_LOSS, default="resume",
                        help="when sensor frames come back after a stale period: resume, or stop the run (default resume)")
    parser.add_argument("--link-timeout", type=float, default=LINK_LOST_S, metavar="S",
                        help=f"end the run when no valid sensor frame came for S seconds (default {LINK_LOST_S:g})")
    parser.add_argument("--rt-priority", type=int, default=None, metavar="N",
                        help="run under SCHED_FIFO priority N (1..99; needs root or CAP_SYS_NICE), for steadier real-time ticks")
    parser.add_argument("--stale-timeout", type=float, default=LOCKSTEP_STALE_S, metavar="S",
                        help=f"lockstep: a tick with no fresh sample for S seconds is stale (default {LOCKSTEP_STALE_S:g})")
    parser.add_argument("--handshake-timeout", type=float, default=5.0, metavar="S",
                        help="how long to wait for the device to answer HELLO (default 5)")
    add_cpu_sleep_argument(parser)
    add_firmware_argument(parser)
    add_live_arguments(parser, paced=False)


def open_link(args: argparse.Namespace) -> tuple[HostLink, str]:
    """The HostLink the options ask for, and its name for the log."""
    return transports.open_host(args)


def format_result(r: BridgeResult) -> str:
    """The human summary: verdict, how the run ended, device, statistics, log."""
    failed = [c for c in r.criteria if not c["passed"]]
    if r.passed:
        verdict = "PASSED"
    elif r.ended != "completed":
        verdict = f"FAILED ({r.ended})"
    else:
        verdict = "FAILED: " + "; ".join(f"{c['name']} = {c['value']} (limit {c['limit']})" for c in failed)
    d = r.device
    lines = [
        f"hil {r.scenario}: {verdict}",
        f"  {r.ticks} ticks ({r.ticks * 0.004:.1f} s of run time) in {r.wall_time_s:.2f} s, {r.mode}, "
        f"device {d['device_id']!r} (protocol {d['protocol_version']}, capabilities 0x{d['capabilities']:04x})",
    ]
    s = r.summary
    if s:
        lines.append(f"  firmware estimates: upright {s['upright_time_s']:.2f} s, max |psi| {s['max_abs_psi_deg']:.2f} deg, "
                     f"distance {s['distance_m']:.3f} m, turn {s['heading_deg']:.1f} deg")
    lines += format_link_stats(r.stats)
    lines.append(f"  log: {r.log}")
    return "\n".join(lines)


MAX_TIMEOUT_S = 86400.0


def run(args: argparse.Namespace) -> int:
    """Run the bridge; exit 0 passed, 1 failed or stopped after a link loss, 3 link lost, 130 interrupted."""
    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    scenario = scenario.with_run_overrides(args.duration)
    for name in ("link_timeout", "handshake_timeout", "stale_timeout"):
        if not 0 < getattr(args, name) <= MAX_TIMEOUT_S:
            raise ConfigError(f"--{name.replace('_', '-')} must be a positive number of seconds, at most {MAX_TIMEOUT_S:g} (a day)")
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", scenario.name) or "run"
    out = Path(args.out) if args.out else Path("runs") / f"hil-{safe}.mcap"
    if args.scenario:
        refuse_output_over_input(out, {args.scenario: "the scenario file"}, "--out")
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    with CpuLatencyHold(enabled=not args.allow_cpu_sleep) as hold, open_live(args, "hil") as live:
        warn_if_not_held(hold, "nxtway hil")
        try:
            link, link_name = open_link(args)
            try:
                result = run_bridge(link, scenario, out, mode=TimingMode[args.mode.upper()], link_name=link_name,
                                    on_link_loss=args.on_link_loss, link_lost_s=args.link_timeout,
                                    handshake_timeout_s=args.handshake_timeout, lockstep_stale_s=args.stale_timeout,
                                    cpu_latency_held=hold.held, implementation=args.firmware, live=live)
            finally:
                link.close()
        except LinkError as exc:  # the port would not open, or the handshake failed: no session ran
            if args.json:
                print(json.dumps(_no_session_json(scenario.name, args.mode, out, exc)), flush=True)
            raise
    _print(result, args.json)
    if result.ended == "interrupted":
        print(f"nxtway hil: interrupted; STOP sent, the log {result.log} is complete up to there", file=sys.stderr)
        return EXIT_INTERRUPTED
    if result.ended.startswith("link lost"):
        print(f"nxtway hil: {result.ended}; the log {result.log} is complete up to there", file=sys.stderr)
        return EXIT_LINK_LOST
    return 0 if result.passed else 1


def _no_session_json(scenario: str, mode: str, log: Path, exc: LinkError) -> dict:
    """The --json object of a run that never got a session: BridgeResult's keys, with the error and the exit status."""
    return {"scenario": scenario, "mode": mode, "device": {}, "ticks": 0, "wall_time_s": 0.0, "log": str(log), "passed": False,
            "ended": f"no session: {exc}", "stats": {}, "summary": {}, "criteria": [], "error": str(exc),
            "exit_code": exc.exit_code}


def _print(result: BridgeResult, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result.to_json()), flush=True)
    else:
        print(format_result(result), flush=True)
