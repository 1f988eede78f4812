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
import tty
from dataclasses import dataclass
from typing import Any, Callable

from hil_testing.fault_injector import FaultInjector, FaultPlan

NXTWAY = [sys.executable, "-m", "nxtway.cli"]


@dataclass
class DeviceProcess:
    """A running `nxtway device` and the path of the pty it serves."""

    proc: subprocess.Popen
    port: str

    def result(self, timeout_s: float = 30.0) -> tuple[int, dict[str, Any]]:
        """Wait for the process; (exit code, its --json statistics)."""
        out, _ = self.proc.communicate(timeout=timeout_s)
        return self.proc.returncode, _last_json(out)


def pinned_to(cpus: set[int] | None) -> Callable[[], None] | None:
    """A Popen preexec_fn that pins the child to `cpus` (None: no pinning), as `taskset` would."""
    if cpus is None:
        return None
    return lambda: os.sched_setaffinity(0, cpus)


def start_device(*extra: str, env: dict[str, str] | None = None, cpus: set[int] | None = None) -> DeviceProcess:
    """`nxtway device --serial pty --json` in a new process (pinned to `cpus` if given); returns once its pty exists."""
    proc = subprocess.Popen([*NXTWAY, "device", "--serial", "pty", "--json", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, preexec_fn=pinned_to(cpus))
    line = proc.stdout.readline()
    if "serial port " not in line:
        proc.kill()
        _, err = proc.communicate()
        raise RuntimeError(f"the device did not start: {line!r} {err}")
    return DeviceProcess(proc, line.rsplit("serial port ", 1)[1].strip())


def start_bridge(port: str, *extra: str, cpus: set[int] | None = None) -> subprocess.Popen:
    """`nxtway hil --serial PORT --json ...` in a new process (pinned to `cpus` if given).

    The handshake may take 60 s (a loaded machine can take seconds to get a new device process to its loop);
    a test of the handshake's own timeout passes --handshake-timeout in `extra`, which wins.
    """
    return subprocess.Popen([*NXTWAY, "hil", "--serial", port, "--json", "--handshake-timeout", "60", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=pinned_to(cpus))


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
