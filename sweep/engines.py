"""Sweep engines: where the chunks of members run. Each yields a ChunkResult per chunk as it completes, whatever the order.

An engine pairs an executor (a local process pool, a Dask cluster) with a
chunk runner: `sweep.vector_chunk.run_vector_chunk` (a chunk's members
advanced together in the C engine) for `vector` and `dask`, `sweep.runner.run_chunk`
(each member alone, the single-run SIL) for `process`. Only a bounded number
of chunks is in flight at once, so the members are made lazily, a few chunks
ahead.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import multiprocessing
import multiprocessing.forkserver
import multiprocessing.resource_tracker
import os
import signal
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Protocol

from core import interrupts
from core.errors import NxtwayError
from sim.batch import ckernel
from sweep.deps import require
from sweep.runner import ChunkResult, ChunkTask, run_chunk
from sweep.spec import SweepSpec
from sweep.vector_chunk import run_vector_chunk

ChunkRunner = Callable[[SweepSpec, ChunkTask], ChunkResult]
IN_FLIGHT_PER_WORKER = 2
SCHEDULER_TIMEOUT = "20s"  # Dask's handshake with a --scheduler that answered (a busy or distant one)
SCHEDULER_PROBE_S = 5.0  # how long a --scheduler's host may take to accept a TCP connection at all
SINGLE_RUN_CHUNK_MAX = 64  # members per chunk by default when each runs alone: fine-grained, for an even spread
VECTOR_CHUNK_MAX = 512  # members per chunk by default when a chunk is one batch: with whole ticks in C (sim.batch.fused) the
# batch's Python is a few ms per event, and a chunk of this size keeps its state (about 2.6 kB a member) in one core's L2;
# larger chunks were slower here, the more so with 2 workers (docs/sweeps.md, Speed)


@dataclass(frozen=True)
class EngineOptions:
    """What the command line says of the engine: --workers, --scheduler."""

    workers: int
    scheduler: str | None = None


class Engine(Protocol):
    """Runs a sweep's chunks and yields each one's result once, as it completes."""

    name: str
    workers: int
    chunk_max: int  # the default --chunk is at most this

    def connect(self) -> object:
        """Reach what the chunks run on (Dask: its scheduler); called before anything is written, so a failure leaves nothing."""
        ...

    def run(self, spec: SweepSpec, tasks: Iterable[ChunkTask]) -> Iterator[ChunkResult]:
        """Run every task; yield each result once (in completion order)."""
        ...

    def close(self) -> None:
        """Stop the workers (also after an interrupt, with chunks still running)."""
        ...


CLOSE_BOUND_S = 5.0  # a worker still alive this long after it was asked to end is killed
POLL_S = 0.1  # how often an engine waiting for chunks looks for a Ctrl-C that came meanwhile


def safe_point() -> None:
    """Where an engine holds no lock of its executor: raise the KeyboardInterrupt of a Ctrl-C or SIGTERM that came meanwhile.

    The sweep runs its engine inside interrupts.held(), so a signal never lands
    inside concurrent.futures' or Dask's own code (where one once left the pool's
    shutdown lock taken: the sweep never ended); the engine comes here between waits."""
    if interrupts.pending() is not None:
        raise KeyboardInterrupt


@contextlib.contextmanager
def children_deaf_to_ctrl_c() -> Iterator[None]:
    """Processes (and threads) started in the block inherit a blocked SIGINT: Ctrl-C, which a terminal sends to the whole
    process group, then reaches only this process, which ends them at its next safe point; a SIGINT that comes meanwhile
    waits, blocked, until the block ends. Without it a worker or the pool's fork server caught starting up printed a
    KeyboardInterrupt traceback (or ended the pool)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def default_workers() -> int:
    """The default --workers: the number of cores."""
    return os.cpu_count() or 1


_PR_SET_PDEATHSIG = 1


