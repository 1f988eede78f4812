"""hil_testing's fault injector and CAN relay policies count what reaches the link: the test suite's exact fault accounting rests on them."""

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


def test_nothing_reaches_the_device_after_the_hosts_stop():
    """A frame delayed past the STOP that follows it is held back: the device, ending its session, might or might not
    have decoded it, and its rejection count could not be checked exactly."""
    injector, host, device, sockets = _relay(FaultPlan(corrupt=1.0, delay=1.0, delay_s=0.3, seed=3))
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


def test_can_faults_end_at_the_hosts_first_stop():
    """until_stop: the policy acts on every frame up to and including the first STOP, on none after it."""
    import can

    from hil.can_protocol import ACTUATOR, STOP
    from hil_testing.can_relay import RandomFaults, until_stop

    faults = RandomFaults(5, drop=1.0)
    policy = until_stop(faults)
    frame = lambda message: can.Message(arbitration_id=message.can_id, data=bytes(8), is_extended_id=False)  # noqa: E731
    assert policy(frame(ACTUATOR)) == [] and policy(frame(STOP)) == []  # dropped, the first STOP too
    after = [frame(STOP), frame(ACTUATOR)]
    assert [policy(m) for m in after] == [[m] for m in after] and faults.counts["dropped"] == 2
