"""Start the device emulator and the bridge as separate processes over real pseudo-terminals (tests, bench).

The device creates its pty (`nxtway device --serial pty`) and prints the
slave path; the bridge opens that path with pyserial. With a FaultPlan, a
FaultInjector sits between them on a second pty pair.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil_testing.fault_injector import FaultInjector, FaultPlan
from logs.log_file import partial_path

LOGGING_BYTES = 100_000  # a log's header, schemas and metadata are some 16 kB: past this, chunks of ticks were written
START_BOUND_S = 60.0  # a loaded machine may take seconds to get a new process to its loop, never this long

NXTWAY = [sys.executable, "-m", "nxtway.cli"]


@dataclass
class DeviceProcess:
    """A running `nxtway device` and the path of the pty it serves (with a descriptor on it held, if asked for)."""

    proc: subprocess.Popen
    port: str
    held_fd: int = -1

    def release_port(self) -> None:
        """Close the descriptor start_device(hold_port=True) keeps on the pty; safe to call twice."""
        if self.held_fd >= 0:
            os.close(self.held_fd)
            self.held_fd = -1

    def result(self, timeout_s: float = 30.0) -> tuple[int, dict[str, Any]]:
        """Wait for the process; (exit code, its --json statistics)."""
        out, _ = self.proc.communicate(timeout=timeout_s)
        return self.proc.returncode, _last_json(out)


def pinned_to(cpus: set[int] | None) -> Callable[[], None] | None:
    """A Popen preexec_fn that pins the child to `cpus` (None: no pinning), as `taskset` would."""
    if cpus is None:
        return None
    return lambda: os.sched_setaffinity(0, cpus)


LINE_BOUND_S = 60.0  # a child's first line: seconds at most, even on a loaded machine; a bound, so a hung child fails the test


def readline_within(proc: subprocess.Popen, stream, timeout_s: float = LINE_BOUND_S):
    """One line from a pipe of child `proc`; AssertionError (and the child killed) if none came within `timeout_s`.

    A plain readline() on a child that hangs without writing would hang the test suite for good.
    """
    box: list = []
    reader = threading.Thread(target=lambda: box.append(stream.readline()), name="readline-within", daemon=True)
    reader.start()
    reader.join(timeout_s)
    if reader.is_alive():
        proc.kill()
        reader.join(5)
        raise AssertionError(f"no line from the child (pid {proc.pid}) within {timeout_s:g} s")
    return box[0]


def start_device(*extra: str, env: dict[str, str] | None = None, cpus: set[int] | None = None,
                 hold_port: bool = False) -> DeviceProcess:
    """`nxtway device --serial pty --json` in a new process (pinned to `cpus` if given); returns once its pty exists.

    With hold_port, a descriptor on the pty's slave is opened at once and kept until release_port(): while it is
    open the pty's number stays taken, even if the device dies before the bridge opened the path. Without it,
    a device killed that early frees the number, the next pty made on the machine (another test's, another
    session's) gets the same /dev/pts/N, and a bridge started for the dead device opens and talks to that one.
    A bridge opening the slave of a dead device's held pty fails at once (EIO) instead.
    """
    proc = subprocess.Popen([*NXTWAY, "device", "--serial", "pty", "--json", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, preexec_fn=pinned_to(cpus))
    line = readline_within(proc, proc.stdout)
    if "serial port " not in line:
        proc.kill()
        _, err = proc.communicate()
        raise RuntimeError(f"the device did not start: {line!r} {err}")
    port = line.rsplit("serial port ", 1)[1].strip()
    held = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK) if hold_port else -1  # the device still holds it too
    return DeviceProcess(proc, port, held)


def has_open(pid: int, path: str) -> bool:
    """Whether process `pid` has `path` open (/proc/PID/fd); False once it has ended."""
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}") == path:
                return True
        except OSError:
            continue
    return False


def start_bridge(port: str, *extra: str, cpus: set[int] | None = None) -> subprocess.Popen:
    """`nxtway hil --serial PORT --json ...` in a new process (pinned to `cpus` if given).

    The handshake may take 60 s (a loaded machine can take seconds to get a new device process to its loop);
    a test of the handshake's own timeout passes --handshake-timeout in `extra`, which wins.
    """
    return subprocess.Popen([*NXTWAY, "hil", "--serial", port, "--json", "--handshake-timeout", "60", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=pinned_to(cpus))


def wait_until_logging(log: str | Path, proc: subprocess.Popen, timeout_s: float = START_BOUND_S) -> None:
    """Wait (an event, with a generous bound) until the run writing `log` has logged chunks of ticks: its session is under way,
    the host answering samples. AssertionError if `proc` ended first or the bound passed."""
    partial = partial_path(Path(log))  # the log takes its own name only when finished
    deadline = time.monotonic() + timeout_s
    while not (partial.exists() and partial.stat().st_size > LOGGING_BYTES):
        assert proc.poll() is None, f"the run ended before it logged its ticks (exit {proc.returncode})"
        assert time.monotonic() < deadline, f"the run logged no ticks within {timeout_s:g} s"
        time.sleep(0.01)


def bridge_result(proc: subprocess.Popen, timeout_s: float = 120.0) -> tuple[int, dict[str, Any], str]:
    """Wait for a bridge process; (exit code, its --json result, its stderr)."""
    out, err = proc.communicate(timeout=timeout_s)
    return proc.returncode, _last_json(out), err


def relay(device_port: str, plan: FaultPlan) -> tuple[FaultInjector, str, list[int]]:
    """A FaultInjector between the device's pty and a new pty for the bridge: (injector, bridge's port, fds to close)."""
    device_fd = os.open(device_port, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(device_fd)
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)  # kept open by us, so the master never reads EIO before the bridge opens the slave
    injector = FaultInjector(master, device_fd, plan).start()
    return injector, os.ttyname(slave), [device_fd, master, slave]


def _last_json(text: str) -> dict[str, Any]:
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    return {}
