"""A fault injector for the serial link: relays frames between two file descriptors, dropping, corrupting,
delaying and duplicating them as a seeded plan says, and blacking the link out for a while.

It splits each direction's byte stream at the 0x00 delimiters, so it acts on
whole frames; every action is counted, so a test can check that the link's
own counters account for exactly what was done to it. A corrupted frame is
counted when it is written (a delayed one still held when the relay stops
never reached the link). Once the host's STOP has reached the device, nothing
more goes to it: a frame delayed past the STOP is held back and counted as
after_stop. Delivered, the device might or might not decode it before it ends
its session (it decodes whatever one read returned), and the exact count of
what it rejected would depend on timing. Towards the host, which drains the
link after its STOP until it has been quiet for 100 ms, the frames still
delayed go on at the STOP and later ones pass untouched, so everything
counted reaches the host while it still reads.
"""

from __future__ import annotations

import errno
import heapq
import os
import select
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from hil.serial_protocol import SensorFrame, StopFrame, StreamDecoder

DIRECTIONS = ("to_host", "to_device")
ACTIONS = ("frames", "dropped", "corrupted", "duplicated", "delayed", "blackout_dropped", "after_stop")


@dataclass(frozen=True)
class FaultPlan:
    """Per-frame probabilities of each fault (both directions), and an optional blackout window."""

    drop: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.03
    blackout_after_frames: int | None = None  # the blackout starts at this device -> host frame
    blackout_s: float = 0.0
    seed: int = 1


@dataclass
class _Direction:
    src: int
    dst: int
    name: str
    buf: bytearray = field(default_factory=bytearray)
    open: bool = True


class FaultInjector:
    """Relays between `host_fd` (towards the bridge) and `device_fd` (towards the device) until stopped."""

    def __init__(self, host_fd: int, device_fd: int, plan: FaultPlan):
        self.plan = plan
        self.counts = {d: dict.fromkeys(ACTIONS, 0) for d in DIRECTIONS}
        self._dirs = (_Direction(device_fd, host_fd, "to_host"), _Direction(host_fd, device_fd, "to_device"))
        self._rng = np.random.Generator(np.random.PCG64(plan.seed))
        self._delayed: list[tuple[float, int, _Direction, bytes, bool]] = []  # (due, order, direction, bytes, corrupted)
        self._stop_sent = False  # the host's STOP has been written to the device
        self._order = 0
        self._blackout_until: float | None = None
        self._last_sensor_seq: int | None = None  # of the SENSOR frames delivered to the host (tracked in a plan with a blackout)
        self.last_sample_before_blackout: int | None = None  # the seq of the last SENSOR the host got before the blackout
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> FaultInjector:
        """Relay in a background thread."""
        self._thread = threading.Thread(target=self.run, name="fault-injector", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop relaying and wait for the thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)

    def run(self) -> None:
        """The relay loop."""
        while not self._stop.is_set():
            now = time.monotonic()
            while self._delayed and self._delayed[0][0] <= now:
                _, _, d, data, corrupted = heapq.heappop(self._delayed)
                self._deliver(d, data, corrupted)
            timeout = 0.05 if not self._delayed else max(0.0, min(0.05, self._delayed[0][0] - now))
            fds = [d.src for d in self._dirs if d.open]
            if not fds:
                return
            ready, _, _ = select.select(fds, [], [], timeout)
            for d in self._dirs:
                if d.src in ready:
                    self._pump(d)

    def _pump(self, d: _Direction) -> None:
        try:
            data = os.read(d.src, 4096)
        except OSError as exc:
            if exc.errno == errno.EIO:  # the far end closed its side
                d.open = False
                return
            raise
        if not data:
            d.open = False
            return
        d.buf += data
        while (end := d.buf.find(0)) >= 0:
            frame = bytes(d.buf[: end + 1])
            del d.buf[: end + 1]
            self._relay(d, frame)

    def _relay(self, d: _Direction, frame: bytes) -> None:
        if len(frame) == 1:  # a lone delimiter: pass it on, it is not a frame
            self._write(d.dst, frame)
            return
        c = self.counts[d.name]
        c["frames"] += 1
        if self._stop_sent:  # the session is over: what the host drains after its STOP goes on as it came
            self._deliver(d, frame, False)
            return
        p = self.plan
        now = time.monotonic()
        if d.name == "to_host" and p.blackout_after_frames is not None and c["frames"] == p.blackout_after_frames:
            self._blackout_until = now + p.blackout_s
            self.last_sample_before_blackout = self._last_sensor_seq
        if self._blackout_until is not None and now < self._blackout_until:
            c["blackout_dropped"] += 1
            return
        u = self._rng.random(4)
        if u[0] < p.drop:
            c["dropped"] += 1
            return
        out = frame
        corrupted = u[1] < p.corrupt
        if corrupted:
            out = self._corrupt(frame)
        if u[2] < p.duplicate:
            c["duplicated"] += 1
            out += frame  # the copy is the frame as sent, so each corruption is one rejected frame
        if u[3] < p.delay:
            c["delayed"] += 1
            self._order += 1
            heapq.heappush(self._delayed, (now + p.delay_s, self._order, d, out, corrupted))
            return
        self._deliver(d, out, corrupted)

    def _deliver(self, d: _Direction, data: bytes, corrupted: bool) -> None:
        """Write a frame (with its duplicate) on, counting a corruption now that it reaches the link, and noting a STOP
        the device can read (whether it was delayed or not); after that STOP, nothing more goes to the device."""
        if d.name == "to_device" and self._stop_sent:
            self.counts[d.name]["after_stop"] += 1
            return
        if corrupted:
            self.counts[d.name]["corrupted"] += 1
        self._write(d.dst, data)
        if d.name == "to_device" and not self._stop_sent:
            self._stop_sent = _is_stop(data)
            if self._stop_sent:
                self._deliver_held_for_the_host()
        elif d.name == "to_host" and self.plan.blackout_after_frames is not None and self._blackout_until is None:
            seqs = [f.seq for f in StreamDecoder().feed(data) if isinstance(f, SensorFrame)]
            self._last_sensor_seq = seqs[-1] if seqs else self._last_sensor_seq

    def _deliver_held_for_the_host(self) -> None:
        """At the host's STOP, the frames still delayed on their way to it go on now, while it drains the link."""
        held = [entry for entry in self._delayed if entry[2].name == "to_host"]
        self._delayed = [entry for entry in self._delayed if entry[2].name != "to_host"]
        heapq.heapify(self._delayed)
        for _, _, d, data, corrupted in sorted(held):
            self._deliver(d, data, corrupted)

    def _corrupt(self, frame: bytes) -> bytes:
        """One byte before the delimiter replaced by another non-zero value (so the frame stays one frame)."""
        out = bytearray(frame)
        i = int(self._rng.integers(0, len(out) - 1))
        value = int(self._rng.integers(1, 256))
        out[i] = value if value != out[i] else value % 255 + 1
        return bytes(out)

    @staticmethod
    def _write(fd: int, data: bytes) -> None:
        try:
            os.write(fd, data)
        except OSError:
            pass  # the far end is gone; the link's own error handling reports that


def _is_stop(frame: bytes) -> bool:
    """Whether whole encoded frames (their delimiters included) hold a valid STOP."""
    return any(isinstance(f, StopFrame) for f in StreamDecoder().feed(frame))
