"""A --scheduler that accepts TCP and never speaks Dask's protocol (issue 32, probe S3): the sweep gives up after the
documented 20 s with one line, exit 2, and a Ctrl-C or SIGTERM ends the wait at once (exit 130)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parent.parent
SWEEP = ROOT / "sweeps" / "gain_robustness.toml"


class SilentPeer:
    """A TCP listener on loopback that accepts every connection and never sends a byte."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.conns: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        self.sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                self.conns.append(self.sock.accept()[0])
            except (TimeoutError, OSError):
                continue

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.fixture
def silent_peer():
    peer = SilentPeer()
    yield peer
    peer.close()


def _start(peer: SilentPeer, tmp_path: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen([sys.executable, "-m", "nxtway.cli", "sweep", str(SWEEP), "--members", "2", "--engine", "dask",
                             "--scheduler", f"tcp://127.0.0.1:{peer.port}", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.mark.realtime
def test_a_scheduler_that_never_answers_is_given_up_on_after_20_s(silent_peer, tmp_path):
    t0 = time.monotonic()
    proc = _start(silent_peer, tmp_path)
    out, err = proc.communicate(timeout=120)
    took = time.monotonic() - t0
    assert proc.returncode == 2, err
    assert "did not answer as a Dask scheduler within 20 s" in err and len(err.strip().splitlines()) == 1, err
    assert 20 <= took < 90 and silent_peer.conns  # it did connect, and waited the documented time (a loaded machine adds)
    assert not (tmp_path / "out").exists()  # nothing written before the engine was reached


@pytest.mark.e2e
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_the_wait_for_a_silent_scheduler_at_once(silent_peer, tmp_path, sig):
    proc = _start(silent_peer, tmp_path)
    deadline = time.monotonic() + 60
    while not silent_peer.conns and time.monotonic() < deadline:  # the sweep is waiting for the scheduler's answer
        time.sleep(0.05)
    assert silent_peer.conns, proc.communicate()
    time.sleep(0.5)
    sent = time.monotonic()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "nxtway sweep: interrupted" in err, (proc.returncode, err)
    assert time.monotonic() - sent < 15  # at once, not after the 20 s
