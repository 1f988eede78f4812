"""A serial-line CAN adapter that goes away is reported with the reason pyserial gave, not only python-can's summary."""

from __future__ import annotations

import os
import time
import tty

import can
import pytest
import serial

from hil.can_bus import CanBus, _with_cause, open_bus
from hil.link import LinkError

pytestmark = pytest.mark.e2e


def test_a_vanished_slcan_line_is_reported_with_its_reason():
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = os.ttyname(slave)
    bus = CanBus(f"slcan:{path}", open_bus(f"slcan:{path}"))
    try:
        os.close(slave)
        os.close(master)  # the adapter is unplugged: its line hangs up
        with pytest.raises(LinkError) as err:
            bus.recv(time.monotonic() + 5)
        text = str(err.value)
        assert text.startswith(f"CAN receive failed on slcan:{path}: ") and text.endswith("(the adapter or the line went away?)")
        assert "Input/output error" in text or "returned no data" in text
    finally:
        bus.shutdown()


def test_python_cans_summary_keeps_the_cause_it_wrapped():
    """python-can wraps pyserial's error in "Could not read from serial device"; the message says what pyserial said too."""
    try:
        try:
            raise serial.SerialException("device reports readiness to read but returned no data")
        except serial.SerialException as cause:
            raise can.CanOperationError("Could not read from serial device") from cause
    except can.CanOperationError as exc:
        assert _with_cause(exc) == "Could not read from serial device: device reports readiness to read but returned no data"
    assert _with_cause(can.CanOperationError("bus off")) == "bus off"
