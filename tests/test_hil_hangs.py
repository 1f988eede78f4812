"""Nothing hangs: a frozen or killed peer never blocks the other end past its documented timeout (docs/protocol.md, 'Link full').

Real processes on real pseudo-terminals. A frozen bridge (SIGSTOP) stops
reading the pty, which fills: the device's writes must not block its 4 ms
loop (frames are dropped and counted as tx_dropped), and it ends on its 5 s
host-silent rule, motors off. A frozen device leaves the bridge without
samples: it ends on its 2 s link-lost rule with a finished log. A killed
bridge (SIGKILL) hangs the pty up: the device ends at once and says its
motors are off.
"""

from __future__ import annotations

import os
import select
import signal
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.link import HOST_SILENT_TICKS, LINK_LOST_S, SESSION_TIMEOUT_S
from hil_testing.device_log import session_end
from hil_testing.harness import DeviceProcess, bridge_result, start_bridge, start_device, wait_until_logging
from logs.reader import LogReader

pytestmark = pytest.mark.realtime

MARGIN_S = 10.0  # generous: a loaded machine may be slow to schedule the survivor, never this slow
STARTED_BYTES = 20_000  # the device wrote this much since its log header: at least 200 samples (28 bytes) of a running session
LOG_HEADER_MIN_BYTES = 1000  # a device's log starts with some 14 kB of metadata, written when the log is opened
START_BOUND_S = 60.0


