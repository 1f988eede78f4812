"""The "## CAN" section of docs/protocol.md against the code: message table, signal tables, hex examples."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from hil import can_protocol as cp

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
SECTION = DOC.read_text().split("\n## CAN\n", 1)[1]
_TYPES = {"B": "uint8", "b": "int8", "H": "uint16", "h": "int16", "I": "uint32", "i": "int32"}


def signal_row(sig: cp.Signal) -> str:
    last = sig.offset + sig.bits // 8 - 1
    where = str(sig.offset) if last == sig.offset else f"{sig.offset}..{last}"
    return f"| {where} | {_TYPES[sig.code]} | {sig.name} | {sig.unit} | {sig.lo} .. {sig.hi} | {sig.doc} |"


@pytest.mark.parametrize("msg", cp.MESSAGES, ids=lambda m: m.name)
def test_message_table_row(msg):
    direction = "host -> device" if msg.sender == cp.HOST else "device -> host"
    assert f"| 0x{msg.can_id:03X} | {msg.name} | {direction} | 0x{msg.data_id:04X} |" in SECTION


@pytest.mark.parametrize("msg", cp.MESSAGES, ids=lambda m: m.name)
def test_signal_rows(msg):
    for sig in msg.signals:
        assert signal_row(sig) in SECTION, f"{msg.name}.{sig.name}: expected row {signal_row(sig)!r}"


def _examples() -> list[tuple[str, dict[str, str], int, bytes]]:
    found = []
    for m in re.finditer(r"^frame: (\w+)(.*)\n(0x[0-9A-Fa-f]{3})  ((?:[0-9a-f]{2} ?){8})$", SECTION, re.MULTILINE):
        fields = dict(part.split("=", 1) for part in shlex.split(m.group(2)))
        found.append((m.group(1), fields, int(m.group(3), 16), bytes.fromhex(m.group(4))))
    return found


EXAMPLES = _examples()


def test_every_message_has_an_example():
    assert {name for name, *_ in EXAMPLES} == {m.name for m in cp.MESSAGES}


@pytest.mark.parametrize("name, fields, can_id, data", EXAMPLES, ids=[f"{e[0]}-{i}" for i, e in enumerate(EXAMPLES)])
def test_hex_example(name, fields, can_id, data):
    msg = cp.BY_ID[can_id]
    assert msg.name == name
    counter = int(fields.pop("counter"))
    if "text" in fields:
        raw = fields.pop("text").encode()
        values = (int(fields.pop("segment")), *raw.ljust(cp.TEXT_CHARS_PER_FRAME, b"\x00"))
    else:
        values = tuple(int(fields.pop(n)) for n in msg.names)
    assert not fields, f"unknown fields in the example: {fields}"
    assert cp.encode(msg, counter, values) == data
    assert cp.decode(can_id, data) == (msg, counter, values)
