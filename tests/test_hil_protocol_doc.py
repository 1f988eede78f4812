"""docs/protocol.md against the codec: the layout tables and every worked hex example."""

from __future__ import annotations

import re
import struct
from pathlib import Path

from cobs import cobs

from core.records import ActuatorCommand, SensorSample
from hil import serial_protocol as sp

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
TYPE_NAMES = {"uint8": "B", "int8": "b", "uint16": "H", "int16": "h", "uint32": "I", "int32": "i"}


def _section(title: str) -> str:
    start = DOC.index(f"### {title}")
    end = DOC.find("\n### ", start + 4)
    return DOC[start:end]


def _table_rows(section: str) -> list[list[str]]:
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in section.splitlines() if line.startswith("| ")]
    return [r for r in rows[1:] if not set(r[0]) <= {"-"}]


def _parse_example(line: str):
    """'NAME k=v k=v ...' (a text value, always last, may hold spaces) -> the frame it describes."""
    name, _, rest = line.partition(" ")
    kv: dict[str, str] = {}
    for m in re.finditer(r"(\w+)=(.*?)(?= \w+=|$)", rest):
        kv[m.group(1)] = m.group(2)
    ints = {k: int(v) for k, v in kv.items() if re.fullmatch(r"-?\d+", v)}
    if name == "HELLO":
        return sp.Hello(ints["version"], ints["mode"])
    if name == "HELLO_ACK":
        return sp.HelloAck(ints["version"], ints["mode"], ints["capabilities"], kv["device_id"])
    if name == "SENSOR":
        return sp.SensorFrame(ints["seq"], SensorSample(**{f.name: ints[f.name] for f in SensorSample.FIELDS}))
    if name == "ACTUATOR":
        return sp.ActuatorFrame(ints["seq"], ActuatorCommand(**{f.name: ints[f.name] for f in ActuatorCommand.FIELDS}))
    if name == "STOP":
        return sp.StopFrame()
    if name == "FAULT":
        return sp.FaultFrame(ints["code"], kv["detail"])
    raise AssertionError(f"unknown example frame {name}")


def _examples():
    blocks = re.findall(r"```\nframe: (.*?)\nbody: +(.*?)\nwire: +(.*?)\n```", DOC)
    return [(_parse_example(f), bytes.fromhex(b), bytes.fromhex(w)) for f, b, w in blocks]


def test_every_frame_type_has_an_example_and_they_match_the_codec():
    examples = _examples()
    assert {type(f) for f, _, _ in examples} == {sp.Hello, sp.HelloAck, sp.SensorFrame, sp.ActuatorFrame, sp.StopFrame, sp.FaultFrame}
    for frame, body, wire in examples:
        assert sp.encode_body(frame) == body, frame
        assert sp.encode(frame) == wire, frame
        assert cobs.decode(wire[:-1]) == body
        assert sp.StreamDecoder().feed(wire) == [frame]


def test_sensor_and_actuator_tables_match_the_derived_layouts():
    for title, layout in (("SENSOR (0x82)", sp.SENSOR_LAYOUT), ("ACTUATOR (0x02)", sp.ACTUATOR_LAYOUT)):
        rows = _table_rows(_section(title))
        rows = [r for r in rows if len(r) == 7]
        assert [r[3] for r in rows] == [f.name for f in layout], title
        for row, f in zip(rows, layout):
            assert int(row[0]) == f.offset and TYPE_NAMES[row[2]] == f.code, row
            assert int(row[1]) == struct.calcsize("<" + f.code), row
            lo, hi = (int(x) for x in row[5].split(".."))
            assert (lo, hi) == (f.lo, f.hi), row


def test_frame_type_table_matches_the_codes_and_payload_sizes():
    rows = _table_rows(_section("Frame types"))
    table = {r[1]: (int(r[0], 16), r[3]) for r in rows}
    assert {n: c for n, (c, _) in table.items()} == {t.name: int(t) for t in sp.FrameType}
    assert table["SENSOR"][1] == str(sp.SENSOR_PAYLOAD_BYTES)
    assert table["ACTUATOR"][1] == str(sp.ACTUATOR_PAYLOAD_BYTES)
    assert f"at most **{sp.MAX_ENCODED_BYTES} bytes**" in DOC


def test_fault_codes_and_status_bits_match():
    from core.records import StatusFlag

    faults = {int(r[0]): r[1] for r in _table_rows(_section("FAULT (0x83)")) if r[0].isdigit() and len(r) == 3}
    assert faults == {int(c): c.name for c in sp.FaultCode if c < 0x100}
    bits = {int(r[1], 16): r[2] for r in _table_rows(_section("SENSOR (0x82)")) if r[0].isdigit() and len(r) == 4}
    assert bits == {int(f): f.name for f in StatusFlag if f}


def test_every_physical_signal_has_a_row_in_signals_and_axes():
    rows = {r[0].strip("`") for r in _table_rows(_section("Signals and axes"))}
    physical = {"gyro_adc", "battery_mv", "pwm_l", "pwm_r", "mode"}
    names = set()
    for row in rows:
        names.update(n.strip().strip("`") for n in row.split(","))
    assert physical | {"enc_l_deg", "enc_r_deg"} <= names
    assert names <= set(SensorSample._NAMES) | set(ActuatorCommand._NAMES)


def test_the_protocol_version_the_document_states_is_the_codes():
    from hil.link import PROTOCOL_VERSION

    assert f"Protocol version: **{PROTOCOL_VERSION}**" in DOC
    assert f"| protocol version the host speaks ({PROTOCOL_VERSION}) |" in DOC


def test_the_timeouts_the_document_states_are_the_codes():
    from hil import link

    stated = {
        f"re-sends SENSOR `k` unchanged (byte for byte), and keeps\ndoing so every {link.LOCKSTEP_RESEND_S * 1000:g} ms",
        f"accepts no ACTUATOR for **{link.SESSION_TIMEOUT_S:g} s**",
        f"SENSOR frame for **{link.LINK_LOST_S:g} s** (by default)",
        f"no accepted ACTUATOR for {link.HOST_SILENT_TICKS} ticks (real-time) or {link.LOCKSTEP_HOST_SILENT_S * 1000:g} ms (lockstep)",
    }
    for text in stated:
        assert text in DOC, text
