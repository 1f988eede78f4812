"""The serial codec and stream decoder: round trips, and fuzzing that nothing corrupt gets through."""

from __future__ import annotations

import zlib

from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.records import ActuatorCommand, SensorSample
from hil import serial_protocol as sp

U32 = st.integers(0, 2**32 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)
samples = st.builds(SensorSample, U32, st.integers(0, 1023), I32, I32, st.integers(0, 65535), st.integers(0, 255))
commands = st.builds(ActuatorCommand, st.integers(-100, 100), st.integers(-100, 100), st.integers(0, 3))
frames = st.one_of(
    st.builds(sp.SensorFrame, U32, samples),
    st.builds(sp.ActuatorFrame, U32, commands),
    st.builds(sp.Hello, st.integers(0, 255), st.integers(0, 255)),
    st.builds(sp.HelloAck, st.integers(0, 255), st.integers(0, 255), st.integers(0, 65535),
              st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=16)),
    st.just(sp.StopFrame()),
    st.builds(sp.FaultFrame, st.integers(0, 65535), st.text(max_size=16)),
)
FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def test_layouts_follow_the_record_fields_and_ranges():
    assert [f.name for f in sp.SENSOR_LAYOUT] == ["seq"] + [f.name for f in SensorSample.FIELDS]
    assert [f.name for f in sp.ACTUATOR_LAYOUT] == ["seq"] + [f.name for f in ActuatorCommand.FIELDS]
    codes = {f.name: f.code for f in sp.SENSOR_LAYOUT + sp.ACTUATOR_LAYOUT}
    assert codes == {"seq": "I", "device_time_us": "I", "gyro_adc": "H", "enc_l_deg": "i", "enc_r_deg": "i",
                     "battery_mv": "H", "status": "B", "pwm_l": "b", "pwm_r": "b", "mode": "B"}
    assert sp.SENSOR_PAYLOAD_BYTES == 21 and sp.ACTUATOR_PAYLOAD_BYTES == 7


@FUZZ
@given(frames)
def test_every_frame_round_trips(frame):
    wire = sp.encode(frame)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert len(wire) <= sp.MAX_ENCODED_BYTES + 1
    dec = sp.StreamDecoder()
    assert dec.feed(wire) == [frame]
    assert dec.counters["frames_rx"] == 1


@FUZZ
@given(st.lists(frames, min_size=1, max_size=5), st.data())
def test_frames_split_anywhere_across_reads(frame_list, data):
    stream = b"".join(sp.encode(f) for f in frame_list)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    dec = sp.StreamDecoder()
    out = []
    for a, b in zip([0] + cuts, cuts + [len(stream)]):
        out += dec.feed(stream[a:b])
    assert out == frame_list


@FUZZ
@given(st.binary(max_size=600))
def test_random_bytes_never_crash_and_are_counted(data):
    dec = sp.StreamDecoder()
    out = dec.feed(data)
    for frame in out:  # a random frame can only pass by having a valid CRC and valid fields
        assert sp.StreamDecoder().feed(sp.encode(frame)) == [frame]
    c = dec.counters
    assert c["bytes_rx"] == len(data)
    rejected = c["crc_errors"] + c["malformed"] + c["truncated"] + c["oversized"] + c["unknown_type"]
    assert len(out) + rejected <= data.count(0) + 1


@FUZZ
@given(frames, st.data())
def test_no_corrupted_frame_is_ever_accepted(frame, data):
    """Flipping, inserting or deleting bytes of a valid frame is detected (CRC-32 catches all bursts <= 32 bits)."""
    wire = bytearray(sp.encode(frame))
    body_len = len(wire) - 1
    kind = data.draw(st.sampled_from(["flip", "burst", "insert", "delete", "truncate"]))
    if kind == "flip":
        i = data.draw(st.integers(0, body_len - 1))
        wire[i] ^= data.draw(st.integers(1, 255))
    elif kind == "burst":
        i = data.draw(st.integers(0, body_len - 1))
        for j in range(i, min(i + 4, body_len)):
            wire[j] ^= data.draw(st.integers(0, 255))
    elif kind == "insert":
        wire.insert(data.draw(st.integers(0, body_len)), data.draw(st.integers(1, 255)))
    elif kind == "delete":
        del wire[data.draw(st.integers(0, body_len - 1))]
    else:
        wire = wire[: data.draw(st.integers(0, body_len - 1))] + b"\x00"
    dec = sp.StreamDecoder()
    out = dec.feed(bytes(wire))
    assert all(f == frame for f in out)  # either rejected, or the mutation was a no-op
    if bytes(wire) != sp.encode(frame):
        assert out == [] or _same_body(bytes(wire), frame)


