"""`nxtway sweep`: run every member of a sweep file, stream the results table, write the summary and the report."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from core import interrupts
from core.errors import ConfigError, NxtwayError, refuse_output_over_input
from core.filelock import open_locked
from sim.scenario_keys import parse_set_option
from sweep.engines import DEFAULT_ENGINE, ENGINES, EngineOptions, chunk_tasks, default_chunk, default_workers, make_engine
from sweep.members import build_member, check_axes
from sweep.runner import LOG_CHOICES
from sweep.spec import SweepSpec, load_sweep


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `nxtway sweep`."""
    parser.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (docs/sweeps.md)")
    parser.add_argument("--out", metavar="DIR", help="results folder (default: runs/sweep-NAME)")
    parser.add_argument("--engine", choices=tuple(ENGINES), default=DEFAULT_ENGINE,
                        help=f"where members run (default {DEFAULT_ENGINE}: each chunk's members advanced together, on a process pool; "
                             "process: each member alone, the single-run SIL, on a process pool; dask: vector chunks on a Dask cluster)")
    parser.add_argument("--workers", type=int, metavar="N", help="worker processes (default: the number of cores)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="dask: an existing cluster's scheduler, tcp://HOST:8786 (default: a LocalCluster of --workers)")
    parser.add_argument("--chunk", type=int, metavar="N",
                        help="members per task (default: about 4 tasks per worker, at most 4096 for vector and dask, 64 for process)")
    parser.add_argument("--logs", choices=LOG_CHOICES, default="none",
                        help="MCAP logs of no, the failing or all members, in DIR/logs/ (default none)")
    parser.add_argument("--members", type=int, metavar="N", help="override the sweep file's members (random draws per grid point)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="set a scenario key for every member, like the sweep file's [set] (e.g. duration_s=2.0); repeatable")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--require-all-pass", action="store_true", help="exit 1 if any member failed")
    parser.add_argument("--member", type=int, metavar="K", help="with --export: the member to export")
    parser.add_argument("--export", metavar="FILE.toml", help="write member K's scenario file (nxtway sil FILE.toml runs it alone) and stop")


def _positive(value: int | None, option: str) -> int | None:
    if value is not None and value < 1:
        raise ConfigError(f"{option}: expected an integer >= 1, got {value}")
    return value


def _export(spec: SweepSpec, args: argparse.Namespace) -> int:
    if args.member is None or args.export is None:
        raise ConfigError("--member and --export go together: --member K --export FILE.toml")
    target = Path(args.export)
    refuse_output_over_input(target, {args.sweep: "the sweep file", spec.base_source: "the base scenario"}, "--export")
    if target.is_dir():
        raise ConfigError(f"--export {target}: that is a folder; name the member's scenario file (--export {target}/member.toml)")
    member = build_member(spec, args.member)
    member.scenario()
    try:
        target.write_text(member.text, encoding="utf-8")
    except OSError as exc:
        raise NxtwayError(f"--export {target}: cannot write the member's scenario file: {exc.strerror or exc}") from None
    print(f"member {member.index}: {target}")
    return 0


_RESULT_FILES = ("results.csv", "results.parquet", "summary.json", "report.png")


def _check_output_folder(out: Path, inputs: dict[str, str]) -> None:
    """NxtwayError unless `out` can be a sweep's results folder without harm: not a file, and no input ({path: what}) is a
    file the sweep writes there or removes there (an earlier sweep's members/NNNNNN.toml and logs/NNNNNN.mcap)."""
    if out.exists() and not out.is_dir():
        raise NxtwayError(f"--out {out}: that is a file, not a folder (a sweep writes a folder of results: --out DIR)")
    for name in _RESULT_FILES:
        refuse_output_over_input(out / name, inputs, "--out")
    for path, what in inputs.items():
        p = Path(path).resolve()
        for folder, suffix in (("members", ".toml"), ("logs", ".mcap")):
            if p.parent == (out / folder).resolve() and p.suffix == suffix and p.stem.isdigit() and len(p.stem) >= 6:
                raise NxtwayError(f"--out {out}: {what} ({path}) is where the sweep keeps {folder}/, which it clears of an earlier "
                                  "sweep's files: choose another folder, or move the file")


def _write_member_files(spec: SweepSpec, out: Path, numbers: list[int]) -> None:
    folder = out / "members"
    folder.mkdir(exist_ok=True)
    for k in numbers:
        (folder / f"{k:0{spec.index_width}d}.toml").write_text(build_member(spec, k).text, encoding="utf-8")


def _remove_earlier_member_files(out: Path) -> None:
    """An earlier sweep's member files and logs in DIR would pass for this one's: remove them (only names NNNNNN.toml/.mcap,
    and the NNNNNN.partial.mcap of a member whose run was killed while it logged)."""
    for folder, suffix in (("members", ".toml"), ("logs", ".mcap")):
        for path in (out / folder).glob(f"*{suffix}") if (out / folder).is_dir() else ():
            if _member_number(path.name.removesuffix(suffix).removesuffix(".partial")):
                path.unlink()


def _member_number(stem: str) -> bool:
    return stem.isascii() and stem.isdigit() and len(stem) >= 6


def _remove_partial_logs(log_dir: Path | None) -> None:
    """After an interrupted sweep: the logs of members whose runs were cut short are no member's result (the sweep's rows
    are what it finished); a log at its own name is always a whole run's, so no NNNNNN.partial.mcap is left."""
    for path in log_dir.glob("*.partial.mcap") if log_dir is not None and log_dir.is_dir() else ():
        if _member_number(path.name.removesuffix(".partial.mcap")):
            path.unlink(missing_ok=True)


def _human(summary: dict[str, Any]) -> str:
    lines = [f"sweep {summary['sweep']}: {summary['passed']} of {summary['completed']} members passed"
             + (f" (incomplete: {summary['completed']} of {summary['members']} run)" if summary["incomplete"] else ""),
             f"  {summary['robot_ticks']} robot-ticks in {summary['wall_time_s']:.2f} s "
             f"({summary['robot_ticks_per_s'] or 0:.0f} per s) on {summary['engine']} x {summary['workers']}"]
    for w in summary["worst"][:5]:
        what = ("the plant diverged" if w["diverged"] else f"fell at {w['fall_time_s']:.2f} s" if w["fell"]
                else "never released by the operator (never balanced)" if w.get("never_released")
                else f"max |psi| {w['max_abs_psi_deg']:.2f} deg")
        if w.get("failed_criteria"):
            what += f"; failed {', '.join(w['failed_criteria'])}"
        varied = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}" for k, v in w["varied"].items())
        lines.append(f"  worst: member {w['member']} {'passed' if w['passed'] else 'FAILED'}, {what} ({varied})")
    lines.append(f"  results: {summary['out']}/results.parquet, results.csv, summary.json, report.png")
    return "\n".join(lines)


LOCK_NAME = ".nxtway-sweep.lock"
_held_locks: list[tuple[int, Path]] = []  # the results folder's lock, released (and its file removed) when the command returns


def _lock_folder(out: Path) -> int:
    """An exclusive lock on the results folder (a file in it, flock): NxtwayError if another sweep holds it now."""
    try:
        fd = open_locked(out / LOCK_NAME)
    except OSError as exc:
        raise NxtwayError(f"--out {out}: cannot lock the results folder: {exc.strerror or exc}") from None
    if fd is None:
        raise NxtwayError(f"--out {out}: another sweep is writing its results there now; wait for it, or choose another folder")
    return fd


def _make_folder(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NxtwayError(f"--out {out}: cannot make the results folder: {exc.strerror or exc}") from None


def run(args: argparse.Namespace) -> int:
    """Run the sweep (or export one member); 0 when it ran to the end, 1 with --require-all-pass and a failure, 130 interrupted."""
    try:
        return _run(args)
    finally:
        while _held_locks:
            fd, path = _held_locks.pop()
            path.unlink(missing_ok=True)  # before the close: a sweep that opens it from here on makes and locks a new one
            os.close(fd)


def _run(args: argparse.Namespace) -> int:
    from sweep.report import write_report
    from sweep.results import ResultWriter
    from sweep.summary import Tracker

    settings = [parse_set_option(s) for s in args.set]
    spec = load_sweep(args.sweep, members=_positive(args.members, "--members"), settings=settings)
    check_axes(spec)
    if args.member is not None or args.export is not None:
        return _export(spec, args)
    workers = _positive(args.workers, "--workers") or default_workers()
    if workers > default_workers() and not args.scheduler:  # local workers are processes, each a core's worth of work
        print(f"nxtway sweep: --workers {workers} is more than this machine's {default_workers()} cores: using {default_workers()}",
              file=sys.stderr)
        workers = default_workers()
    engine = make_engine(args.engine, EngineOptions(workers, args.scheduler))
    chunk = _positive(args.chunk, "--chunk") or default_chunk(spec.members, workers, engine.chunk_max)
    if args.scheduler and args.engine != "dask":
        raise ConfigError("--scheduler: only the dask engine takes a scheduler")
    out = Path(args.out or f"runs/sweep-{spec.name}")
    _check_output_folder(out, {args.sweep: "the sweep file", spec.base_source: "the base scenario"})
    from tqdm import tqdm

    tracker = Tracker(spec)
    writer = bar = None
    interrupted = False
    t0 = time.perf_counter()
    try:
        with interrupts.held():  # from here a signal waits for the engine's next safe point (sweep.engines.safe_point)
            try:
                engine.connect()  # a scheduler out of reach is an error before anything is written
                _make_folder(out)
                _held_locks.append((_lock_folder(out), out / LOCK_NAME))  # held to the command's end (or its death)
                _remove_earlier_member_files(out)
                log_dir = None
                if args.logs != "none":
                    log_dir = out / "logs"
                    log_dir.mkdir(exist_ok=True)
                writer = ResultWriter(out, spec)
                bar = tqdm(total=spec.members, desc=spec.name, unit="member", disable=not sys.stderr.isatty(), mininterval=0.2)
                t0 = time.perf_counter()
                for result in engine.run(spec, chunk_tasks(spec, chunk, args.logs, str(log_dir.resolve()) if log_dir else None)):
                    writer.write(result.rows)
                    tracker.add(result)
                    elapsed = time.perf_counter() - t0
                    bar.set_postfix_str(f"{tracker.robot_ticks / elapsed:.3g} robot-ticks/s" if elapsed > 0 else "", refresh=False)
                    bar.update(len(result.rows))
            finally:
                if bar is not None:
                    bar.close()
                engine.close()
                if writer is not None:
                    writer.close()
    except KeyboardInterrupt:
        interrupted = tracker.completed < spec.members  # a signal after the last chunk was written changes nothing
    except OSError as exc:  # a full disk, a folder that went away: the rows written so far stay
        raise NxtwayError(f"cannot write the sweep's results in {out}: {exc.strerror or exc}") from None
    if writer is None:
        raise KeyboardInterrupt  # before the sweep had an output: nothing to say but "interrupted"
    wall_s = time.perf_counter() - t0
    try:
        with interrupts.held():  # the sweep's files and its summary line are written whole, whatever signal comes meanwhile
            summary = tracker.summary(engine=engine.name, workers=engine.workers, out=str(out), wall_time_s=wall_s)
            _write_member_files(spec, out, sorted(set(tracker.failing()) | {w["member"] for w in summary["worst"]}))
            (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
            write_report(spec, writer.parquet_path, out / "report.png", summary)
            print(json.dumps(summary) if args.json else _human(summary), flush=True)
    except KeyboardInterrupt:
        pass  # (it came after the sweep had ended or had been interrupted: its status stands)
    except OSError as exc:
        raise NxtwayError(f"cannot write the sweep's summary and report in {out}: {exc.strerror or exc}") from None
    if interrupted:
        _remove_partial_logs(out / "logs")  # the engine is closed: no worker writes them any more
        print(f"nxtway sweep: interrupted: {tracker.completed} of {spec.members} members written to {out}", file=sys.stderr)
        return 130
    if args.require_all_pass and tracker.failed:
        return 1
    return 0


