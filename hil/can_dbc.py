"""Build the DBC description of the nxtway CAN protocol from hil/can_protocol.py's message table.

`python -m hil.can_dbc` rewrites hil/nxtway.dbc; tests/test_can_dbc.py checks
that the shipped file equals what this builds, so the DBC cannot drift from the
codec. Needs cantools (a test dependency), which the links themselves do not.
"""

from __future__ import annotations

import sys
from collections import OrderedDict
from pathlib import Path

from cantools.database import can as cdb
from cantools.database.conversion import BaseConversion

from core.records import Mode
from hil.can_protocol import DEVICE, FRAME_BYTES, HOST, MESSAGES, MessageDef, Signal
from hil.link import TimingMode

DBC_PATH = Path(__file__).with_name("nxtway.dbc")

_CHOICES = {
    ("ACTUATOR", "mode"): OrderedDict((m.value, m.name) for m in Mode),
    ("HELLO", "timing_mode"): OrderedDict((m.value, m.name) for m in TimingMode),
    ("ANSWER", "timing_mode"): OrderedDict((m.value, m.name) for m in TimingMode),
}


def _signal(msg: MessageDef, sig: Signal, receiver: str) -> cdb.Signal:
    choices = _CHOICES.get((msg.name, sig.name))
    return cdb.Signal(sig.name, start=8 * sig.offset, length=sig.bits, byte_order="little_endian", is_signed=sig.signed,
                      conversion=BaseConversion.factory(choices=choices), minimum=sig.lo, maximum=sig.hi,
                      unit=sig.unit or None, comment=sig.doc, receivers=[receiver])


def build_database() -> cdb.Database:
    """The cantools database: one message per MessageDef, with E2E CRC and counter signals in bytes 0 and 1."""
    messages = []
    for msg in MESSAGES:
        receiver = DEVICE if msg.sender == HOST else HOST
        e2e = [cdb.Signal("crc", 0, 8, "little_endian", False, minimum=0, maximum=255, receivers=[receiver],
                          comment=f"E2E CRC-8 SAE J1850 over data ID 0x{msg.data_id:04X} (low, high) and bytes 1..7"),
               cdb.Signal("counter", 8, 8, "little_endian", False, minimum=0, maximum=255, receivers=[receiver],
                          comment="E2E rolling counter")]
        signals = e2e + [_signal(msg, s, receiver) for s in msg.signals]
        messages.append(cdb.Message(msg.can_id, msg.name, FRAME_BYTES, signals, senders=[msg.sender], comment=msg.doc))
    nodes = [cdb.Node(HOST, "the HIL bridge running the firmware"), cdb.Node(DEVICE, "the robot or its emulator")]
    return cdb.Database(messages=messages, nodes=nodes, version="1")


def dbc_text() -> str:
    """The DBC file's text (LF line ends, so that git and the test compare it byte for byte)."""
    return build_database().as_dbc_string().replace("\r\n", "\n")


def main() -> int:
    """Rewrite hil/nxtway.dbc."""
    DBC_PATH.write_text(dbc_text(), newline="")
    print(f"wrote {DBC_PATH}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