def written_bytes(pid: int) -> int:
    """What process `pid` has written so far (/proc/PID/io), 0 before it exists."""
    try:
        for line in Path(f"/proc/{pid}/io").read_text().splitlines():
            if line.startswith("wchar:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def log_opened(device: DeviceProcess) -> int:
    """Wait until a device started with --out has written its log's header (before any session); what it has written then."""
    deadline = time.monotonic() + START_BOUND_S
    while (written := written_bytes(device.proc.pid)) < LOG_HEADER_MIN_BYTES:
        assert time.monotonic() < deadline and device.proc.poll() is None, "the device never opened its log"
        time.sleep(0.01)
    return written


def wait_until_running(device: DeviceProcess, before: int) -> None:
    """Wait (an event, with a generous bound) until the device has sent a few hundred samples since it wrote `before` bytes."""
    deadline = time.monotonic() + START_BOUND_S
    while written_bytes(device.proc.pid) < before + STARTED_BYTES:
        assert device.proc.poll() is None, "the device ended before the session ran"
        assert time.monotonic() < deadline, "the session never started"
        time.sleep(0.01)


def assert_finished_log(path: Path) -> dict:
    """The log is finished: mcap's own reader reads it whole, and it has its result record."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        sum(1 for _ in reader.iter_messages())
    with LogReader(path) as r:
        return r.metadata()["nxtway.result"]


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_frozen_host_does_not_hang_the_device(tmp_path, mode):
    device = start_device("--mode", mode, "--out", str(tmp_path / "device.mcap"))
    bridge = start_bridge(device.port, "--out", str(tmp_path / "hil.mcap"), "--mode", mode, "--duration", "120")
    try:
        wait_until_logging(tmp_path / "hil.mcap", bridge)  # the host is running ticks: it answers the device
        os.kill(bridge.pid, signal.SIGSTOP)
        frozen_at = time.monotonic()
        rc, result = device.result(timeout_s=SESSION_TIMEOUT_S + MARGIN_S)
        took_s = time.monotonic() - frozen_at
    finally:
        os.kill(bridge.pid, signal.SIGCONT)
        bridge.kill()
        bridge.communicate()
    assert rc == 1 and result["ended"] == f"host silent for {SESSION_TIMEOUT_S:g} s: motors off", result
    assert SESSION_TIMEOUT_S - 0.5 < took_s < SESSION_TIMEOUT_S + MARGIN_S
    stats = result["stats"]
    if mode == "realtime":  # 5 s of 28-byte samples is far more than a pty holds: the link filled, frames were dropped
        assert stats["tx_dropped"] > 0 and stats["ticks"] >= 1000
    assert assert_finished_log(tmp_path / "device.mcap")["ended"] == result["ended"]
    # The freeze caused exactly one HOST_SILENT, after the host's last answer, and the motors stayed off from there on.
    # (A real-time host on a loaded machine may also miss 3 ticks while it runs, answered again afterwards: a real
    # HOST_SILENT each, reported and counted, but not the freeze's; the log tells them apart.)
    end = session_end(tmp_path / "device.mcap")
    assert end.last_answer_tick > 0 and len(end.host_silent_after) == 1 and end.nonzero_after == 0, end
    if mode == "realtime":
        assert end.host_silent_after[0] >= end.last_answer_tick + HOST_SILENT_TICKS, end  # 3 ticks without an answer first
    assert stats["host_silent_events"] == end.host_silent_total >= 1, (stats, end)


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_frozen_device_ends_the_bridge_on_its_link_lost_timeout(tmp_path, mode):
    device = start_device("--mode", mode)
    log = tmp_path / "hil.mcap"
    bridge = start_bridge(device.port, "--out", str(log), "--mode", mode, "--duration", "120")
    try:
        wait_until_running(device, written_bytes(device.proc.pid))
        os.kill(device.proc.pid, signal.SIGSTOP)
        frozen_at = time.monotonic()
        rc, result, err = bridge_result(bridge, timeout_s=LINK_LOST_S + MARGIN_S)
        took_s = time.monotonic() - frozen_at
    finally:
        os.kill(device.proc.pid, signal.SIGCONT)
        device.proc.kill()
        device.proc.communicate()
    assert rc == 3, err
    assert result["ended"].startswith(f"link lost: no valid sensor frame for {LINK_LOST_S:g} s"), result["ended"]
    assert "the log" in err and "is complete up to there" in err
    assert LINK_LOST_S - 0.5 < took_s < LINK_LOST_S + MARGIN_S
    assert assert_finished_log(log)["ended"] == result["ended"]


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_killed_host_leaves_the_device_saying_its_motors_are_off(tmp_path, mode):
    device = start_device("--mode", mode, "--out", str(tmp_path / "device.mcap"))
    before = log_opened(device)
    bridge = start_bridge(device.port, "--out", str(tmp_path / "hil.mcap"), "--mode", mode, "--duration", "120")
    try:
        wait_until_running(device, before)
        bridge.kill()
        killed_at = time.monotonic()
        rc, result = device.result(timeout_s=SESSION_TIMEOUT_S + MARGIN_S)
        took_s = time.monotonic() - killed_at
    finally:
        bridge.communicate()
    assert rc == 1 and result["ended"].startswith("link lost: ") and result["ended"].endswith(": motors off"), result
    assert took_s < SESSION_TIMEOUT_S  # the hang-up ends it at once, well before host silence would
    assert assert_finished_log(tmp_path / "device.mcap")["ended"] == result["ended"]


def test_writes_to_a_full_pty_return_at_once_and_never_cut_a_frame():
    from hil import serial_protocol as sp
    from hil.serial_port import BytePort, open_serial

    master, slave = os.openpty()
    import tty

    tty.setraw(master)
    tty.setraw(slave)
    port = BytePort(open_serial(f"fd://{master}"), "test pty")
    frame = sp.encode(sp.FaultFrame(1, "x" * 40))
    try:
        accepted = dropped = 0
        t0 = time.monotonic()
        while dropped < 50:  # nobody reads the slave: the pty fills up
            if port.write(frame):
                accepted += 1
            else:
                dropped += 1
        assert time.monotonic() - t0 < 1.0 and accepted > 10
        received = b""
        deadline = time.monotonic() + START_BOUND_S
        while port._backlog or select.select((slave,), (), (), 0.2)[0]:  # read what came; the backlog follows as room frees
            assert time.monotonic() < deadline, "the backlog never drained"
            if select.select((slave,), (), (), 0.2)[0]:
                received += os.read(slave, 65536)
            port.flush(0.0)
        frames = list(sp.StreamDecoder().feed(received))
        assert len(frames) == accepted and all(isinstance(f, sp.FaultFrame) and f.detail == "x" * 40 for f in frames)
    finally:
        port.close()
        os.close(slave)
        os.close(master)
