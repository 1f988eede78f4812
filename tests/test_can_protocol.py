"""The CAN frame codec and E2E protection: CRC, counters, layouts, reassembly, and fuzzed decoders."""

from __future__ import annotations

import itertools

import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from core.records import ActuatorCommand, SensorSample
from hil import can_protocol as cp
from hil.can_e2e import CounterCheck, classify_counter, crc8_sae_j1850, crc_ok, frame_crc

SAMPLE = SensorSample(device_time_us=28000, gyro_adc=612, enc_l_deg=-15, enc_r_deg=12, battery_mv=8123, status=4)


def _ranged(spec_lo: int, spec_hi: int):
    return st.integers(spec_lo, spec_hi)


samples = st.builds(SensorSample, *(_ranged(f.lo, f.hi) for f in SensorSample.FIELDS))
commands = st.builds(ActuatorCommand, *(_ranged(f.lo, f.hi) for f in ActuatorCommand.FIELDS))


def _values(msg: cp.MessageDef):
    return st.tuples(*(st.integers(s.lo, s.hi) for s in msg.signals))


def test_crc8_is_sae_j1850():
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the catalogued check value
    for data in (b"", b"\x00", b"\xff" * 8, bytes(range(9)), b"nxtway-gs"):
        assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data)


def test_frame_crc_folds_the_data_id_before_bytes_1_to_7():
    frame = bytes.fromhex("00 07 60 6d 00 00 bb 1f")
    assert frame_crc(0x1030, frame) == crc8_sae_j1850(b"\x30\x10" + frame[1:])
    assert frame_crc(0x1030, frame) != frame_crc(0x1031, frame)


def test_message_table_is_consistent():
    ids = [m.can_id for m in cp.MESSAGES]
    data_ids = [m.data_id for m in cp.MESSAGES]
    assert len(set(ids)) == len(ids) and len(set(data_ids)) == len(data_ids)
    assert all(i < 0x800 for i in ids)  # 11-bit
    assert cp.STOP.can_id == min(ids)  # STOP wins arbitration against everything
    # every sensor and actuator field appears with the unit and range of its record definition
    specs = {f.name: f for f in (*SensorSample.FIELDS, *ActuatorCommand.FIELDS)}
    for msg in (*cp.SENSOR_PARTS, cp.ACTUATOR):
        for sig in msg.signals:
            if sig.name in specs:
                f = specs[sig.name]
                assert (sig.unit, sig.lo, sig.hi, sig.doc) == (f.unit, f.lo, f.hi, f.doc)


@pytest.mark.parametrize("msg", cp.MESSAGES, ids=lambda m: m.name)
def test_each_message_round_trips_and_rejects_out_of_range(msg):
    values = tuple(s.hi for s in msg.signals)
    data = cp.encode(msg, 7, values)
    assert len(data) == 8 and data[1] == 7
    assert cp.decode(msg.can_id, data) == (msg, 7, values)
    for i, sig in enumerate(msg.signals):
        bad = list(values)
        bad[i] = sig.hi + 1
        with pytest.raises(ValueError, match=sig.name):
            cp.encode(msg, 7, tuple(bad))


def test_sensor_sample_splits_into_three_frames_sharing_the_counter():
    frames = cp.encode_sensor(0x1207, SAMPLE)
    assert [i for i, _ in frames] == [0x120, 0x121, 0x122]
    assert {d[1] for _, d in frames} == {0x07}
    asm = cp.SensorAssembler()
    out = [asm.feed(k, *cp.decode(i, d)[1:]) for k, (i, d) in enumerate(frames)]
    assert out[:2] == [None, None] and out[2] == (0x1207, SAMPLE)


def test_actuator_frame_layout():
    data = cp.encode_actuator(0x33, 0x10007, ActuatorCommand(-100, 55, 1))
    assert data[1:] == bytes.fromhex("33 9c 37 01 07 00 00")
    msg, counter, values = cp.decode(cp.ACTUATOR.can_id, data)
    assert (counter, values) == (0x33, (-100, 55, 1, 7))


