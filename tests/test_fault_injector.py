"""hil_testing's fault injector and CAN relay policies count what reaches the link: the test suite's exact fault accounting rests on them."""

from __future__ import annotations

import socket
import time

import pytest

from core.records import SensorSample
from hil.serial_protocol import SensorFrame, StopFrame, encode
from hil_testing.fault_injector import FaultInjector, FaultPlan

pytestmark = pytest.mark.e2e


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


def test_nothing_reaches_the_device_after_the_hosts_stop():
    """A frame delayed past the STOP that follows it is held back: the device, ending its session, might or might not
    have decoded it, and its rejection count could not be checked exactly."""
    injector, host, device, sockets = _relay(FaultPlan(corrupt=1.0, delay=1.0, delay_s=2.0, seed=3))
    try:
        stop = encode(StopFrame())
        host.sendall(stop)  # corrupted and delayed: the injector's plan does it to every frame
        deadline = time.monotonic() + 10
        while injector.counts["to_device"]["delayed"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        injector.plan = FaultPlan(seed=3)  # from here frames pass untouched: the STOP goes on at once
        host.sendall(encode(StopFrame()))
        deadline = time.monotonic() + 10
        while injector.counts["to_device"]["after_stop"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        host.sendall(encode(StopFrame()))  # a frame sent on after the STOP is held back too
        deadline = time.monotonic() + 10
        while injector.counts["to_device"]["after_stop"] < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        injector.stop()
        c = injector.counts["to_device"]
        assert c["corrupted"] == 0 and c["after_stop"] == 2, c
        device.setblocking(False)
        assert device.recv(4096) == stop  # the untouched STOP, and nothing after it
    finally:
        _close(sockets)



def test_towards_the_host_what_was_held_goes_on_at_the_stop_and_later_frames_pass_untouched():
    """The host drains the link for 100 ms of quiet after its STOP: a frame delayed past that would be counted by the
    injector and read by no one, so at the STOP the held frames go on, and no fault is done after it."""
    injector, host, device, sockets = _relay(FaultPlan(corrupt=1.0, delay=1.0, delay_s=60.0, seed=3))
    try:
        sample = encode(SensorFrame(7, SensorSample(0, 512, 0, 0, 8000, 0)))
        device.sendall(sample)  # corrupted and held for 60 s
        deadline = time.monotonic() + 10
        while injector.counts["to_host"]["delayed"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        injector.plan = FaultPlan(seed=3)
        host.sendall(encode(StopFrame()))  # goes on untouched, and releases the held sample at once
        device.settimeout(10)
        assert device.recv(4096) == encode(StopFrame())
        injector.plan = FaultPlan(corrupt=1.0, seed=3)
        host.settimeout(10)
        got = host.recv(4096)
        assert got.count(b"\x00") == 1 and got != sample  # the held frame, as corrupted when it was held
        device.sendall(sample)  # after the STOP: untouched, whatever the plan says
        got = b""
        while not got.endswith(b"\x00"):
            got += host.recv(4096)
        assert got == sample
        injector.stop()
        assert injector.counts["to_host"]["corrupted"] == 1 and injector.counts["to_host"]["frames"] == 2
    finally:
        injector.stop()
        _close(sockets)

def test_can_faults_end_at_the_hosts_first_stop():
    """until_stop: the policies act on every frame up to and including the host's first STOP, on none after it either way."""
    import can

    from hil.can_protocol import ACTUATOR, SENSOR_A, STOP
    from hil_testing.can_relay import RandomFaults, until_stop

    up, down = RandomFaults(5, drop=1.0), RandomFaults(6, drop=1.0)
    to_host, to_device = until_stop(up, down)
    frame = lambda message: can.Message(arbitration_id=message.can_id, data=bytes(8), is_extended_id=False)  # noqa: E731
    assert to_host(frame(SENSOR_A)) == [] and to_device(frame(ACTUATOR)) == [] and to_device(frame(STOP)) == []
    after = [(to_device, frame(STOP)), (to_device, frame(ACTUATOR)), (to_host, frame(SENSOR_A))]
    assert [policy(m) for policy, m in after] == [[m] for _, m in after]
    assert up.counts["dropped"] == 1 and down.counts["dropped"] == 2
