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