def test_wrong_length_reserved_bits_range_and_wrong_id_are_rejected():
    data = bytearray(cp.encode_actuator(1, 5, ActuatorCommand(0, 0, 1)))
    with pytest.raises(cp.FrameError) as e:
        cp.decode(cp.ACTUATOR.can_id, bytes(data[:7]))
    assert e.value.counter == "malformed"
    data[7] = 1  # reserved byte, CRC fixed up so only the layout check can catch it
    data[0] = frame_crc(cp.ACTUATOR.data_id, data)
    with pytest.raises(cp.FrameError) as e:
        cp.decode(cp.ACTUATOR.can_id, bytes(data))
    assert e.value.counter == "malformed"
    data[7], data[2] = 0, 101  # pwm_l above 100 with a valid CRC
    data[0] = frame_crc(cp.ACTUATOR.data_id, data)
    with pytest.raises(cp.FrameError, match="pwm_l") as e:
        cp.decode(cp.ACTUATOR.can_id, bytes(data))
    assert e.value.counter == "malformed"
    a_frame = cp.encode_sensor(3, SAMPLE)[0][1]  # a SENSOR_A frame arriving under SENSOR_B's ID
    with pytest.raises(cp.FrameError) as e:
        cp.decode(cp.SENSOR_B.can_id, a_frame)
    assert e.value.counter == "crc_errors"
    with pytest.raises(KeyError):
        cp.decode(0x555, a_frame)


def test_classify_counter():
    assert classify_counter(5, 6) == (CounterCheck.OK, 0)
    assert classify_counter(255, 0) == (CounterCheck.OK, 0)
    assert classify_counter(5, 9) == (CounterCheck.OK_SOME_LOST, 3)
    assert classify_counter(5, 5) == (CounterCheck.REPEATED, 0)
    assert classify_counter(5, 4) == (CounterCheck.STALE, 0)
    assert classify_counter(5, 5 + 128) == (CounterCheck.STALE, 0)
    assert classify_counter(65535, 2, 2**16) == (CounterCheck.OK_SOME_LOST, 2)


def _parts(seq: int, sample: SensorSample = SAMPLE):
    return [(k, *cp.decode(i, d)[1:]) for k, (i, d) in enumerate(cp.encode_sensor(seq, sample))]


def test_assembler_drops_incomplete_out_of_order_and_repeated_parts():
    asm = cp.SensorAssembler()
    a, b, c = _parts(1)
    assert asm.feed(*a) is None
    assert asm.feed(*c) is None and asm.dropped == "incomplete"  # B missing
    assert asm.feed(*b) is None and asm.dropped == "incomplete"  # the sample was abandoned
    a2, b2, c2 = _parts(2)
    assert asm.feed(*a2) is None and asm.dropped == ""
    assert asm.feed(*a2) is None and asm.dropped == "duplicate"  # repeated A: ignored, assembly kept
    assert asm.feed(*b2) is None
    assert asm.feed(*b) is None and asm.dropped == "incomplete"  # B of another sample mid-assembly
    assert asm.feed(*c2) is None
    a3, b3, c3 = _parts(3)
    assert asm.feed(*a3) is None
    assert asm.feed(*a2) is None and asm.dropped == "incomplete"  # an old A restarts, the new A's sample is lost
    assert asm.feed(*b2) is None and asm.feed(*c2) == (2, SAMPLE)
    assert asm.feed(*c2) is None and asm.dropped == "duplicate"  # a stray repeat after completion
    assert [asm.feed(*p) for p in (a2, b2, c2)][-1] == (2, SAMPLE)  # a whole re-sent sample completes again


def test_text_segments_reassemble():
    raw = cp.text_bytes("host silent for 3 ticks: motors off", cp.TEXT_MAX_BYTES)
    frames = cp.encode_text(cp.FAULT_TEXT, 9, raw)
    asm = cp.TextAssembler(9, len(raw))
    for data in frames:
        _, counter, values = cp.decode(cp.FAULT_TEXT.can_id, data)
        assert asm.feed(counter, values) == ""
    assert asm.complete() and asm.text() == "host silent for 3 ticks: motors off"
    asm = cp.TextAssembler(9, len(raw))
    _, counter, values = cp.decode(cp.FAULT_TEXT.can_id, frames[1])
    assert asm.feed(counter, values) == "incomplete" and not asm.complete()
    assert cp.text_bytes("ü" * 40, 64) == ("ü" * 32).encode()  # never half a character
    assert cp.text_bytes("a\x00b", 64) == b"ab"


# --- fuzzing -------------------------------------------------------------------------------------

FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(can_id=st.sampled_from([m.can_id for m in cp.MESSAGES]), data=st.binary(min_size=0, max_size=9))
def test_random_frames_never_crash_and_accepted_ones_are_canonical(can_id, data):
    try:
        msg, counter, values = cp.decode(can_id, data)
    except cp.FrameError as exc:
        assert exc.counter in ("crc_errors", "malformed")
        return
    # anything accepted has a valid CRC, in-range values and zero reserved bits: it re-encodes to itself
    assert cp.encode(msg, counter, values) == data


@st.composite
def valid_frames(draw):
    msg = draw(st.sampled_from(cp.MESSAGES))
    return msg, cp.encode(msg, draw(st.integers(0, 255)), draw(_values(msg)))


@FUZZ
@given(frame=valid_frames(), flips=st.sets(st.integers(0, 63), min_size=1, max_size=2))
def test_one_or_two_flipped_bits_are_always_detected(frame, flips):
    msg, data = frame
    bad = int.from_bytes(data, "little")
    for bit in flips:
        bad ^= 1 << bit
    with pytest.raises(cp.FrameError):
        cp.decode(msg.can_id, bad.to_bytes(8, "little"))


def _burst(data: bytes, start: int, length: int, inner: int) -> bytes:
    """`data` with a burst of `length` bits (first and last flipped) from bit `start` (0 = MSB of byte 0)."""
    pattern = 1 if length == 1 else (1 << (length - 1)) | ((inner << 1) & ((1 << (length - 1)) - 1)) | 1
    return (int.from_bytes(data, "big") ^ (pattern << (64 - start - length))).to_bytes(8, "big")


@FUZZ
@given(frame=valid_frames(), length=st.integers(1, 8), start=st.integers(0, 63), inner=st.integers(0, 255))
def test_bursts_up_to_8_bits_within_the_crc_or_the_data_are_always_detected(frame, length, start, inner):
    msg, data = frame
    start = min(start, 64 - length)
    assume(not start < 8 < start + length)  # the CRC precedes the data it covers: a burst across byte 0/1 is two
    with pytest.raises(cp.FrameError):
        cp.decode(msg.can_id, _burst(data, start, length, inner))


def test_all_bursts_up_to_8_bits_exhaustively():
    """Of the 7423 bursts of 1..8 bits in a frame, exactly the 5 documented ones (across bytes 0/1) pass the CRC."""
    data = cp.encode_sensor(7, SAMPLE)[0][1]
    passed, total = [], 0
    for length in range(1, 9):
        for start in range(0, 65 - length):
            for inner in range(1 << max(length - 2, 0)):
                total += 1
                bad = _burst(data, start, length, inner)
                if crc_ok(cp.SENSOR_A.data_id, bad):
                    passed.append((start, length))
    assert total == 7423 and len(passed) == 5
    assert all(start < 8 < start + length for start, length in passed)


@FUZZ
@given(seq=st.integers(0, 2**32 - 1), sample=samples, order=st.permutations([0, 1, 2]))
def test_parts_out_of_order_never_yield_a_sample(seq, sample, order):
    parts = _parts(seq, sample)
    asm = cp.SensorAssembler()
    results = [asm.feed(*parts[k]) for k in order]
    if order == [0, 1, 2]:
        assert results[2] == (seq & 0xFFFF, sample)
    else:
        assert results == [None, None, None]


@FUZZ
@given(seq_a=st.integers(0, 2**16 - 1), seq_b=st.integers(0, 2**16 - 1), sample_a=samples, sample_b=samples,
       picks=st.lists(st.tuples(st.booleans(), st.integers(0, 2)), min_size=1, max_size=12))
def test_mixed_parts_of_two_samples_only_ever_yield_one_of_them_whole(seq_a, seq_b, sample_a, sample_b, picks):
    # parts are tied by the 8-bit counter: samples 256*k apart are the documented limit (docs/protocol.md, CAN)
    assume(seq_a % 256 != seq_b % 256)
    a, b = _parts(seq_a, sample_a), _parts(seq_b, sample_b)
    asm = cp.SensorAssembler()
    for use_b, k in picks:
        out = asm.feed(*(b if use_b else a)[k])
        assert out in (None, (seq_a, sample_a), (seq_b, sample_b))


def test_exhaustive_two_bit_errors_on_a_sensor_frame():
    data = cp.encode_sensor(0x1207, SAMPLE)[1][1]
    x = int.from_bytes(data, "little")
    for i, j in itertools.combinations(range(64), 2):
        with pytest.raises(cp.FrameError):
            cp.decode(cp.SENSOR_B.can_id, (x ^ (1 << i) ^ (1 << j)).to_bytes(8, "little"))