def _worker_start(fork_server_pid: int | None) -> None:
    """A pool worker leaves Ctrl-C (sent to the whole terminal's process group) to the main process, which ends the pool;
    and it ends with the fork server that forked it (Linux: PR_SET_PDEATHSIG). A SIGTERM to the process group can end
    the fork server between its fork of a worker and its telling the pool the worker's pid: the pool never learns of
    that worker, which would wait for work for good, holding the terminal's pipes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if fork_server_pid is None:
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: no such call (the pool ends the workers it knows)
        return
    if os.getppid() != fork_server_pid:  # the fork server was gone before the call took effect
        os._exit(1)


class ProcessEngine:
    """The chunks on a local pool of `workers` processes (forkserver: no fork of a process with threads)."""

    def __init__(self, options: EngineOptions, runner: ChunkRunner = run_chunk, name: str = "process",
                 chunk_max: int = SINGLE_RUN_CHUNK_MAX):
        self.name = name
        self.workers = options.workers
        self.chunk_max = chunk_max
        self._runner = runner
        self._pool: ProcessPoolExecutor | None = None

    def connect(self) -> None:
        """Nothing to reach: the pool starts with the first chunk."""

    def run(self, spec: SweepSpec, tasks: Iterable[ChunkTask]) -> Iterator[ChunkResult]:
        """Keep IN_FLIGHT_PER_WORKER chunks per worker submitted; yield each as it completes."""
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["sweep.forkserver_life", "sweep.runner", "sweep.vector_chunk"])
        os.environ["NXTWAY_SWEEP_MAIN_PID"] = str(os.getpid())  # the fork server dies with this process (sweep.forkserver_life)
        multiprocessing.resource_tracker.ensure_running()  # first: it unblocks SIGINT once it has started (it ignores signals itself)
        with children_deaf_to_ctrl_c():  # the fork server, and so every worker it forks
            multiprocessing.forkserver.ensure_running()
            fork_server_pid = getattr(multiprocessing.forkserver._forkserver, "_forkserver_pid", None)
            self._pool = pool = ProcessPoolExecutor(self.workers, mp_context=context, initializer=_worker_start,
                                                    initargs=(fork_server_pid,))
        todo = iter(tasks)
        pending: set[Future] = set()

        def fill() -> None:
            try:
                while len(pending) < IN_FLIGHT_PER_WORKER * self.workers and (task := next(todo, None)) is not None:
                    pending.add(pool.submit(self._runner, spec, task))
            except (BrokenProcessPool, EOFError, OSError) as exc:  # the fork server or a starting worker is gone
                safe_point()  # (a SIGTERM to the process group ends them: then it is that interrupt)
                raise NxtwayError(f"process engine: cannot start a worker process ({type(exc).__name__}: {exc})") from None

        fill()
        while pending:
            done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            safe_point()
            for future in done:
                try:
                    result = future.result()
                except BrokenProcessPool as exc:
                    safe_point()
                    raise NxtwayError(f"process engine: a worker process died ({exc})") from None
                yield result
            fill()

    def close(self) -> None:
        """Cancel what has not started and end the workers, all of them, within a bound.

        A worker ended while it held one of the pool's queue locks leaves the
        others blocked on it for good, and the pool's own thread (joined when the
        interpreter exits) waits for every worker: so each worker the pool knows,
        now or while it shuts down, is terminated, and killed if it outlives that.
        A worker ended while it was writing a result leaves half a message in the
        result pipe, which the pool's thread would wait to read for good (this
        process holds the pipe's writing end too, so no end of file comes): once
        the workers are gone, that end is closed."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        workers = getattr(pool, "_processes", None)  # the pool's own dict: its thread may still add to it
        workers = workers if workers is not None else {}
        results = getattr(pool, "_result_queue", None)  # (shutdown forgets it)
        seen = dict(workers)
        pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + CLOSE_BOUND_S
        while True:
            seen.update(workers)
            alive = [p for p in seen.values() if p.is_alive()]
            if not alive:
                break
            late = time.monotonic() > deadline
            for p in alive:
                p.kill() if late else p.terminate()
            for p in alive:
                p.join(timeout=0.2)
            if late:
                break
        writer = getattr(results, "_writer", None)
        if writer is not None and not any(p.is_alive() for p in seen.values()):
            writer.close()


