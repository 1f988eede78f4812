"""The session rules of docs/protocol.md, written once for every transport.

HostSession and DeviceSession implement HostLink and DeviceLink (hil/link.py):
the handshake and its retries, sequence numbers with their lost / duplicate /
out_of_order / late accounting, the lockstep re-send of the last answer, STOP
three times and the drain after it, the fault queue. A transport subclasses
one of them and supplies only framing: how a frame is encoded, sent and
received, and what a received frame means (one of the events below), the way
python-can's BusABC keeps the shared behaviour and leaves a backend its
_recv_internal and send.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from core.records import ActuatorCommand, Fault, SensorSample
from hil.link import (
    HANDSHAKE_RETRY_S,
    MAX_WAIT_S,
    PROTOCOL_VERSION,
    SEQ_MODULO,
    STOP_DRAIN_MAX_S,
    STOP_DRAIN_QUIET_S,
    STOP_REPEATS,
    Capability,
    DeviceInfo,
    FaultCode,
    LinkError,
    StopRequested,
    TimingMode,
)

SESSION_COUNTERS = ("frames_tx", "unexpected", "lost", "duplicate", "out_of_order", "late", "retransmits", "faults_dropped")
MAX_PENDING_FAULTS = 64  # nobody polling: keep the newest this many, count the rest in faults_dropped
REFUSALS = (FaultCode.UNSUPPORTED_VERSION, FaultCode.UNSUPPORTED_MODE)

Wire = TypeVar("Wire")  # a transport's encoded frame(s), kept to be sent again byte for byte


@dataclass(frozen=True, slots=True)
class Welcome:
    """The device's answer to HELLO (HELLO_ACK, or ANSWER with its DEVICE_ID text), before the host checks it."""

    version: int
    mode: int
    capabilities: int
    device_id: str


@dataclass(frozen=True, slots=True)
class Sample:
    """A whole sensor sample; `seq` as on the wire (modulo the transport's SEQ_WIRE_MODULO)."""

    seq: int
    sample: SensorSample


@dataclass(frozen=True, slots=True)
class Hello:
    """A host's greeting; `nonce` tells sessions apart where the transport has one (CAN), else None."""

    version: int
    mode: int
    nonce: int | None = None


@dataclass(frozen=True, slots=True)
class Answer:
    """An actuator frame; `seq` as on the wire, of the sample it answers."""

    seq: int
    command: ActuatorCommand


class Stop:
    """The host's STOP."""


STOP = Stop()
HANDLED = object()  # a frame the transport took in itself (a part of a sample, a counted drop): nothing to act on


def seq_ahead(new: int, old: int, modulo: int) -> int:
    """new - old on the sequence circle of `modulo`, in -modulo/2 .. modulo/2 - 1 (docs/protocol.md, 'Sequence numbers')."""
    half = modulo // 2
    return (new - old + half) % modulo - half


class _End(Generic[Wire]):
    """What both ends share: a name, the counters, the transport's send and receive."""

    COUNTERS: tuple[str, ...] = SESSION_COUNTERS
    SEQ_WIRE_MODULO = SEQ_MODULO

    def __init__(self, name: str):
        self.name = name
        self._counters: dict[str, int] = dict.fromkeys(self.COUNTERS, 0)
        self._in_session = False

    def _transmit(self, wire: Wire) -> None:
        """Send encoded frame(s), counting them in frames_tx; LinkError if the link is gone."""
        raise NotImplementedError

    def _recv_frame(self, deadline: float) -> Any:
        """The next frame that passed the transport's integrity checks, or None at `deadline` (time.monotonic)."""
        raise NotImplementedError

    def stats(self) -> dict[str, int]:
        """The counters (see docs/protocol.md, 'Error handling' and '## CAN')."""
        return dict(self._counters)


