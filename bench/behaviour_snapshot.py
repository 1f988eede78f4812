"""A behaviour snapshot of one nxtway tree, driven through its command line only, and the comparison of two.

Made to show that a refactor (modules moved, a code path deleted) changed no behaviour: it imports no nxtway
module, so it runs the same on the tree before and after. It drives the tree's own `nxtway` console script
(the entry point named in DIR/pyproject.toml) with PYTHONPATH=DIR and the snapshot folder as the working directory,
and reads what the commands write: MCAP logs with the `mcap` library, result tables with pyarrow and csv.

What a snapshot holds (SNAPDIR/index.json says what ran, with which tree and how long it took):

- logs: every scenario of DIR/scenarios/*.toml and DIR/scenarios/expected_fail/*.toml, each with `nxtway sil
  SCEN --firmware F --json --out SNAPDIR/logs/NAME.F.mcap` (NAME is the file's stem, `expected_fail.STEM` for the
  expected failures); digests/logs/NAME.F.json keeps its exit code, its --json line, and the log's every record in
  file order: each message's topic, log_time, publish_time, sequence and the SHA-256 of its data, the metadata
  records (name, keys and values, where they fall among the messages), attachments, schemas, channels, chunks and
  the summary, plus the per-topic message counts;
- tables: every sweep of DIR/sweeps/*.toml with each engine, `nxtway sweep FILE --engine E --workers 2 --out
  SNAPDIR/sweeps/NAME.E`; digests/sweeps/NAME.E.json keeps its exit code, results.parquet's columns, types and rows
  (every value as its exact repr, sorted by member), results.csv's rows, summary.json and the member files;
- replays: every log above through `nxtway replay LOG --firmware F --json`; digests/replays/NAME.F.json keeps its
  exit code and verdict.

What is left out (the only fields that differ between two identical runs, found by running each twice):
- where the run was: the tree's and the snapshot's folders appear in the logs' `nxtway.run.command_line` and
  `nxtway.scenario.source`, in the --json lines' `log`, the sweep summary's `source` and `out`, the member files'
  first comment and the replay's `log`: they are kept with the two folders written as {TREE} and {OUT};
- byte positions in the log file (chunk and summary offsets, record lengths, the data-section CRC): they move with
  the length of those paths (see LOG_POSITION_FIELDS);
- wall-clock figures: see SIL_JSON_EXCLUDED, SUMMARY_EXCLUDED and TABLE_EXCLUDED;
- which installation ran: see INSTALL_FIELDS (shown when it differs, not counted).
The environment is the same for every run: no NXTWAY_* variable (they choose the kernels, the plant, ...) but
NXTWAY_C_CACHE reaches the commands.
A log written twice by the same tree to the same path is the same file to the byte (checked at cf73192).

Usage:
    python3 bench/behaviour_snapshot.py --tree DIR --out SNAPDIR [--compare OTHER_SNAPDIR] [--reuse]
        [--firmware py,c] [--engines vector,process,dask] [--only SUBSTRING ...]

With --compare OTHER it then compares SNAPDIR with OTHER (printing each difference and a last line "identical: N
logs, M tables, K replays" or the number of differences) and replays OTHER's logs with DIR's code, each of which
must say identical. --reuse takes an existing SNAPDIR as it is instead of running it again. Exit status: 0 done
(with --compare: identical), 1 differences, 2 bad arguments, 3 a run went wrong (an unexpected exit code).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, ChunkIndex, DataEnd, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader

FIRMWARES = ("py", "c")
ENGINES = ("vector", "process", "dask")
SWEEP_WORKERS = 2
RUN_TIMEOUT_S = 3600

# `nxtway sil --json` fields that are the host's wall clock, not the run's behaviour.
SIL_JSON_EXCLUDED = {
    "wall_time_s",  # seconds of wall-clock time the run took
    "realtime_factor",  # sim_time_s / wall_time_s
}
# summary.json fields that are bookkeeping of the sweep's run, not its results.
SUMMARY_EXCLUDED = {
    "wall_time_s",  # seconds of wall-clock time the sweep took
    "robot_ticks_per_s",  # robot_ticks / wall_time_s
    "engine",  # the engine asked for (each digest is of one engine; the engines are compared with each other too)
    "workers",  # the number of workers asked for
}
# results-table columns that would be bookkeeping. docs/sweeps.md ("Columns, in order") lists none, and the
# vector, process and dask engines' tables of cf73192 agree in every column: the table has no bookkeeping column.
# These names are dropped if a table ever has them, and each digest lists the ones it dropped.
TABLE_EXCLUDED = {"wall_time_s", "worker", "engine", "workers", "host", "elapsed_s"}
# Fields of MCAP records that are byte positions or sizes in the file (or a CRC over a stretch of it): they shift with
# the length of the paths in the metadata, so they differ between two trees that behave the same.
LOG_POSITION_FIELDS = (
    "ChunkIndex: chunk_start_offset, chunk_length, message_index_offsets, message_index_length",
    "MetadataIndex, AttachmentIndex, SummaryOffset, Footer: all (offsets and lengths)",
    "DataEnd: data_section_crc",
)
# Values that say which installation ran, not how it behaves: shown when they differ, never counted as a difference.
# nxtway.run.software_version is importlib.metadata's version of an installed nxtway ("0+unknown" for a tree run from
# PYTHONPATH): `pip install` changes it, the code does not. (The header's library string, "nxtway VERSION
# (logs.mcap_writer on mcap-python X)", is compared: it names the writer's module, which a move changes.)
INSTALL_FIELDS = ("metadata nxtway.run.software_version",)


@dataclass(frozen=True)
class Run:
    """One finished command: exit code, output, wall seconds."""

    code: int
    stdout: str
    stderr: str
    wall_s: float


# ---------------------------------------------------------------- running the tree's command line


def entry_point(tree: Path) -> tuple[str, str]:
    """(module, function) of the tree's `nxtway` console script, from its pyproject.toml (else nxtway.cli:entry)."""
    try:
        scripts = tomllib.loads((tree / "pyproject.toml").read_text())["project"]["scripts"]
        module, function = scripts["nxtway"].split(":")
        return module.strip(), function.strip()
    except (OSError, KeyError, ValueError):
        return "nxtway.cli", "entry"


