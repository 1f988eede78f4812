"""End-to-end protection of CAN frames in the spirit of AUTOSAR E2E Profile 1/11.

Every frame of the nxtway CAN protocol carries a CRC-8 (SAE J1850) in byte 0
and an 8-bit rolling counter in byte 1. The CRC covers the message's 16-bit
data ID (low byte, then high byte, never sent) followed by bytes 1..7, so a
frame that arrives under the wrong CAN ID fails its check as surely as one
whose data was corrupted. The counter tells lost, repeated and stale frames
apart (see `classify_counter`).
"""

from __future__ import annotations

import enum

CRC8_POLY = 0x1D  # SAE J1850: x^8 + x^4 + x^3 + x^2 + 1
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF
COUNTER_MODULO = 256


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table(CRC8_POLY)


def crc8_sae_j1850(data: bytes, crc: int = CRC8_INIT) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF, not reflected); check value of b'123456789' is 0x4B."""
    table = _TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


def frame_crc(data_id: int, frame: bytes | bytearray) -> int:
    """The E2E CRC of an 8-byte frame: CRC-8 over data ID (low, high) and frame bytes 1..7."""
    table = _TABLE
    crc = table[CRC8_INIT ^ (data_id & 0xFF)]
    crc = table[crc ^ (data_id >> 8)]
    for i in range(1, len(frame)):
        crc = table[crc ^ frame[i]]
    return crc ^ CRC8_XOR_OUT


def crc_ok(data_id: int, frame: bytes | bytearray) -> bool:
    """True when byte 0 of `frame` is the E2E CRC of the rest under `data_id`."""
    return frame[0] == frame_crc(data_id, frame)


class CounterCheck(enum.Enum):
    """How a received counter relates to the last accepted one (AUTOSAR E2E check status)."""

    OK = "ok"  # the next one
    OK_SOME_LOST = "lost"  # newer, with frames missing in between
    REPEATED = "duplicate"  # the same as the last accepted
    STALE = "stale"  # older than the last accepted (a delayed or replayed frame)


def classify_counter(last: int, received: int, modulo: int = COUNTER_MODULO) -> tuple[CounterCheck, int]:
    """Compare a received rolling counter with the last accepted one; returns (status, frames lost).

    A difference of 1 .. modulo/2 - 1 is a newer frame (difference - 1 were lost),
    0 a repeat and anything else an older frame, which is never acted upon.
    """
    delta = (received - last) % modulo
    if delta == 1:
        return CounterCheck.OK, 0
    if delta == 0:
        return CounterCheck.REPEATED, 0
    if delta < modulo // 2:
        return CounterCheck.OK_SOME_LOST, delta - 1
    return CounterCheck.STALE, 0
