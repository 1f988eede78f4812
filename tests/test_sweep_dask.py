"""The dask engine: the same table as the process engine, and a lost worker's chunk recomputed with no row lost or written twice (issue 13)."""

from __future__ import annotations

import io
import json
import logging
import os
import signal
import socket
import threading
import time
from contextlib import redirect_stderr, redirect_stdout

import pyarrow as pa
import pyarrow.csv
import pytest

distributed = pytest.importorskip("distributed")

from nxtway.cli import main  # noqa: E402
from sweep.engines import DaskEngine, EngineOptions, chunk_tasks  # noqa: E402
from sweep.results import read_table  # noqa: E402
from sweep.runner import ChunkTask, run_chunk  # noqa: E402
from sweep.spec import parse_sweep  # noqa: E402

pytestmark = pytest.mark.e2e

SWEEP = """
name = "dask"
members = 2
seed = 12
[base]
duration_s = {duration}
[[vary]]
key = "robot.M"
values = [0.6, 1.1]
[[vary]]
key = "gyro.noise_counts"
uniform = [0.2, 3.0]
[[vary]]
key = "seed"
per_member = true
"""


def nxtway(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def _csv_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pyarrow.csv.write_csv(table, sink)
    return sink.getvalue()


def test_local_cluster_gives_the_vector_and_process_engines_table(tmp_path):
    """64 members: dask in vector chunks of 32 on 2 workers, the vector engine as one batch of 64, and each member alone."""
    sweep_file = tmp_path / "d.toml"
    sweep_file.write_text(SWEEP.format(duration=1.2).replace("members = 2", "members = 32"))
    tables = {}
    for name, engine, workers, chunk in (("v", "vector", 1, 64), ("p", "process", 2, 8), ("d", "dask", 2, 32)):
        code, stdout, stderr = nxtway("sweep", sweep_file, "--out", tmp_path / name, "--engine", engine, "--workers", workers,
                                      "--chunk", chunk, "--json")
        assert code == 0, stderr
        summary = json.loads(stdout)
        assert (summary["engine"], summary["workers"], summary["completed"]) == (engine, workers, 64)
        tables[name] = read_table(tmp_path / name / "results.parquet")
    assert tables["d"].num_rows == 64 and tables["d"].equals(tables["v"]) and tables["d"].equals(tables["p"])
    assert _csv_bytes(tables["d"]) == _csv_bytes(tables["v"])


def test_a_killed_workers_chunk_is_recomputed_once(tmp_path):
    spec = parse_sweep(SWEEP.format(duration=1.2).replace("members = 2", "members = 32"), str(tmp_path / "k.toml"))
    chunk = 32  # vector batches (sweep.vector_chunk.SMALLEST_BATCH members or more)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.CRITICAL)
    engine = DaskEngine(EngineOptions(workers=1, scheduler=cluster.scheduler_address))
    try:
        client = engine.connect()
        assert engine.workers == 2
        killed: list[int] = []

        def kill_a_busy_worker() -> None:  # while the sweep runs: the first worker seen running a chunk
            deadline = time.monotonic() + 60
            while not killed and time.monotonic() < deadline:
                busy = [addr for addr, keys in client.processing().items() if keys]
                if busy:
                    pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                time.sleep(0.01)

        killer = threading.Thread(target=kill_a_busy_worker, daemon=True)
        killer.start()
        results = list(engine.run(spec, chunk_tasks(spec, chunk, "none", None)))
        killer.join(timeout=60)
        assert killed, "no worker was seen running a chunk"
        members = [row["member"] for r in results for row in r.rows]
        assert sorted(members) == list(range(spec.members)) and len(results) == spec.members // chunk
        assert killed[0] not in client.run(os.getpid).values()  # the nanny replaced the killed worker
    finally:
        engine.close()
        cluster.close()
    rows = {row["member"]: row for r in results for row in r.rows}
    for k in range(spec.members):
        assert rows[k] == run_chunk(spec, ChunkTask(k, k + 1)).rows[0]


def test_a_scheduler_out_of_reach_is_a_clear_error_at_once_before_anything_is_written(tmp_path):
    """A mistyped --scheduler is told at once and why, not after Dask's 20 s of retries ("Timed out trying to
    connect"): a port nobody listens on, an unknown host, an address that is not one."""
    with socket.socket() as s:  # a local port with nobody listening on it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sweep = tmp_path / "s.toml"
    sweep.write_text(SWEEP.format(duration=0.1))
    out = tmp_path / "out"
    for address, reason in ((f"tcp://127.0.0.1:{port}", f"nothing accepts connections at 127.0.0.1:{port} (Connection refused)"),
                            ("tcp://no-such-host.invalid:8786", "unknown host 'no-such-host.invalid'"),
                            ("tcp://127.0.0.1:port", "not a scheduler address")):
        code, stdout, err = nxtway("sweep", sweep, "--engine", "dask", "--scheduler", address, "--out", out)
        assert code == 2 and stdout == ""
        assert f"--scheduler {address}: cannot reach the Dask scheduler: {reason}" in err and "Traceback" not in err, err
        assert not out.exists()