class _Unreachable(Exception):
    """A --scheduler address that nothing answers at: no such host, or no one listening (no need to wait for Dask)."""


def _probe_scheduler(address: str) -> None:
    """_Unreachable, at once, if a tcp:// or tls:// scheduler's host is unknown or refuses (or does not take) a TCP
    connection; Dask itself would retry for its whole timeout before saying so. Other schemes are left to Dask."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        host, port = parse_host_port(location, 8786)
    except ValueError as exc:
        raise _Unreachable(f"not a scheduler address ({exc})") from None
    if scheme not in ("tcp", "tls"):
        return
    try:
        socket.create_connection((host, port), timeout=SCHEDULER_PROBE_S).close()
    except socket.gaierror as exc:
        raise _Unreachable(f"unknown host {host!r} ({exc.strerror})") from None
    except TimeoutError:
        raise _Unreachable(f"{host}:{port} did not accept a connection within {SCHEDULER_PROBE_S:g} s") from None
    except OSError as exc:
        raise _Unreachable(f"nothing accepts connections at {host}:{port} ({exc.strerror or exc})") from None


SCHEDULER_ANSWER_S = 20.0  # SCHEDULER_TIMEOUT: a peer that accepts TCP and never speaks Dask's protocol is given up on then


def _client_within(distributed, address: str, seconds: float):
    """distributed.Client(address) made in a thread and waited for at most `seconds`, at safe points (a Ctrl-C or SIGTERM
    ends the wait): Dask's own timeout does not cover a peer that accepts the connection and then says nothing."""
    made: dict[str, object] = {}

    def connect() -> None:
        try:
            made["client"] = distributed.Client(address, timeout=SCHEDULER_TIMEOUT)
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
            made["error"] = exc

    thread = threading.Thread(target=connect, name="nxtway-dask-connect", daemon=True)
    with children_deaf_to_ctrl_c():  # the client's threads, started from this one, inherit it; this thread hears Ctrl-C
        thread.start()
    deadline = time.monotonic() + seconds
    while thread.is_alive() and time.monotonic() < deadline:
        thread.join(POLL_S)
        safe_point()
    if "error" in made:
        raise made["error"]  # type: ignore[misc]
    if "client" not in made:
        raise _Unreachable(f"{address} accepted the connection but did not answer as a Dask scheduler within {seconds:g} s")
    return made["client"]