class HostSession(_End[Wire]):
    """HostLink's rules; a transport supplies _transmit, _recv_frame and the _encode/_decode hooks."""

    def __init__(self, name: str):
        super().__init__(name)
        self._last_seq: int | None = None
        self._answer: tuple[int, Wire] | None = None
        self._faults: list[Fault] = []
        self._resend_answer_on_timeout = False  # lockstep with a device that does not re-send (capability bit 3 clear)

    def _begin_handshake(self, mode: TimingMode) -> None:
        """Called before the first HELLO: reset the transport's own session state."""

    def _encode_hello(self, mode: TimingMode) -> Wire:
        raise NotImplementedError

    def _encode_actuator(self, seq: int, command: ActuatorCommand) -> Wire:
        raise NotImplementedError

    def _encode_stop(self) -> Wire:
        raise NotImplementedError

    def _flush(self) -> None:
        """Wait until what was sent has left (serial lines)."""

    def _welcome(self, frame: Any) -> Welcome | object | None:
        """The device's answer if `frame` completes it, HANDLED if `frame` is a part of it, else None."""
        raise NotImplementedError

    def _decode(self, frame: Any) -> Sample | Fault | object | None:
        """What a received frame means in a session: a Sample, a Fault, HANDLED, or None (unexpected)."""
        raise NotImplementedError

    def handshake(self, mode: TimingMode, timeout_s: float) -> DeviceInfo:
        """Send HELLO every 100 ms until the device answers; LinkError if it refuses, answers wrong or stays silent."""
        deadline = time.monotonic() + timeout_s
        self._in_session, self._last_seq, self._answer = False, None, None
        self._resend_answer_on_timeout = False
        self._begin_handshake(mode)
        next_hello = 0.0
        while (now := time.monotonic()) < deadline:
            if now >= next_hello:
                self._transmit(self._encode_hello(mode))
                next_hello = now + HANDSHAKE_RETRY_S
            frame = self._recv_frame(min(deadline, next_hello))
            if frame is None:
                continue
            got = self._welcome(frame)
            if isinstance(got, Welcome):
                return self._check_welcome(got, mode)
            if got is HANDLED:
                continue
            event = self._decode(frame)
            if isinstance(event, Fault):
                if event.code in REFUSALS:
                    raise LinkError(f"{self.name}: device refused the session: {FaultCode(event.code).name} "
                                    f"(fault {event.code}: {event.detail})")
                self._push_fault(event)
            elif event is not HANDLED:
                self._counters["unexpected"] += 1
        faults = "; ".join(f"fault {f.code}: {f.detail}" for f in self._faults)
        raise LinkError(f"{self.name}: no answer from a device within {timeout_s:g} s (is the device running on the other end?)"
                        + (f"; it reported {faults}" if faults else ""))

    def _check_welcome(self, w: Welcome, mode: TimingMode) -> DeviceInfo:
        if w.version != PROTOCOL_VERSION or w.mode != mode:
            raise LinkError(f"{self.name}: device answered version {w.version} mode {w.mode}, "
                            f"expected version {PROTOCOL_VERSION} mode {int(mode)}")
        if not w.capabilities & MODE_CAPABILITY[mode]:
            raise LinkError(f"{self.name}: device acknowledged {mode.name.lower()} mode but its capabilities "
                            f"0x{w.capabilities:04x} do not include it (bit {MODE_CAPABILITY[mode].bit_length() - 1})")
        self._in_session = True
        self._resend_answer_on_timeout = mode == TimingMode.LOCKSTEP and not w.capabilities & Capability.LOCKSTEP_RESEND
        return DeviceInfo(w.version, w.device_id, w.capabilities, TimingMode(w.mode))

    def recv_sensor(self, timeout_s: float) -> tuple[int, SensorSample] | None:
        """The next whole sample newer than the last one taken, or None on timeout; re-sends the answer to a repeat.

        Lockstep with a device that does not re-send (capability bit 3 clear): a wait of `timeout_s` > 0 that
        brought no new sample re-sends the latest answer itself (docs/protocol.md, 'Capabilities'), since
        the device would wait for a lost answer for good; the device drops it if it already had it.
        """
        deadline = time.monotonic() + timeout_s
        while (frame := self._recv_frame(deadline)) is not None:
            event = self._decode(frame)
            if isinstance(event, Sample) and self._in_session:
                taken = self._take(event)
                if taken is not None:
                    return taken
            elif isinstance(event, Fault):
                self._push_fault(event)
            elif event is not HANDLED:
                self._counters["unexpected"] += 1
        if self._resend_answer_on_timeout and timeout_s > 0 and self._in_session and self._answer is not None:
            self._transmit(self._answer[1])  # byte for byte, as for a re-sent sample
            self._counters["retransmits"] += 1
        return None

    def _advance(self, wire_seq: int) -> int | None:
        """Sample `wire_seq`'s step from the last sample (None for the first); a sample ahead (step > 0) becomes the last."""
        if self._last_seq is None:
            self._last_seq = wire_seq
            return None
        d = seq_ahead(wire_seq, self._last_seq % self.SEQ_WIRE_MODULO, self.SEQ_WIRE_MODULO)
        if d > 0:
            self._last_seq = (self._last_seq + d) % SEQ_MODULO
        return d

    def _take(self, s: Sample) -> tuple[int, SensorSample] | None:
        counters = self._counters
        d = self._advance(s.seq)
        if d is None:
            return self._last_seq, s.sample
        if d > 0:
            counters["lost"] += d - 1
            return self._last_seq, s.sample
        if d < 0:
            counters["out_of_order"] += 1
            return None
        counters["duplicate"] += 1
        if self._answer is not None and self._answer[0] == self._last_seq:
            self._transmit(self._answer[1])  # byte for byte: the device may have missed it
            counters["retransmits"] += 1
        return None

    def _drained(self, s: Sample) -> None:
        """A sample that came after STOP: neither taken nor answered, but a repeat still counts in `duplicate`, as its
        re-send counted in the device's `resends` (the sample sent after the last answer, re-sent until STOP arrived)."""
        if self._advance(s.seq) == 0:
            self._counters["duplicate"] += 1

    def send_actuator(self, seq: int, command: ActuatorCommand) -> None:
        """Answer sample `seq`; the answer is kept to re-send if the device re-sends that sample."""
        wire = self._encode_actuator(seq, command)
        self._transmit(wire)
        self._answer = (seq, wire)

    def send_stop(self) -> None:
        """Send STOP three times (it has no answer), then take in what was still in flight so the counters are complete."""
        wire = self._encode_stop()
        self._transmit(wire)  # a failure here means the device is gone without its STOP: the caller hears of it
        self._in_session = False
        try:
            for _ in range(STOP_REPEATS - 1):
                self._transmit(wire)  # the same frame: a device that already stopped drops the repeats
            self._flush()
            now = time.monotonic()
            quiet_until, give_up = now + STOP_DRAIN_QUIET_S, now + STOP_DRAIN_MAX_S
            while (frame := self._recv_frame(min(quiet_until, give_up))) is not None:
                quiet_until = time.monotonic() + STOP_DRAIN_QUIET_S
                event = self._decode(frame)
                if isinstance(event, Fault):
                    self._push_fault(event)
                elif isinstance(event, Sample):
                    self._drained(event)
        except LinkError:
            pass  # the device took the first STOP and closed its end, as it may

    def poll_faults(self) -> list[Fault]:
        """Fault reports received since the last call."""
        faults, self._faults = self._faults, []
        return faults

    def _push_fault(self, fault: Fault) -> None:
        if len(self._faults) >= MAX_PENDING_FAULTS:
            del self._faults[0]
            self._counters["faults_dropped"] += 1
        self._faults.append(fault)