def _same_body(wire: bytes, frame) -> bool:
    """COBS has several encodings of a trailing zero-free block; a mutation may hit one that decodes alike."""
    try:
        return cobs.decode(wire[:-1]) == sp.encode_body(frame)
    except cobs.DecodeError:
        return False


@FUZZ
@given(st.lists(frames, min_size=1, max_size=4), st.binary(min_size=1, max_size=200))
def test_decoder_resynchronises_after_garbage(frame_list, garbage):
    dec = sp.StreamDecoder()
    dec.feed(garbage)
    out = dec.feed(b"\x00" + b"".join(sp.encode(f) for f in frame_list))
    assert out == frame_list


def test_oversized_run_is_dropped_once_and_memory_is_bounded():
    dec = sp.StreamDecoder()
    good = sp.encode(sp.StopFrame())
    assert dec.feed(b"\x55" * 10_000 + b"\x00" + good) == [sp.StopFrame()]
    assert dec.counters["oversized"] == 1
    assert len(dec._buf) == 0


def test_each_rejection_is_counted_under_its_own_name():
    def feed_body(body: bytes) -> dict:
        dec = sp.StreamDecoder()
        assert dec.feed(cobs.encode(body) + b"\x00") == []
        return {k: v for k, v in dec.counters.items() if v and k != "bytes_rx"}

    def with_crc(head: bytes) -> bytes:
        return head + zlib.crc32(head).to_bytes(4, "little")

    assert feed_body(b"\x82\x01") == {"truncated": 1}
    good = sp.encode_body(sp.StopFrame())
    assert feed_body(good[:-1] + bytes([good[-1] ^ 1])) == {"crc_errors": 1}
    assert feed_body(with_crc(b"\x42")) == {"unknown_type": 1}
    assert feed_body(with_crc(b"\x03\x00")) == {"malformed": 1}  # STOP with a payload
    sensor = bytearray(sp.encode_body(sp.SensorFrame(1, SensorSample(0, 1023, 0, 0, 0, 0)))[:-4])
    sensor[9:11] = (1024).to_bytes(2, "little")  # gyro_adc out of its 10-bit range
    assert feed_body(with_crc(bytes(sensor))) == {"malformed": 1}
    act = bytearray(sp.encode_body(sp.ActuatorFrame(1, ActuatorCommand(0, 0, 0)))[:-4])
    act[5] = 101
    assert feed_body(with_crc(bytes(act))) == {"malformed": 1}
    assert feed_body(with_crc(act[:-1])) == {"malformed": 1}  # wrong payload length
    ack = bytearray(sp.encode_body(sp.HelloAck(1, 1, 3, "ab"))[:-4])
    assert sp.decode_body(with_crc(bytes(ack))) == sp.HelloAck(1, 1, 3, "ab")
    ack[-sp.DEVICE_ID_BYTES + 3] = ord("c")  # "ab\0c": a NUL inside the id
    assert feed_body(with_crc(bytes(ack))) == {"malformed": 1}
    dec = sp.StreamDecoder()
    dec.feed(b"\x05\x01\x00")  # COBS code promises more bytes than there are
    assert dec.counters["malformed"] == 1


def test_encoder_refuses_values_outside_the_field_ranges():
    import pytest

    with pytest.raises(ValueError, match="pwm_l"):
        sp.encode(sp.ActuatorFrame(0, ActuatorCommand(101, 0, 0)))
    with pytest.raises(ValueError, match="gyro_adc"):
        sp.encode(sp.SensorFrame(0, SensorSample(0, 2000, 0, 0, 0, 0)))


def test_seq_diff_wraps():
    assert sp.seq_diff(0, 2**32 - 1) == 1
    assert sp.seq_diff(2**32 - 1, 0) == -1
    assert sp.seq_diff(5, 5) == 0
