"""After its STOP the host drains the link: the device's repeats of its last sample count in `duplicate`, as they count
in the device's `resends` (docs/protocol.md), so the two ends agree however late the STOP reached the device."""

from __future__ import annotations

import os
import select
import threading
import time
import tty

import pytest

from core.records import ActuatorCommand, SensorSample
from hil import serial_protocol as sp
from hil.link import PROTOCOL_VERSION, Capability, TimingMode
from hil.serial_link import open_host_link

pytestmark = pytest.mark.e2e

WAIT_S = 10.0


def _read_until(fd: int, decoder: sp.StreamDecoder, kind: type) -> list:
    """Frames read from `fd` until one of type `kind` came (AssertionError after WAIT_S)."""
    got: list = []
    deadline = time.monotonic() + WAIT_S
    while not any(isinstance(f, kind) for f in got):
        assert time.monotonic() < deadline, f"no {kind.__name__} within {WAIT_S:g} s (got {got})"
        if select.select([fd], [], [], 0.05)[0]:
            got += decoder.feed(os.read(fd, 4096))
    return got


def _in_thread(fn):
    out: dict = {}
    t = threading.Thread(target=lambda: out.setdefault("value", fn()), daemon=True)
    t.start()
    return t, out


def test_repeats_of_the_last_sample_drained_after_stop_count_as_duplicates():
    master, slave = os.openpty()
    tty.setraw(master)
    host = open_host_link(os.ttyname(slave))
    try:
        decoder = sp.StreamDecoder()
        shake, _ = _in_thread(lambda: host.handshake(TimingMode.LOCKSTEP, WAIT_S))
        _read_until(master, decoder, sp.Hello)
        caps = Capability.LOCKSTEP | Capability.LOCKSTEP_RESEND | Capability.FAULT_REPORTS
        os.write(master, sp.encode(sp.HelloAck(PROTOCOL_VERSION, int(TimingMode.LOCKSTEP), int(caps), "drain-test")))
        shake.join(WAIT_S)
        sample = SensorSample(0, 512, 0, 0, 8000, 0)
        os.write(master, sp.encode(sp.SensorFrame(0, sample)))
        assert host.recv_sensor(WAIT_S) == (0, sample)
        host.send_actuator(0, ActuatorCommand(0, 0, 0))
        _read_until(master, decoder, sp.ActuatorFrame)
        stop, _ = _in_thread(host.send_stop)
        _read_until(master, decoder, sp.StopFrame)
        # the sample after the last answer and two re-sends of it, all reaching the host only after its STOP
        os.write(master, sp.encode(sp.SensorFrame(1, sample)) * 3)
        stop.join(WAIT_S)
        assert not stop.is_alive()
        stats = host.stats()
        assert stats["duplicate"] == 2 and stats["retransmits"] == 0  # counted, and nothing answered after the STOP
        assert stats["lost"] == stats["out_of_order"] == stats["unexpected"] == 0
    finally:
        host.close()
        os.close(master)
        os.close(slave)