MODE_CAPABILITY = {TimingMode.REALTIME: Capability.REALTIME, TimingMode.LOCKSTEP: Capability.LOCKSTEP}


def check_hello(hello: Hello, info: DeviceInfo) -> TimingMode | Fault:
    """The timing mode a HELLO opens with this device, or the refusal to send back (docs/protocol.md, 'Session')."""
    if hello.version != info.protocol_version:
        return Fault.report(FaultCode.UNSUPPORTED_VERSION, f"host speaks version {hello.version}, device {info.protocol_version}")
    if hello.mode not in (0, 1) or not info.capabilities & MODE_CAPABILITY[TimingMode(hello.mode)]:
        name = TimingMode(hello.mode).name.lower() if hello.mode in (0, 1) else str(hello.mode)
        return Fault.report(FaultCode.UNSUPPORTED_MODE, f"timing mode {name} not supported")
    return TimingMode(hello.mode)


class DeviceSession(_End[Wire]):
    """DeviceLink's rules; a transport supplies _transmit, _recv_frame, send_fault and the _encode/_decode hooks."""

    def __init__(self, name: str):
        super().__init__(name)
        self._welcome_wire: Wire | None = None
        self._mode: TimingMode | None = None
        self._pending_hello: Hello | None = None
        self._opening: Hello | None = None  # the HELLO that opened this session
        self._awaited: int | None = None  # the full seq of the latest sample sent
        self._answered = False  # the answer to it was taken
        self._acted = False  # an answer was taken in this session

    def _encode_welcome(self, info: DeviceInfo, mode: TimingMode, hello: Hello) -> Wire:
        """The answer to `hello` (sent now, and again for a repeat of it)."""
        raise NotImplementedError

    def _encode_sample(self, seq: int, sample: SensorSample) -> Wire:
        raise NotImplementedError

    def _decode(self, frame: Any) -> Hello | Answer | Stop | object | None:
        """What a received frame means: Hello, Answer, STOP, HANDLED, or None (unexpected)."""
        raise NotImplementedError

    def _session_opened(self) -> None:
        """Called once a HELLO was answered."""

    def _same_session(self, hello: Hello) -> bool:
        """Whether `hello` repeats the one that opened this session: the identical HELLO (version and mode), before any
        answer was taken (docs/protocol.md, 'Session'); any other HELLO opens a new session (or is refused)."""
        return not self._acted and hello == self._opening

    def send_fault(self, fault: Fault) -> None:
        """Report a fault to the host."""
        raise NotImplementedError

    def wait_handshake(self, info: DeviceInfo, timeout_s: float) -> TimingMode:
        """Wait for a HELLO this device can serve (math.inf: forever), answer it, return the mode asked for."""
        deadline = time.monotonic() + timeout_s if math.isfinite(timeout_s) else math.inf
        self._in_session = False
        not_ready_sent = False
        while True:
            hello, self._pending_hello = self._pending_hello, None
            if hello is None:
                frame = self._recv_frame(min(deadline, time.monotonic() + MAX_WAIT_S))
                if frame is None:
                    if time.monotonic() >= deadline:
                        raise LinkError(f"{self.name}: no host said HELLO within {timeout_s:g} s")
                    continue
                event = self._decode(frame)
                if not isinstance(event, Hello):
                    if event is not HANDLED:
                        self._counters["unexpected"] += 1
                    if isinstance(event, Answer) and not not_ready_sent:
                        not_ready_sent = True
                        self.send_fault(Fault.report(FaultCode.NOT_READY, "ACTUATOR outside a session"))
                    continue
                hello = event
            mode = check_hello(hello, info)
            if isinstance(mode, Fault):
                self.send_fault(mode)
                continue
            self._mode, self._awaited, self._answered, self._acted = mode, None, False, False
            self._opening = hello
            self._welcome_wire = self._encode_welcome(info, mode, hello)
            self._transmit(self._welcome_wire)
            self._in_session = True
            self._session_opened()
            return mode

    def send_sensor(self, seq: int, sample: SensorSample) -> None:
        """Send sample `seq` (a re-send of the same seq is byte-identical); from now on only its answer is taken."""
        self._transmit(self._encode_sample(seq, sample))
        if seq != self._awaited:
            self._awaited, self._answered = seq, False

    def recv_actuator(self, timeout_s: float) -> tuple[int, ActuatorCommand] | None:
        """The answer to the latest sample (once), or None on timeout; StopRequested on STOP or a new session's HELLO."""
        deadline = time.monotonic() + timeout_s
        counters = self._counters
        while (frame := self._recv_frame(deadline)) is not None:
            event = self._decode(frame)
            if isinstance(event, Answer):
                taken = self._take(event)
                if taken is not None:
                    return taken
            elif event is STOP:
                raise StopRequested("the host sent STOP")
            elif isinstance(event, Hello):
                if not self._same_session(event):
                    self._pending_hello = event  # the next wait_handshake answers it
                    raise StopRequested("the host opened a new session")
                if self._acted:
                    counters["unexpected"] += 1
                else:
                    self._transmit(self._welcome_wire)  # our answer may have been lost
            elif event is not HANDLED:
                counters["unexpected"] += 1
        return None

    def _take(self, a: Answer) -> tuple[int, ActuatorCommand] | None:
        counters = self._counters
        if self._awaited is None:
            counters["out_of_order"] += 1  # no sample sent yet: it answers one never sent
            return None
        d = seq_ahead(a.seq, self._awaited % self.SEQ_WIRE_MODULO, self.SEQ_WIRE_MODULO)
        if d == 0 and not self._answered:
            self._answered = self._acted = True
            return self._awaited, a.command
        counters["duplicate" if d == 0 else "late" if d < 0 else "out_of_order"] += 1
        return None
