"""The CAN session nonce is 32 bits (protocol version 2): a new session that shares the running one's low 8 bits is new."""

from __future__ import annotations

import itertools
import threading

import pytest

from core.records import ActuatorCommand, SensorSample
from hil import can_link
from hil.can_link import CanDeviceLink, CanHostLink
from hil.link import PROTOCOL_VERSION, DeviceInfo, StopRequested, TimingMode
from hil.session import Hello
from hil_testing.can_relay import CanRelay

INFO = DeviceInfo(PROTOCOL_VERSION, "nxtway-emu", 0x0F, TimingMode.LOCKSTEP)
_names = itertools.count()


@pytest.fixture
def link(monkeypatch):
    """(host, device, nonces): the host draws its nonces from the list `nonces`, in order."""
    nonces: list[int] = []
    monkeypatch.setattr(can_link.secrets, "randbits", lambda bits: nonces.pop(0))
    name = f"nonce{next(_names)}"
    relay = CanRelay.virtual(name)
    host, device = CanHostLink(f"virtual:{name}-host"), CanDeviceLink(f"virtual:{name}-dev")
    yield host, device, nonces
    host.close(), device.close(), relay.close()


def _open(host: CanHostLink, device: CanDeviceLink) -> None:
    t = threading.Thread(target=device.wait_handshake, args=(INFO, 2.0))
    t.start()
    assert host.handshake(TimingMode.LOCKSTEP, 2.0) == INFO
    t.join()


def test_a_new_session_with_the_running_sessions_low_8_bits_is_a_new_session(link):
    host, device, nonces = link
    nonces.extend([0x1234_565A, 0x0000_005A])  # version 1 sent only the low byte: 0x5a both times, a "repeat"
    _open(host, device)
    device.send_sensor(0, SensorSample(0, 600, 0, 0, 8200, 0))
    assert host.recv_sensor(1.0) is not None
    host.send_actuator(0, ActuatorCommand(0, 0, 1))
    assert device.recv_actuator(1.0) is not None
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("info", host.handshake(TimingMode.LOCKSTEP, 2.0)))
    t.start()
    with pytest.raises(StopRequested, match="new session"):
        device.recv_actuator(2.0)
    assert device.wait_handshake(INFO, 2.0) is TimingMode.LOCKSTEP
    t.join()
    assert result["info"] == INFO and device.stats()["unexpected"] == 0


def test_a_repeated_hello_is_told_by_all_32_bits(link):
    host, device, nonces = link
    nonces.append(0xFFFF_FF01)
    _open(host, device)
    assert device._same_session(Hello(PROTOCOL_VERSION, 1, 0xFFFF_FF01))
    assert not device._same_session(Hello(PROTOCOL_VERSION, 1, 0x0000_0001))


def test_the_host_draws_32_bit_nonces():
    host = CanHostLink(f"virtual:nonce-draw{next(_names)}")
    try:
        drawn = set()
        for _ in range(32):
            host._begin_handshake(TimingMode.LOCKSTEP)
            drawn.add(host._nonce)
        assert len(drawn) == 32 and max(drawn) >= 2**24  # 32 draws all below 2**24 would happen 1 in 2**256
    finally:
        host.close()