def cli_command(tree: Path, args: Iterable[str]) -> list[str]:
    """The argv that runs `nxtway ARGS` from `tree` (with child_env(tree)): the console script's own function."""
    module, function = entry_point(tree)
    boot = f'import sys; sys.argv[0] = "nxtway"; from {module} import {function}; sys.exit({function}())'
    return [sys.executable, "-c", boot, *args]


def child_env(tree: Path) -> dict[str, str]:
    """This process's environment with PYTHONPATH=tree and no NXTWAY_* selector (kernels, plant, ...) but the C cache's."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NXTWAY_") or k == "NXTWAY_C_CACHE"}
    env["PYTHONPATH"] = str(tree)
    return env


def run_nxtway(tree: Path, args: list[str], cwd: Path) -> Run:
    """Run `nxtway ARGS` of `tree` in `cwd`, waiting for it."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        cli_command(tree, args), cwd=cwd, env=child_env(tree), capture_output=True, text=True, timeout=RUN_TIMEOUT_S, check=False
    )
    return Run(proc.returncode, proc.stdout, proc.stderr, time.perf_counter() - t0)


class Paths:
    """Writes the tree's and the snapshot's folders as {TREE} and {OUT}, so that two snapshots can be compared."""

    def __init__(self, tree: Path, out: Path) -> None:
        pairs = [(str(tree.resolve()), "{TREE}"), (str(out.resolve()), "{OUT}")]
        self._pairs = sorted(pairs, key=lambda p: len(p[0]), reverse=True)  # the longer first: one may hold the other

    def text(self, s: str) -> str:
        """`s` with the folders replaced."""
        for path, name in self._pairs:
            s = s.replace(path, name)
        return s

    def value(self, v: Any) -> Any:
        """Any JSON-like value with the folders replaced in its strings."""
        if isinstance(v, str):
            return self.text(v)
        if isinstance(v, dict):
            return {self.text(k): self.value(x) for k, x in v.items()}
        if isinstance(v, list):
            return [self.value(x) for x in v]
        return v


def json_lines(stdout: str) -> list[Any]:
    """The JSON objects a command printed one a line (other lines skipped)."""
    out = []
    for line in stdout.splitlines():
        line = line.strip()
        if line.startswith("{"):
            with contextlib.suppress(json.JSONDecodeError):
                out.append(json.loads(line))
    return out


