"""`nxtway sil`: run scenarios in SIL, print a summary per run, exit 0 only if all passed."""

from __future__ import annotations

import argparse
import json
import os
import re
import stat
import sys
from pathlib import Path

from core import interrupts
from core.errors import ConfigError, refuse_output_over_input
from nxtway.progress import Progress
from sim.live_options import add_live_arguments, open_live, speed_of
from sim.result import RunResult
from sim.run import add_firmware_argument
from sim.scenario import Scenario
from sim.scenario_keys import parse_set_option, scenario_with_settings
from sim.sil import run_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `nxtway sil`."""
    parser.add_argument("scenarios", nargs="*", metavar="SCENARIO.toml", help="scenario files (default: the built-in demo scenario)")
    parser.add_argument("--out", metavar="PATH", help="log file (one scenario, PATH ending in .mcap) or folder for the logs (default: runs/)")
    parser.add_argument("--duration", type=float, metavar="S", help="override every scenario's duration (seconds)")
    parser.add_argument("--seed", type=int, metavar="N", help="override every scenario's seed")
    parser.add_argument("--json", action="store_true", help="print one JSON object per scenario on its own line")
    parser.add_argument("--junit", metavar="REPORT.xml", help="write a JUnit XML report")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="set a scenario value for this run, spelled as a sweep's keys (firmware.k_i=-0.6, battery.initial_mv=6800, "
                             "disturbances.0.force_n=3.5); VALUE is TOML; the log records the scenario as run")
    add_firmware_argument(parser)
    add_live_arguments(parser, paced=True)


def _log_path(out: str | None, scenario: Scenario, count: int) -> Path:
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", scenario.name) or "run"
    if out and not out.endswith(".mcap") and _is_special_file(out):
        if count > 1:
            raise ConfigError(f"--out {out}: {count} scenarios cannot share one device or pipe: give a folder")
        return Path(out)  # a device or a pipe (/dev/null): written straight (docs/logs.md)
    if out and not out.endswith(".mcap") and Path(out).suffix and not Path(out).is_dir():
        raise ConfigError(f"--out {out}: a log's name ends in .mcap, and a folder for the logs is one without an extension "
                          f"(or one that exists): did you mean {Path(out).with_suffix('.mcap')}?")
    if out and out.endswith(".mcap"):
        if count > 1:
            return Path(out).with_name(f"{Path(out).stem}-{safe}.mcap")
        return Path(out)
    return Path(out or "runs") / f"{safe}.mcap"


def _is_special_file(path: str) -> bool:
    """A character device or a FIFO: not a folder to put logs in, but a file to write one to."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def _log_paths(out: str | None, scenarios: list[Scenario]) -> list[Path]:
    """One log path per scenario; scenarios sharing a name get -2, -3, ... so no run overwrites another's log."""
    paths: list[Path] = []
    for scenario in scenarios:
        path = _log_path(out, scenario, len(scenarios))
        n = 1
        while path in paths:
            n += 1
            base = _log_path(out, scenario, len(scenarios))
            path = base.with_name(f"{base.stem}-{n}{base.suffix}")
        paths.append(path)
    return paths


def format_summary(r: RunResult) -> str:
    """The human summary of one run: verdict and why, the figures, the log path."""
    s = r.summary
    failed = [c for c in r.criteria if not c["passed"]]
    verdict = "PASSED" if r.passed else "FAILED: " + "; ".join(f"{c['name']} = {c['value']} (limit {c['limit']})" for c in failed)
    sats = ", ".join(f"{k} {v}" for k, v in r.firmware_saturations.items()) or "none"
    rtf = f"{r.sim_time_s / r.wall_time_s:.0f}x real time" if r.wall_time_s > 0 else ""
    fell = f"fell at {s['fall_time_s']:.2f} s" if s["fell"] else "did not fall"
    return "\n".join(
        [
            f"{r.scenario}: {verdict}",
            f"  {r.sim_time_s:.1f} s simulated in {r.wall_time_s:.2f} s ({rtf}), {r.ticks} ticks; {fell}",
            f"  upright {s['upright_time_s']:.2f} s, max |psi| {s['max_abs_psi_deg']:.2f} deg, distance {s['distance_m']:.3f} m, "
            f"turn {s['heading_deg']:.1f} deg, final speed {s['final_speed_m_s']:.3f} m/s",
            f"  PWM saturated {s['pwm_saturation_pct']:.2f}% of balancing ticks; firmware saturations: {sats}; overruns {s['overruns']}",
            f"  log: {r.log}",
        ]
    )


def run(args: argparse.Namespace) -> int:
    """Validate every scenario, then run each, print its summary (or JSON line); 0 only if all passed."""
    settings = [parse_set_option(s) for s in args.set]
    scenarios = [scenario_with_settings(p, settings) for p in (args.scenarios or [None])]
    scenarios = [s.with_run_overrides(args.duration, args.seed) for s in scenarios]
    results: list[RunResult] = []
    paths = _log_paths(args.out, scenarios)
    for path in paths:
        refuse_output_over_input(path, {p: "a scenario file" for p in args.scenarios}, "--out")
    if args.junit:
        from nxtway.junit import check_junit_path

        check_junit_path(args.junit, args.scenarios, paths)
    speed = speed_of(args)
    live_view = open_live(args, "sil")
    live = live_view.__enter__()
    try:
        for scenario, path in zip(scenarios, paths):
            with Progress(scenario.name, scenario.ticks) as progress:
                result = run_scenario(scenario, path, progress=progress.update, implementation=args.firmware, live=live, speed=speed)
            with interrupts.held():  # the result is said whole
                results.append(result)
                if args.json:
                    print(json.dumps(result.to_json()), flush=True)
                else:
                    print(format_summary(result), flush=True)
    except KeyboardInterrupt as exc:
        if len(results) < len(scenarios):  # a run was cut short: the command was interrupted
            live_view.__exit__(type(exc), exc, exc.__traceback__)
            raise
    except BaseException as exc:
        live_view.__exit__(type(exc), exc, exc.__traceback__)
        raise
    try:
        with interrupts.held():  # every run has ended and its log is whole: a signal from here on changes nothing
            live_view.__exit__(None, None, None)  # (the live view's close is bounded: logs.live)
            if args.junit:
                from nxtway.junit import write_junit

                write_junit(args.junit, results)
            if not args.json and len(results) > 1:
                passed = sum(r.passed for r in results)
                print(f"{passed} of {len(results)} scenarios passed", file=sys.stdout)
    except KeyboardInterrupt:
        pass
    return 0 if all(r.passed for r in results) else 1
