"""hil_testing.fault_injector counts what reaches the link: the test suite's exact fault accounting rests on it."""

from __future__ import annotations

import socket
import time

from hil.serial_protocol import StopFrame, encode
from hil_testing.fault_injector import FaultInjector, FaultPlan


def _relay(plan: FaultPlan):
    host, host_end = socket.socketpair()
    device, device_end = socket.socketpair()
    injector = FaultInjector(host_end.fileno(), device_end.fileno(), plan).start()
    return injector, host, device, (host, host_end, device, device_end)


def _close(sockets) -> None:
    for s in sockets:
        s.close()


def test_a_delayed_corruption_still_held_when_the_relay_stops_is_not_counted():
    injector, host, _device, sockets = _relay(FaultPlan(corrupt=1.0, delay=1.0, delay_s=60.0, seed=3))
    try:
        host.sendall(encode(StopFrame()))
        deadline = time.monotonic() + 10
        while injector.counts["to_device"]["delayed"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        injector.stop()
        assert injector.counts["to_device"]["delayed"] == 1
        assert injector.counts["to_device"]["corrupted"] == 0  # it never reached the device
    finally:
        _close(sockets)


def test_a_corruption_delivered_after_the_hosts_stop_is_counted_apart():
    """A frame delayed past the STOP that follows it reaches a device that has ended its session: it cannot be counted there."""
    injector, host, device, sockets = _relay(FaultPlan(corrupt=1.0, delay=1.0, delay_s=0.3, seed=3))
    try:
        first = encode(StopFrame())
        host.sendall(first)  # corrupted and delayed: the injector's plan does it to every frame
        deadline = time.monotonic() + 10
        while injector.counts["to_device"]["delayed"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        injector.plan = FaultPlan(seed=3)  # from here frames pass untouched: the STOP goes on at once
        host.sendall(encode(StopFrame()))
        got = b""
        device.settimeout(10)
        while got.count(b"\x00") < 2:
            got += device.recv(4096)
        injector.stop()
        c = injector.counts["to_device"]
        assert c["corrupted"] == 0 and c["corrupted_after_stop"] == 1, c
        assert got.endswith(b"\x00") and got.split(b"\x00")[0] + b"\x00" == first  # the untouched STOP came first
    finally:
        _close(sockets)
