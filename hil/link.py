"""The transport-agnostic link interfaces that the HIL bridge and the device emulator use.

The session layer (hil/session.py: HostSession, DeviceSession) implements
them once; a serial link (hil/serial_link.py, COBS + CRC frames) and a CAN
link (hil/can_link.py, python-can + E2E-protected frames) supply only the
framing, so the bridge's HAL and the device loop (hil/link_hal.py,
hil/device.py) never know which wire they run on. Payloads are the shared
records of core.records.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Protocol

from core.errors import NxtwayError
from core.records import ActuatorCommand, Fault, SensorSample

PROTOCOL_VERSION = 2  # 2: the CAN session nonce is 32 bits (1: 8 bits); the serial frames are unchanged
SEQ_MODULO = 2**32  # sample sequence numbers, 0, 1, 2, ... per session (CAN sends the low 16 bits)

# Timing rules of docs/protocol.md ('Timing'), shared by every transport.
HANDSHAKE_RETRY_S = 0.1  # the host repeats HELLO this often until answered
LOCKSTEP_RESEND_S = 0.02  # lockstep device: re-send the unanswered sample after this long
LOCKSTEP_STALE_S = 0.1  # lockstep host: a tick with no fresh sample for this long is stale
REALTIME_LEAD_US = 300  # realtime host: wake this long before each sample is due
REALTIME_STALE_US = 2000  # realtime host: a sample this late after it was due makes the tick stale
REALTIME_FOLLOW_NS = 2_000  # realtime host: follows the device's clock at most this much a tick (500 ppm)
HOST_SILENT_TICKS = 3  # realtime device: motors off after this many ticks with no valid answer
LOCKSTEP_HOST_SILENT_S = 0.5  # lockstep device: motors off after this long with no valid answer
SESSION_TIMEOUT_S = 5.0  # device: end the session after this long with no valid frame from the host
LINK_LOST_S = 2.0  # host (default): end the run after this long with no valid sensor frame
STOP_REPEATS = 3  # STOP has no answer: the host sends it this many times
STOP_DRAIN_QUIET_S = 0.1  # after STOP, the host reads until the link was quiet this long (longer than a lockstep re-send)
STOP_DRAIN_MAX_S = 0.5
MAX_WAIT_S = 1.0  # the longest single wait on a port or bus, so that an infinite deadline works on every transport

# Little-endian integer types a wire field may have, smallest first: (struct code, lo, hi).
INT_CODES = (("B", 0, 2**8 - 1), ("b", -(2**7), 2**7 - 1), ("H", 0, 2**16 - 1), ("h", -(2**15), 2**15 - 1),
             ("I", 0, 2**32 - 1), ("i", -(2**31), 2**31 - 1), ("Q", 0, 2**64 - 1), ("q", -(2**63), 2**63 - 1))
INT_CODE_RANGES = {code: (lo, hi) for code, lo, hi in INT_CODES}


def int_code(lo: int, hi: int, max_bytes: int = 8) -> str:
    """The smallest integer struct code (at most `max_bytes` wide) that holds lo..hi; TypeError if none does."""
    for code, clo, chi in INT_CODES:
        if clo <= lo and hi <= chi and struct.calcsize("<" + code) <= max_bytes:
            return code
    raise TypeError(f"range {lo}..{hi} does not fit {8 * max_bytes} bits")


class TimingMode(enum.IntEnum):
    """How the device's clock relates to the frames (docs/protocol.md, 'Timing')."""

    REALTIME = 0  # the device samples every 4 ms on its own clock
    LOCKSTEP = 1  # the device advances exactly one 4 ms step per actuator frame


class Capability(enum.IntFlag):
    """Capability bits a device announces in its handshake answer (the same on every transport)."""

    NONE = 0
    REALTIME = 1
    LOCKSTEP = 2
    FAULT_REPORTS = 4
    LOCKSTEP_RESEND = 8


class FaultCode(enum.IntEnum):
    """Codes of the device's fault reports; the host's own link faults use 0x100 and up (never on the wire)."""

    HOST_SILENT = 1
    UNSUPPORTED_VERSION = 2
    UNSUPPORTED_MODE = 3
    SENSOR_HARDWARE = 4
    MOTOR_HARDWARE = 5
    NOT_READY = 6
    LINK_STALE = 0x100
    LINK_RESTORED = 0x101
    LINK_LOST = 0x102


def next_seq(seq: int) -> int:
    """The sequence number after `seq` (modulo 2**32, as docs/protocol.md says)."""
    return (seq + 1) % SEQ_MODULO


class LinkError(NxtwayError):
    """The link cannot be used: the port/bus vanished, or the peer broke the protocol."""


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """What the device says of itself in the handshake."""

    protocol_version: int
    device_id: str
    capabilities: int
    timing_mode: TimingMode


class HostLink(Protocol):
    """The bridge's (host's) end of the link."""

    def handshake(self, mode: TimingMode, timeout_s: float) -> DeviceInfo:
        """Greet the device, agree the timing mode, return its identity; LinkError if it does not answer."""
        ...

    def recv_sensor(self, timeout_s: float) -> tuple[int, SensorSample] | None:
        """The next valid, in-sequence sensor frame as (seq, sample), or None on timeout."""
        ...

    def send_actuator(self, seq: int, command: ActuatorCommand) -> None:
        """Answer the sensor frame `seq` with the PWM duties and mode."""
        ...

    def send_stop(self) -> None:
        """Tell the device to stop its motors and end the run (safe state)."""
        ...

    def poll_faults(self) -> list[Fault]:
        """Fault reports received since the last call."""
        ...

    def stats(self) -> dict[str, int]:
        """Counters: frames_tx, frames_rx, crc_errors, malformed, lost, duplicate, out_of_order, ..."""
        ...

    def close(self) -> None:
        """Release the port/bus; safe to call twice."""
        ...


class DeviceLink(Protocol):
    """The device's (emulator's) end of the link."""

    def wait_handshake(self, info: DeviceInfo, timeout_s: float) -> TimingMode:
        """Wait for the host's greeting, answer with `info`, return the timing mode the host asked for."""
        ...

    def send_sensor(self, seq: int, sample: SensorSample) -> None:
        """Send one sensor sample with its sequence number."""
        ...

    def recv_actuator(self, timeout_s: float) -> tuple[int, ActuatorCommand] | None:
        """The next valid actuator frame as (seq of the sample it answers, command), or None on timeout.

        Raises StopRequested when the host sent a stop command.
        """
        ...

    def send_fault(self, fault: Fault) -> None:
        """Report a fault to the host."""
        ...

    def stats(self) -> dict[str, int]:
        """The same counters as HostLink.stats."""
        ...

    def close(self) -> None:
        """Release the port/bus; safe to call twice."""
        ...


class StopRequested(Exception):
    """Raised on the device side when the host sent a stop command."""