def write_json(path: Path, obj: Any) -> None:
    """Write `obj` as JSON (keys in order, one message per line is left to the caller's structure)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1) + "\n")


def read_json(path: Path) -> Any:
    """Read a JSON file."""
    return json.loads(path.read_text())


# ---------------------------------------------------------------- what there is to run


@dataclass(frozen=True)
class Scenario:
    """A scenario file and its name in the snapshot."""

    name: str
    path: Path
    expected_fail: bool


def scenarios(tree: Path) -> list[Scenario]:
    """DIR/scenarios/*.toml, then DIR/scenarios/expected_fail/*.toml, sorted."""
    ok = [Scenario(p.stem, p, False) for p in sorted((tree / "scenarios").glob("*.toml"))]
    bad = [Scenario(f"expected_fail.{p.stem}", p, True) for p in sorted((tree / "scenarios" / "expected_fail").glob("*.toml"))]
    return ok + bad


def sweeps(tree: Path) -> list[Path]:
    """DIR/sweeps/*.toml, sorted."""
    return sorted((tree / "sweeps").glob("*.toml"))


def selected(name: str, only: list[str]) -> bool:
    """Whether `name` is in the --only selection (every name without one)."""
    return not only or any(s in name for s in only)


# ---------------------------------------------------------------- digests


def sha256(data: bytes) -> str:
    """Hex SHA-256."""
    return hashlib.sha256(data).hexdigest()


def digest_log(path: Path, paths: Paths) -> dict[str, Any]:
    """Every record of an MCAP log in file order, positions left out (LOG_POSITION_FIELDS), messages as hashes."""
    topics: dict[int, str] = {}
    messages: list[list[Any]] = []
    metadata: list[dict[str, Any]] = []
    out: dict[str, Any] = {
        "header": None,
        "schemas": [],
        "channels": [],
        "metadata": metadata,
        "attachments": [],
        "chunks": [],
        "statistics": None,
    }
    in_summary = False
    with path.open("rb") as f:
        for record in StreamReader(f).records:
            if isinstance(record, Message):
                messages.append(
                    [topics[record.channel_id], record.log_time, record.publish_time, record.sequence, sha256(record.data)]
                )
            elif isinstance(record, Header):
                out["header"] = {"profile": record.profile, "library": record.library}
            elif isinstance(record, Schema) and not in_summary:
                out["schemas"].append(
                    {"id": record.id, "name": record.name, "encoding": record.encoding, "sha256": sha256(record.data)}
                )
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
                if not in_summary:
                    out["channels"].append(
                        {
                            "id": record.id,
                            "topic": record.topic,
                            "message_encoding": record.message_encoding,
                            "schema_id": record.schema_id,
                            "metadata": dict(record.metadata),
                        }
                    )
            elif isinstance(record, Metadata):
                metadata.append(
                    {"name": record.name, "after_messages": len(messages), "metadata": paths.value(dict(record.metadata))}
                )
            elif isinstance(record, Attachment):
                out["attachments"].append(
                    {
                        "name": paths.text(record.name),
                        "media_type": record.media_type,
                        "log_time": record.log_time,
                        "create_time": record.create_time,
                        "size": len(record.data),
                        "sha256": sha256(record.data),
                    }
                )
            elif isinstance(record, ChunkIndex):
                in_summary = True
                out["chunks"].append(
                    {
                        "message_start_time": record.message_start_time,
                        "message_end_time": record.message_end_time,
                        "compression": record.compression,
                        "compressed_size": record.compressed_size,
                        "uncompressed_size": record.uncompressed_size,
                    }
                )
            elif isinstance(record, Statistics):
                in_summary = True
                out["statistics"] = {
                    "message_count": record.message_count,
                    "schema_count": record.schema_count,
                    "channel_count": record.channel_count,
                    "attachment_count": record.attachment_count,
                    "metadata_count": record.metadata_count,
                    "chunk_count": record.chunk_count,
                    "message_start_time": record.message_start_time,
                    "message_end_time": record.message_end_time,
                    "channel_message_counts": {str(k): v for k, v in sorted(record.channel_message_counts.items())},
                }
            elif isinstance(record, DataEnd):
                in_summary = True
    out["topic_counts"] = dict(sorted(Counter(m[0] for m in messages).items()))
    out["message_count"] = len(messages)
    out["messages_sha256"] = sha256(json.dumps(messages).encode())
    out["messages"] = messages
    return out


def exact(value: Any) -> str:
    """A table value as its exact repr: no rounding, 0 and 0.0 and False told apart, NaN comparable."""
    return repr(value)


def digest_table(folder: Path, paths: Paths) -> dict[str, Any]:
    """results.parquet (columns, types, rows sorted by member), results.csv, summary.json and members/ of a sweep."""
    import pyarrow.parquet as pq  # here, not at the top: only the sweeps need it

    out: dict[str, Any] = {}
    parquet = folder / "results.parquet"
    if parquet.exists():
        table = pq.read_table(parquet)
        dropped = sorted(set(table.column_names) & TABLE_EXCLUDED)
        table = table.drop_columns(dropped)
        rows = sorted(table.to_pylist(), key=lambda r: r["member"])
        out["excluded_columns_present"] = dropped
        out["columns"] = [[f.name, str(f.type)] for f in table.schema]
        out["rows"] = [[exact(r[c]) for c in table.column_names] for r in rows]
    csv_path = folder / "results.csv"
    if csv_path.exists():
        with csv_path.open(newline="") as f:
            lines = list(csv.reader(f))
        header = lines[0] if lines else []
        keep = [i for i, c in enumerate(header) if c not in TABLE_EXCLUDED]
        body = sorted(lines[1:], key=lambda r: int(r[0]))
        out["csv_header"] = [header[i] for i in keep]
        out["csv_rows"] = [[r[i] for i in keep] for r in body]
    summary = folder / "summary.json"
    if summary.exists():
        out["summary"] = {k: v for k, v in paths.value(read_json(summary)).items() if k not in SUMMARY_EXCLUDED}
    members = folder / "members"
    if members.is_dir():
        out["member_files"] = {p.name: paths.text(p.read_text()) for p in sorted(members.glob("*.toml"))}
    out["files"] = sorted(p.name for p in folder.iterdir())
    return out


def replay_verdict(run: Run, paths: Paths) -> dict[str, Any]:
    """The exit code and the --json verdict of a replay (its log path as {OUT}/...)."""
    objs = json_lines(run.stdout)
    verdict = paths.value(objs[-1]) if objs else None
    return {"exit_code": run.code, "verdict": verdict, "stderr": paths.text(run.stderr.strip())[-2000:]}


# ---------------------------------------------------------------- the snapshot


def snapshot_logs(tree: Path, out: Path, paths: Paths, firmwares: list[str], only: list[str]) -> list[dict[str, Any]]:
    """Run every selected scenario with every firmware, digest its log; the index entries."""
    entries = []
    for scen in scenarios(tree):
        for fw in firmwares:
            key = f"{scen.name}.{fw}"
            if not selected(key, only):
                continue
            log = out / "logs" / f"{key}.mcap"
            log.parent.mkdir(parents=True, exist_ok=True)
            log.unlink(missing_ok=True)
            run = run_nxtway(tree, ["sil", str(scen.path), "--firmware", fw, "--json", "--out", str(log)], out)
            lines = [{k: v for k, v in o.items() if k not in SIL_JSON_EXCLUDED} for o in json_lines(run.stdout)]
            digest = {
                "scenario": scen.name,
                "firmware": fw,
                "exit_code": run.code,
                "sil_json": paths.value(lines),
                "stderr": paths.text(run.stderr.strip())[-2000:],
            }
            digest.update(digest_log(log, paths) if log.exists() else {"missing_log": True})
            write_json(out / "digests" / "logs" / f"{key}.json", digest)
            expected_ok = run.code != 0 if scen.expected_fail else run.code == 0
            print(
                f"log {key}: exit {run.code}, {digest.get('message_count', 0)} messages, {run.wall_s:.1f} s"
                + ("" if expected_ok else "  <-- unexpected exit code"),
                flush=True,
            )
            entries.append(
                {
                    "key": key,
                    "scenario": scen.name,
                    "firmware": fw,
                    "log": f"logs/{key}.mcap",
                    "exit_code": run.code,
                    "expected_fail": scen.expected_fail,
                    "ok": expected_ok and log.exists(),
                    "wall_s": round(run.wall_s, 3),
                    "topic_counts": digest.get("topic_counts", {}),
                }
            )
    return entries


def snapshot_tables(tree: Path, out: Path, paths: Paths, engines: list[str], only: list[str]) -> list[dict[str, Any]]:
    """Run every selected sweep with every engine, digest its table; the index entries."""
    entries = []
    for sweep in sweeps(tree):
        for engine in engines:
            key = f"{sweep.stem}.{engine}"
            if not selected(key, only):
                continue
            folder = out / "sweeps" / key
            shutil.rmtree(folder, ignore_errors=True)
            run = run_nxtway(
                tree, ["sweep", str(sweep), "--engine", engine, "--workers", str(SWEEP_WORKERS), "--out", str(folder)], out
            )
            digest = {
                "sweep": sweep.stem,
                "engine": engine,
                "exit_code": run.code,
                "stderr_tail": paths.text(run.stderr.strip())[-2000:],
            }
            digest.update(digest_table(folder, paths) if folder.is_dir() else {"missing_folder": True})
            write_json(out / "digests" / "sweeps" / f"{key}.json", digest)
            ok = run.code == 0 and "rows" in digest
            print(
                f"table {key}: exit {run.code}, {len(digest.get('rows', []))} rows, {run.wall_s:.1f} s"
                + ("" if ok else "  <-- failed"),
                flush=True,
            )
            entries.append(
                {
                    "key": key,
                    "sweep": sweep.stem,
                    "engine": engine,
                    "exit_code": run.code,
                    "ok": ok,
                    "rows": len(digest.get("rows", [])),
                    "wall_s": round(run.wall_s, 3),
                }
            )
    return entries


def replay_logs(tree: Path, cwd: Path, logs_dir: Path, paths: Paths, entries: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Replay each log of `entries` (in logs_dir) with `tree`'s code and its own firmware: key -> verdict."""
    out = {}
    for e in entries:
        log = logs_dir / f"{e['key']}.mcap"
        if not log.exists():
            continue
        run = run_nxtway(tree, ["replay", str(log), "--firmware", e["firmware"], "--json"], cwd)
        out[e["key"]] = replay_verdict(run, paths) | {"wall_s": round(run.wall_s, 3)}
    return out


def snapshot_replays(tree: Path, out: Path, paths: Paths, logs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Replay every log of the snapshot with its own tree, write the verdicts; the index entries."""
    entries = []
    for key, v in replay_logs(tree, out, out / "logs", paths, logs).items():
        wall = v.pop("wall_s")
        write_json(out / "digests" / "replays" / f"{key}.json", v)
        identical = bool(v["verdict"] and v["verdict"].get("identical"))
        print(
            f"replay {key}: exit {v['exit_code']}, identical {identical}, {wall:.1f} s"
            + ("" if v["exit_code"] == 0 and identical else "  <-- not identical"),
            flush=True,
        )
        entries.append(
            {
                "key": key,
                "exit_code": v["exit_code"],
                "identical": identical,
                "ok": v["exit_code"] == 0 and identical,
                "wall_s": wall,
            }
        )
    return entries


def git_state(tree: Path) -> dict[str, Any]:
    """The tree's commit and whether it has changes (git status --porcelain), where it is a git checkout."""

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(tree), *args], capture_output=True, text=True, check=False).stdout.strip()

    return {
        "commit": git("rev-parse", "HEAD") or None,
        "status": git("status", "--porcelain", "--untracked-files=no").splitlines(),
    }


def package_versions() -> dict[str, str]:
    """Versions of the libraries the runs depend on (the snapshot's environment)."""
    from importlib import metadata

    out = {}
    for name in ("mcap", "numpy", "scipy", "pyarrow", "dask", "distributed", "zstandard", "cffi", "orjson", "matplotlib"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def consistency_notes(out: Path, logs: list[dict[str, Any]], tables: list[dict[str, Any]]) -> list[str]:
    """Agreements the docs promise inside one snapshot: py and c give the same messages, every engine the same table."""
    notes = []
    by_scenario: dict[str, dict[str, str]] = {}
    for e in logs:
        d = read_json(out / "digests" / "logs" / f"{e['key']}.json")
        by_scenario.setdefault(e["scenario"], {})[e["firmware"]] = d.get("messages_sha256", "")
    split = [s for s, fws in by_scenario.items() if len(fws) > 1 and len(set(fws.values())) > 1]
    both = [s for s, fws in by_scenario.items() if len(fws) > 1]
    if both:
        notes.append(
            f"py vs c: same messages in {len(both) - len(split)} of {len(both)} scenarios"
            + (f"; differ: {split}" if split else "")
        )
    by_sweep: dict[str, dict[str, Any]] = {}
    for e in tables:
        d = read_json(out / "digests" / "sweeps" / f"{e['key']}.json")
        summary = {k: v for k, v in (d.get("summary") or {}).items() if k != "out"}  # out: the folder, named by the engine
        by_sweep.setdefault(e["sweep"], {})[e["engine"]] = (
            d.get("columns"),
            d.get("rows"),
            d.get("csv_rows"),
            summary,
            d.get("member_files"),
        )
    split = [s for s, engines in by_sweep.items() if len(engines) > 1 and len({json.dumps(v) for v in engines.values()}) > 1]
    multi = [s for s, engines in by_sweep.items() if len(engines) > 1]
    if multi:
        notes.append(
            f"engines: the same table and summary in {len(multi) - len(split)} of {len(multi)} sweeps"
            + (f"; differ: {split}" if split else "")
        )
    return notes


def make_snapshot(tree: Path, out: Path, firmwares: list[str], engines: list[str], only: list[str]) -> dict[str, Any]:
    """Run everything selected on `tree` into `out`; write and return index.json."""
    out.mkdir(parents=True, exist_ok=True)
    paths = Paths(tree, out)
    t0 = time.perf_counter()
    logs = snapshot_logs(tree, out, paths, firmwares, only)
    t_logs = time.perf_counter()
    tables = snapshot_tables(tree, out, paths, engines, only)
    t_tables = time.perf_counter()
    replays = snapshot_replays(tree, out, paths, logs)
    t_end = time.perf_counter()
    totals: Counter[str] = Counter()
    for e in logs:
        totals.update(e["topic_counts"])
    index = {
        "tree": str(tree),
        "git": git_state(tree),
        "entry_point": ":".join(entry_point(tree)),
        "python": sys.version,
        "platform": platform.platform(),
        "packages": package_versions(),
        "selection": {"firmwares": firmwares, "engines": engines, "only": only, "sweep_workers": SWEEP_WORKERS},
        "excluded": {
            "sil_json": sorted(SIL_JSON_EXCLUDED),
            "summary": sorted(SUMMARY_EXCLUDED),
            "table_columns": sorted(TABLE_EXCLUDED),
            "log_positions": list(LOG_POSITION_FIELDS),
            "install_only": list(INSTALL_FIELDS),
        },
        "seconds": {
            "logs": round(t_logs - t0, 1),
            "tables": round(t_tables - t_logs, 1),
            "replays": round(t_end - t_tables, 1),
            "total": round(t_end - t0, 1),
        },
        "topic_totals": dict(sorted(totals.items())),
        "logs": logs,
        "tables": tables,
        "replays": replays,
        "notes": consistency_notes(out, logs, tables),
    }
    write_json(out / "index.json", index)
    return index


# ---------------------------------------------------------------- comparing two snapshots


def first_difference(a: list[Any], b: list[Any]) -> int | None:
    """Index of the first element where two lists differ (the shorter's length if one is a prefix), else None."""
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return i
    return None if len(a) == len(b) else min(len(a), len(b))


def strip_install(d: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """A log digest without INSTALL_FIELDS (returned apart, to be shown), so that they never count as a difference."""
    d = dict(d)  # a shallow copy: only the metadata is changed, and copied
    install = []
    metadata = []
    for m in d.get("metadata", []):
        m = {**m, "metadata": dict(m["metadata"])}
        if m["name"] == "nxtway.run":
            install.append(f"software_version={m['metadata'].pop('software_version', None)}")
        metadata.append(m)
    d["metadata"] = metadata
    return d, install


def compare_logs(key: str, a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Differences between two digests of one log: exit code, --json, records, then the first differing message."""
    (a, install_a), (b, install_b) = strip_install(a), strip_install(b)
    if install_a != install_b:
        print(f"  note: log {key}: installation differs (not counted): {install_a} vs {install_b}")
    diffs = []
    for field in (
        "exit_code",
        "sil_json",
        "header",
        "schemas",
        "channels",
        "metadata",
        "attachments",
        "chunks",
        "statistics",
        "topic_counts",
        "message_count",
        "missing_log",
    ):
        if a.get(field) != b.get(field):
            diffs.append(f"log {key}: {field} differs: {describe(a.get(field), b.get(field))}")
    ma, mb = a.get("messages", []), b.get("messages", [])
    i = first_difference(ma, mb)
    if i is not None:
        ta = ma[i][0] if i < len(ma) else "(end)"
        tb = mb[i][0] if i < len(mb) else "(end)"
        names = ("topic", "log_time", "publish_time", "sequence", "data")
        xa, xb = (ma[i] if i < len(ma) else []), (mb[i] if i < len(mb) else [])
        fields = [n for n, x, y in zip(names, xa, xb, strict=False) if x != y]
        diffs.append(
            f"log {key}: messages differ first at index {i} (this {ta}, other {tb}; {', '.join(fields) or 'length'}); "
            f"{len(ma)} vs {len(mb)} messages"
        )
    return diffs


def describe(a: Any, b: Any, where: str = "", width: int = 300) -> str:
    """Where two values first part ([index], .key, down through lists and dicts) and 'this vs other' there."""
    if isinstance(a, list) and isinstance(b, list):
        i = first_difference(a, b)
        if i is not None and i < len(a) and i < len(b):
            return describe(a[i], b[i], f"{where}[{i}]", width)
        if i is not None:
            return f"{where}: {len(a)} vs {len(b)} items"
    if isinstance(a, dict) and isinstance(b, dict):
        keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        if len(keys) == 1 and keys[0] in a and keys[0] in b:
            return describe(a[keys[0]], b[keys[0]], f"{where}.{keys[0]}", width)
        return "; ".join(f"{where}.{k}: {short(a.get(k), width)} vs {short(b.get(k), width)}" for k in keys[:5])
    return f"{where or 'value'}: {short(a, width)} vs {short(b, width)}"


def short(v: Any, width: int) -> str:
    """`v` as JSON, cut to `width` characters."""
    s = json.dumps(v)
    return s if len(s) <= width else s[:width] + "..."


def compare_tables(key: str, a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Differences between two digests of one sweep's table: exit code, columns, first differing member, csv, summary, files."""
    diffs = []
    for field in (
        "exit_code",
        "columns",
        "excluded_columns_present",
        "csv_header",
        "summary",
        "member_files",
        "files",
        "missing_folder",
    ):
        if a.get(field) != b.get(field):
            diffs.append(f"table {key}: {field} differs: {describe(a.get(field), b.get(field))}")
    for field in ("rows", "csv_rows"):
        ra, rb = a.get(field, []), b.get(field, [])
        i = first_difference(ra, rb)
        if i is None:
            continue
        names = [c[0] for c in a.get("columns", [])] if field == "rows" else a.get("csv_header", [])
        row_a, row_b = (ra[i] if i < len(ra) else []), (rb[i] if i < len(rb) else [])
        cols = [f"{n}: {x} vs {y}" for n, x, y in zip(names, row_a, row_b, strict=False) if x != y]
        member = row_a[0] if row_a else (row_b[0] if row_b else "?")
        diffs.append(
            f"table {key}: {field} differ first at member {member} ({'; '.join(cols[:6]) or 'row count'}); "
            f"{len(ra)} vs {len(rb)} rows"
        )
    return diffs


def compare_replays(key: str, a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Differences between two replay verdicts."""
    a = {k: v for k, v in a.items() if k != "stderr"}
    b = {k: v for k, v in b.items() if k != "stderr"}
    return [] if a == b else [f"replay {key}: {describe(a, b)}"]


def compare_kind(
    this: Path,
    other: Path,
    kind: str,
    keys: list[str],
    other_keys: list[str],
    compare: Callable[[str, dict[str, Any], dict[str, Any]], list[str]],
) -> tuple[int, list[str]]:
    """Compare the digests of one kind (logs, sweeps, replays) present in this snapshot: (number identical, differences)."""
    diffs, same = [], 0
    for key in keys:
        b_path = other / "digests" / kind / f"{key}.json"
        if key not in other_keys or not b_path.exists():
            diffs.append(f"{kind} {key}: not in the other snapshot")
            continue
        found = compare(key, read_json(this / "digests" / kind / f"{key}.json"), read_json(b_path))
        diffs += found
        same += not found
    return same, diffs


def cross_replays(tree: Path, this: Path, other: Path, other_index: dict[str, Any], only: list[str]) -> tuple[int, list[str]]:
    """Replay the other snapshot's logs with this tree's code: each must be identical, and agree with the other's own replay."""
    paths = Paths(tree, other)  # the other's logs are named {OUT}/logs/... as in its own replays
    entries = [e for e in other_index["logs"] if selected(e["key"], only)]
    verdicts = replay_logs(tree, this, other / "logs", paths, entries)
    write_json(this / "digests" / "cross_replays.json", {"other": str(other), "verdicts": verdicts})
    diffs, same = [], 0
    for key, v in verdicts.items():
        own_path = other / "digests" / "replays" / f"{key}.json"
        own = read_json(own_path) if own_path.exists() else None
        ok = v["exit_code"] == 0 and bool(v["verdict"] and v["verdict"].get("identical"))
        if not ok:
            diffs.append(
                f"cross-replay {key}: the other's log replayed with this tree: exit {v['exit_code']}, "
                f"verdict {short(v['verdict'], 300)} {short(v['stderr'][-300:], 300)}"
            )
        elif own is not None and own.get("verdict") != v["verdict"]:
            diffs.append(
                f"cross-replay {key}: identical, but the verdict is not the other tree's own: "
                f"{describe(v['verdict'], own.get('verdict'))}"
            )
        else:
            same += 1
    return same, diffs


def compare_snapshots(tree: Path, this: Path, other: Path) -> int:
    """Print every difference between two snapshots and the verdict line; 0 identical, 1 not."""
    a, b = read_json(this / "index.json"), read_json(other / "index.json")
    only = a["selection"]["only"]
    print(
        f"compare: this {this} (tree {a['tree']}, {a['git']['commit']}) "
        f"with other {other} (tree {b['tree']}, {b['git']['commit']})"
    )
    n_logs, d_logs = compare_kind(
        this, other, "logs", [e["key"] for e in a["logs"]], [e["key"] for e in b["logs"]], compare_logs
    )
    n_tables, d_tables = compare_kind(
        this, other, "sweeps", [e["key"] for e in a["tables"]], [e["key"] for e in b["tables"]], compare_tables
    )
    n_replays, d_replays = compare_kind(
        this, other, "replays", [e["key"] for e in a["replays"]], [e["key"] for e in b["replays"]], compare_replays
    )
    n_cross, d_cross = cross_replays(tree, this, other, b, only)
    uncovered = [e["key"] for e in b["logs"] + b["tables"] if not selected(e["key"], only)]
    if uncovered:
        print(
            f"  note: {len(uncovered)} of the other's logs and tables are outside this snapshot's --only and were not compared"
        )
    diffs = d_logs + d_tables + d_replays + d_cross
    for d in diffs:
        print(d)
    if diffs:
        print(
            f"DIFFERENT: {len(diffs)} differences ({len(d_logs)} in logs, {len(d_tables)} in tables, "
            f"{len(d_replays)} in replays, "
            f"{len(d_cross)} in cross-replays)"
        )
        return 1
    print(
        f"identical: {n_logs} logs, {n_tables} tables, {n_replays + n_cross} replays "
        f"({n_replays} own, {n_cross} of the other's logs with this tree's code)"
    )
    return 0


# ---------------------------------------------------------------- command line


def comma_list(text: str, allowed: tuple[str, ...]) -> list[str]:
    """A comma-separated selection from `allowed`."""
    items = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in items if s not in allowed]
    if bad or not items:
        raise argparse.ArgumentTypeError(f"choose from {', '.join(allowed)} (got {text!r})")
    return items


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", type=Path, required=True, help="the nxtway tree to run (PYTHONPATH)")
    ap.add_argument("--out", type=Path, required=True, help="the snapshot folder (logs, tables, digests, index.json)")
    ap.add_argument(
        "--compare", type=Path, metavar="OTHER", help="then compare with this snapshot and replay its logs with --tree"
    )
    ap.add_argument("--reuse", action="store_true", help="take --out as it is (an existing snapshot) instead of running it")
    ap.add_argument("--firmware", type=lambda s: comma_list(s, FIRMWARES), default=list(FIRMWARES), help="py,c (default both)")
    ap.add_argument(
        "--engines", type=lambda s: comma_list(s, ENGINES), default=list(ENGINES), help="vector,process,dask (default all)"
    )
    ap.add_argument(
        "--only",
        nargs="+",
        default=[],
        metavar="SUBSTRING",
        help="only the logs and tables whose key (NAME.FIRMWARE, SWEEP.ENGINE) contains one of these",
    )
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Make (or reuse) the snapshot, then compare if asked."""
    args = parse_args(argv)
    tree, out = args.tree.resolve(), args.out.resolve()
    if not (tree / "scenarios").is_dir():
        print(f"behaviour_snapshot: {tree} has no scenarios/ folder: not an nxtway tree", file=sys.stderr)
        return 2
    if args.reuse:
        index = read_json(out / "index.json")
    else:
        index = make_snapshot(tree, out, args.firmware, args.engines, args.only)
        for note in index["notes"]:
            print(f"note: {note}")
        s = index["seconds"]
        print(
            f"snapshot {out}: {len(index['logs'])} logs, {len(index['tables'])} tables, {len(index['replays'])} replays in "
            f"{s['total']:.0f} s (logs {s['logs']:.0f}, tables {s['tables']:.0f}, replays {s['replays']:.0f})"
        )
    failed = [e["key"] for e in index["logs"] + index["tables"] + index["replays"] if not e["ok"]]
    if failed:
        print(f"problems: {len(failed)} runs with an unexpected outcome: {', '.join(failed)}")
    if args.compare is not None:
        return compare_snapshots(tree, out, args.compare.resolve())
    return 3 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