class DaskEngine:
    """The chunks as tasks on a Dask distributed cluster: --scheduler ADDRESS, or a LocalCluster of `workers` processes.

    A chunk whose worker is lost is recomputed by the scheduler; its result is
    taken once, when its future completes.
    """

    name = "dask"
    chunk_max = VECTOR_CHUNK_MAX

    def __init__(self, options: EngineOptions, runner: ChunkRunner = run_vector_chunk):
        self.workers = options.workers
        self.scheduler = options.scheduler
        self._runner = runner
        self._client = None
        self._cluster = None

    def connect(self):
        """The client: connected to --scheduler, or to a new LocalCluster."""
        distributed = require("distributed")
        if self._client is not None:
            return self._client
        multiprocessing.resource_tracker.ensure_running()  # first (see ProcessEngine.run): the workers are spawned
        try:
            if self.scheduler:
                _probe_scheduler(self.scheduler)
                self._client = _client_within(distributed, self.scheduler, SCHEDULER_ANSWER_S)
                self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))
            with children_deaf_to_ctrl_c():  # the LocalCluster's nannies and workers, and the client's threads
                if not self.scheduler:
                    self._cluster = distributed.LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                                             dashboard_address=None, silence_logs=logging.CRITICAL)
                    # (a chunk's failure reaches the sweep through its future; the cluster's own error log, such as a
                    # lost connection after a SIGTERM to the process group, would only print tracebacks)
                    self._client = distributed.Client(self._cluster)
        except _Unreachable as exc:
            raise NxtwayError(f"--scheduler {self.scheduler}: cannot reach the Dask scheduler: {exc}") from None
        except Exception as exc:  # noqa: BLE001 - Dask raises RuntimeError, OSError, TimeoutError and more while it starts
            safe_point()  # a SIGTERM to the process group can end a worker while the cluster starts: that is the interrupt
            self.close()
            if self.scheduler:
                raise NxtwayError(f"--scheduler {self.scheduler}: cannot reach the Dask scheduler: {type(exc).__name__}: {exc}") from None
            raise NxtwayError(f"dask: cannot start a LocalCluster of {self.workers} workers: {type(exc).__name__}: {exc}") from None
        return self._client

    def run(self, spec: SweepSpec, tasks: Iterable[ChunkTask]) -> Iterator[ChunkResult]:
        """Keep IN_FLIGHT_PER_WORKER chunks per worker submitted; yield each as its future completes."""
        distributed = require("distributed")
        client = self.connect()
        todo = iter(tasks)
        pending: set = set()
        token = uuid.uuid4().hex[:12]

        def fill() -> None:
            while len(pending) < IN_FLIGHT_PER_WORKER * self.workers and (task := next(todo, None)) is not None:
                pending.add(client.submit(self._runner, spec, task, pure=False, key=f"sweep-{spec.name}-{token}-chunk-{task.start}"))

        fill()
        while pending:
            try:
                done, _ = distributed.wait(list(pending), timeout=POLL_S, return_when="FIRST_COMPLETED")
            except distributed.TimeoutError:
                done = set()
            safe_point()
            for future in done:
                pending.discard(future)
                try:
                    result = future.result()
                except distributed.KilledWorker as exc:
                    raise NxtwayError(f"dask: a chunk killed its workers again and again, given up: {exc}") from None
                future.release()
                yield result
            fill()

    def close(self) -> None:
        """Close the client (and the LocalCluster it started)."""
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    @property
    def worker_pids(self) -> list[int]:
        """The process ids of the cluster's workers (for tests that kill one)."""
        return list(self.connect().run(os.getpid).values())


# engine name -> factory
ENGINES: dict[str, Callable[[EngineOptions], Engine]] = {
    "vector": functools.partial(ProcessEngine, runner=run_vector_chunk, name="vector", chunk_max=VECTOR_CHUNK_MAX),
    "process": ProcessEngine,
    "dask": DaskEngine,
}
DEFAULT_ENGINE = "vector"


def make_engine(name: str, options: EngineOptions) -> Engine:
    """The engine called `name`; an unknown one is a clear error."""
    if name not in ENGINES:
        raise NxtwayError(f"--engine {name}: unknown engine (known: {', '.join(ENGINES)})")
    if name == "vector" and (reason := ckernel.unavailable_reason()) is not None:
        print(f"nxtway sweep: the C engine cannot be had here ({reason}): running --engine process over the reference code",
              file=sys.stderr)
        name = "process"
    return ENGINES[name](options)


def chunk_tasks(spec: SweepSpec, chunk: int, logs: str, log_dir: str | None) -> Iterator[ChunkTask]:
    """The sweep's members in chunks of `chunk`, made as they are asked for."""
    for start in range(0, spec.members, chunk):
        yield ChunkTask(start, min(start + chunk, spec.members), logs, log_dir)


def default_chunk(members: int, workers: int, chunk_max: int = SINGLE_RUN_CHUNK_MAX) -> int:
    """The default --chunk: single runs about 4 chunks per worker (at most 64 members); vector batches of at most `chunk_max`,
    in a whole number of equal chunks per worker."""
    if chunk_max <= SINGLE_RUN_CHUNK_MAX:
        return max(1, min(chunk_max, -(-members // (4 * workers))))
    chunks = workers * -(-members // (workers * chunk_max))
    return max(1, -(-members // chunks))
