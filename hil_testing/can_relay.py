"""A fault-injecting relay between two python-can buses: drop, repeat, corrupt or black out CAN frames.

The host and the device sit on two different buses (e.g. virtual:x-host and
virtual:x-dev) and the relay forwards every frame through a policy, one
thread per direction. Policies decide per frame from its content and a
seeded numpy Generator, so a run's faults are reproducible.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import can
import numpy as np

from hil.can_protocol import STOP

Policy = Callable[[can.Message], list[can.Message]]


def forward(msg: can.Message) -> list[can.Message]:
    """Pass the frame unchanged."""
    return [msg]


def with_data(msg: can.Message, data: bytes) -> can.Message:
    """A copy of classic frame `msg` carrying `data`."""
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=msg.is_extended_id)


class RandomFaults:
    """Drops, corrupts (one flipped bit) or repeats each frame with the given probabilities, from a seeded generator."""

    def __init__(self, seed: int, drop: float = 0.0, corrupt: float = 0.0, duplicate: float = 0.0):
        if not 0 <= drop + corrupt + duplicate <= 1:
            raise ValueError("fault probabilities must add up to at most 1")
        self.rng = np.random.default_rng(seed)
        self.drop, self.corrupt, self.duplicate = drop, corrupt, duplicate
        self.counts = {"forwarded": 0, "dropped": 0, "corrupted": 0, "duplicated": 0}

    def __call__(self, msg: can.Message) -> list[can.Message]:
        """The frames to forward in place of `msg`."""
        u = self.rng.random()
        if u < self.drop:
            self.counts["dropped"] += 1
            return []
        if u < self.drop + self.corrupt and msg.dlc:
            bit = int(self.rng.integers(0, 8 * msg.dlc))
            data = bytearray(msg.data)
            data[bit // 8] ^= 1 << (bit % 8)
            self.counts["corrupted"] += 1
            return [with_data(msg, bytes(data))]
        if u < self.drop + self.corrupt + self.duplicate:
            self.counts["duplicated"] += 1
            return [msg, msg]
        self.counts["forwarded"] += 1
        return [msg]


def until_stop(to_host: Policy, to_device: Policy) -> tuple[Policy, Policy]:
    """The two directions' policies for every frame up to the host's first STOP (seen going to the device), then every
    frame unchanged both ways.

    A device that took the first STOP ends its session and reads none of the
    repeats, and the host's drain after its STOP ends once the link is quiet: a
    fault done after the STOP could be counted by a policy and by no link, and
    an exact count would depend on timing.
    """
    stopped = False

    def host_bound(msg: can.Message) -> list[can.Message]:
        return [msg] if stopped else to_host(msg)

    def device_bound(msg: can.Message) -> list[can.Message]:
        nonlocal stopped
        if stopped:
            return [msg]
        stopped = msg.arbitration_id == STOP.can_id
        return to_device(msg)
    return host_bound, device_bound


class Blackout:
    """Forwards frames until `after` matching frames have passed, then drops the next `count` matching ones."""

    def __init__(self, match: Callable[[can.Message], bool], after: int, count: int):
        self.match, self.after, self.count = match, after, count
        self.seen = 0
        self.dropped = 0

    def __call__(self, msg: can.Message) -> list[can.Message]:
        """The frames to forward in place of `msg`."""
        if not self.match(msg):
            return [msg]
        self.seen += 1
        if self.seen > self.after and self.dropped < self.count:
            self.dropped += 1
            return []
        return [msg]


class CanRelay:
    """Joins two python-can buses through per-direction policies; `close` stops the threads and the buses."""

    def __init__(self, host_side: can.BusABC, device_side: can.BusABC, to_host: Policy = forward, to_device: Policy = forward):
        self.host_side, self.device_side = host_side, device_side
        self.to_host, self.to_device = to_host, to_device
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, args=(device_side, host_side, "to_host"), daemon=True),
                         threading.Thread(target=self._run, args=(host_side, device_side, "to_device"), daemon=True)]
        for t in self._threads:
            t.start()

    @classmethod
    def virtual(cls, name: str, to_host: Policy = forward, to_device: Policy = forward) -> CanRelay:
        """A relay between the virtual channels `name`-host and `name`-dev."""
        return cls(can.Bus(interface="virtual", channel=f"{name}-host"), can.Bus(interface="virtual", channel=f"{name}-dev"),
                   to_host, to_device)

    def _run(self, src: can.BusABC, dst: can.BusABC, direction: str) -> None:
        while not self._stop.is_set():
            msg = src.recv(0.02)
            if msg is not None:
                for out in getattr(self, direction)(msg):
                    dst.send(out)

    def close(self) -> None:
        """Stop relaying and shut both buses down."""
        self._stop.set()
        for t in self._threads:
            t.join(10)  # bounded: a thread stuck in a bus call is a daemon, and must not hang the test suite
        self.host_side.shutdown()
        self.device_side.shutdown()
