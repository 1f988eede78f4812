"""sweep.engines.ProcessEngine.close(): a worker ended while it was writing a result does not leave the sweep waiting at exit.

A chunk's result goes back to the pool through one pipe. When Ctrl-C ends the
workers, one may be cut off half way through writing a result; the pool's own
thread (which the interpreter joins when it exits) then waited for the rest of
that message for good, since this process holds the pipe's writing end too.
Seen as `nxtway sweep` hanging after it printed "interrupted".
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent('''
    import gc, multiprocessing.queues, os, struct, sys, threading, time
    from pathlib import Path

    from sweep.engines import EngineOptions, ProcessEngine

    FLAG = Path(sys.argv[1])


    def half_a_result(spec, task):
        """In the worker: the start of a result message (its length says 1 MB, 100 bytes follow), then nothing more."""
        queue = next(o for o in gc.get_objects() if type(o) is multiprocessing.queues.SimpleQueue)
        with queue._wlock:
            os.write(queue._writer.fileno(), struct.pack("!i", 1_000_000) + b"x" * 100)
            FLAG.write_text("written")
            time.sleep(3600)


    if __name__ == "__main__":
        engine = ProcessEngine(EngineOptions(1, None), runner=half_a_result)
        results = engine.run(None, iter(["the one chunk"]))
        def wait_for_results():
            try:
                next(results, None)
            except Exception:  # the pool's "a worker process died", once close() has ended it
                pass

        threading.Thread(target=wait_for_results, daemon=True).start()
        deadline = time.monotonic() + 120
        while not FLAG.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert FLAG.exists(), "the worker never wrote"
        engine.close()
        print("closed", flush=True)
''')


def test_a_worker_ended_half_way_through_a_result_does_not_hang_the_exit(tmp_path):
    script = tmp_path / "half_result.py"
    script.write_text(SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "flag")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=90)  # the worker is ended within CLOSE_BOUND_S; the exit must follow at once
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        out, err = proc.communicate()
        raise AssertionError(f"the process did not exit after close(): {out!r} {err[-2000:]!r}") from None
    assert proc.returncode == 0 and out == "closed\n", (proc.returncode, out, err[-2000:])


def _group(pgid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-g", str(pgid)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


@pytest.mark.parametrize("engine", ["process", "vector"])
def test_no_process_of_a_sweep_outlives_its_main_process_killed(tmp_path, engine):
    """Issue 32, probe M11: after `kill -KILL` of a sweep's main process its fork server, workers and resource tracker
    were alive a minute later; the fork server now dies with it (and the workers with the fork server)."""
    import signal
    import time

    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sweep", str(ROOT / "sweeps" / "gain_robustness.toml"), "--members",
                             "100000", "--engine", engine, "--workers", "2", "--out", str(tmp_path / "out")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(_group(proc.pid)) < 5 and proc.poll() is None:  # main, tracker, server, 2 workers
            time.sleep(0.1)
        assert len(_group(proc.pid)) >= 5, _group(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and _group(proc.pid):
            time.sleep(0.1)
        assert _group(proc.pid) == []
    finally:
        for pid in _group(proc.pid):
            os.kill(pid, signal.SIGKILL)
