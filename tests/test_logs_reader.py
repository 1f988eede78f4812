"""LogReader on damaged files: empty, not MCAP, truncated anywhere, corrupt chunks, garbage; never raises."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mcap.reader import make_reader

from core.errors import NxtwayError
from logs.reader import LogReader
from logs.recorder import Recorder
from logs.synthetic import random_ticks

N_TICKS = 3000


@pytest.fixture(scope="module")
def good_log(tmp_path_factory):
    """A finished log of many small chunks, and where each chunk and its ticks are (from mcap's own reader)."""
    path = tmp_path_factory.mktemp("reader") / "good.mcap"
    with Recorder(path, {"nxtway.run": {"kind": "sil", "seed": 4}}, chunk_size=32 * 1024) as rec:
        for t in random_ticks(N_TICKS, 21):
            rec.record_tick(t, t.timing.tick * 4_000_000)
        rec.add_metadata("nxtway.result", {"passed": True})
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted((ci.chunk_start_offset, ci.chunk_length, ci.message_start_time // 4_000_000, ci.message_end_time // 4_000_000)
                    for ci in summary.chunk_indexes)
    return path, path.read_bytes(), chunks


def _read(path):
    with LogReader(path) as r:
        ticks = [t.tick for t in r.ticks()]
        meta = r.metadata()
        return ticks, meta, list(r.problems), r


def test_intact_log_reads_completely(good_log):
    path, _, chunks = good_log
    ticks, meta, problems, r = _read(path)
    assert ticks == list(range(N_TICKS)) and problems == [] and r.finished
    assert meta["nxtway.result"] == {"passed": True}
    assert len(chunks) > 10


def test_empty_file(tmp_path):
    p = tmp_path / "empty.mcap"
    p.write_bytes(b"")
    with LogReader(p) as r:
        assert r.fatal == "empty file (0 bytes): not an MCAP log"
        assert list(r.ticks()) == [] and r.metadata() == {}
        with pytest.raises(NxtwayError, match="empty file"):
            r.require_readable()


@pytest.mark.parametrize("content", [b"hello, this is a text file\n" * 10, b"\x89MC", b"\x89PNG\r\n\x1a\n" + bytes(100)])
def test_not_mcap(tmp_path, content):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with LogReader(p) as r:
        assert "an MCAP log" in r.fatal and repr(content[:8]) in r.fatal
        assert list(r.messages()) == []


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(NxtwayError, match="cannot read log .*nope.mcap: No such file"):
        LogReader(tmp_path / "nope.mcap")


def test_truncated_anywhere_reads_a_clean_prefix(good_log, tmp_path):
    path, data, chunks = good_log
    cuts = sorted({9, 20, 100, 300, 2000, len(data) - 1, len(data) - 8, len(data) - 40, len(data) - 200}
                  | {int(x) for x in np.linspace(50, len(data) - 1, 40)}
                  | {off + length for off, length, _, _ in chunks[:5]}  # right after a chunk, before its message indexes
                  | {off + length // 2 for off, length, _, _ in chunks[5:8]})
    previous = 0
    for cut in cuts:
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        ticks, meta, problems, r = _read(p)
        assert ticks == list(range(len(ticks))), cut
        assert len(ticks) >= previous, cut
        previous = len(ticks)
        assert problems, f"cut at {cut} went unnoticed"
        assert not r.finished
        assert any("no footer" in q or "truncated" in q for q in problems), problems
        complete_chunks = [c for c in chunks if c[0] + c[1] <= cut]
        if complete_chunks:
            assert len(ticks) >= complete_chunks[-1][3], "every completed chunk is read"
            assert meta["nxtway.run"] == {"kind": "sil", "seed": 4}


def test_truncated_mid_chunk_says_where(good_log, tmp_path):
    path, data, chunks = good_log
    off, length, first, last = chunks[6]
    p = tmp_path / "mid.mcap"
    p.write_bytes(data[:off + length // 2])
    ticks, _, problems, _ = _read(p)
    assert ticks == list(range(first))
    assert f"file ends at byte {off + length // 2} inside a chunk record that starts at byte {off}" in " ".join(problems)
    assert f"the ticks after tick {first - 1} could not be read" in " ".join(problems)


def test_corrupt_chunk_is_skipped_and_reported(good_log, tmp_path):
    path, data, chunks = good_log
    off, length, first, last = chunks[4]
    bad = bytearray(data)
    for i in range(off + 200, off + 260):
        bad[i] ^= 0xA5
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(bad))
    ticks, _, problems, r = _read(p)
    assert ticks == list(range(first)) + list(range(last + 1, N_TICKS))
    assert len(problems) == 1
    assert problems[0].startswith(f"chunk at byte {off}: ")
    assert "CRC mismatch" in problems[0] or "cannot be decompressed" in problems[0]
    assert problems[0].endswith(f"; {last - first + 1} ticks after tick {first - 1} could not be read")


def test_crc_mismatch_is_named(good_log, tmp_path):
    path, data, chunks = good_log
    off, length, first, last = chunks[2]
    bad = bytearray(data)
    crc_pos = off + 9 + 24  # uncompressed_crc field of the chunk header
    bad[crc_pos] ^= 0xFF
    p = tmp_path / "crc.mcap"
    p.write_bytes(bytes(bad))
    ticks, _, problems, _ = _read(p)
    assert problems == [f"chunk at byte {off}: CRC mismatch; {last - first + 1} ticks after tick {first - 1} could not be read"]
    assert len(ticks) == N_TICKS - (last - first + 1)


def test_corrupt_record_length_without_summary_resyncs(good_log, tmp_path):
    path, data, chunks = good_log
    off, length, first, last = chunks[3]
    end = chunks[-1][0] + chunks[-1][1]
    bad = bytearray(data[:end])  # no summary, no footer: the reader must find the next chunk itself
    bad[off + 1:off + 9] = struct.pack("<Q", 2**62)
    p = tmp_path / "len.mcap"
    p.write_bytes(bytes(bad))
    ticks, _, problems, _ = _read(p)
    assert ticks == list(range(first)) + list(range(last + 1, chunks[-1][3] + 1))
    assert any(f"record at byte {off} claims {2**62} bytes" in q and f"{last - first + 1} ticks after tick {first - 1}" in q
               for q in problems), problems


def test_garbage_between_records_is_skipped(good_log, tmp_path):
    path, data, chunks = good_log
    off = chunks[5][0]
    bad = data[:off] + b"\x00garbage\xff" * 50 + data[off:]  # offsets in the summary are now wrong too
    p = tmp_path / "garbage.mcap"
    p.write_bytes(bad)
    ticks, _, problems, _ = _read(p)
    assert ticks == list(range(N_TICKS)), "no tick was lost: only garbage was inserted"
    assert any("are not MCAP records" in q for q in problems), problems


def test_huge_declared_length_does_not_hang(tmp_path):
    p = tmp_path / "huge.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + struct.pack("<BQ", 1, 2**63) + b"xx")
    ticks, meta, problems, _ = _read(p)
    assert ticks == [] and meta == {} and problems


def test_message_record_shorter_than_its_header_in_a_chunk_without_crc(tmp_path):
    """A chunk may carry CRC 0 ("not available"), so nothing catches its damage before the records are parsed."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Chunk, Header, Schema

    def rec(r) -> bytes:
        b = RecordBuilder()
        r.write(b)
        return b.end()

    inner = rec(Schema(id=1, name="s", encoding="jsonschema", data=b"{}"))
    inner += rec(Channel(id=1, topic="/firmware/output", message_encoding="json", schema_id=1, metadata={}))
    inner += struct.pack("<BQ", 5, 4) + b"\x01\x00\x00\x00"  # a message record of 4 bytes: no room for its 22-byte header
    p = tmp_path / "short.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + rec(Header(profile="nxtway", library="test")) + rec(Chunk(
        message_start_time=0, message_end_time=0, uncompressed_size=len(inner), uncompressed_crc=0, compression="", data=inner)))
    ticks, _, problems, _ = _read(p)
    assert ticks == []
    assert any("a message record of 4 bytes, shorter than its 22-byte header" in q for q in problems), problems


def test_random_damage_never_raises(good_log, tmp_path):
    path, data, _ = good_log
    rng = np.random.default_rng(1234)
    for i in range(25):
        bad = bytearray(data)
        for _ in range(int(rng.integers(1, 4))):
            pos = int(rng.integers(0, len(bad) - 64))
            n = int(rng.integers(1, 64))
            bad[pos:pos + n] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        if rng.random() < 0.3:
            bad = bad[:int(rng.integers(8, len(bad)))]
        p = tmp_path / f"rand{i}.mcap"
        p.write_bytes(bytes(bad))
        ticks, _, _, _ = _read(p)
        assert ticks == sorted(set(ticks)) and all(0 <= t < N_TICKS for t in ticks)
        with LogReader(p) as r:
            counts = r.message_counts()
            assert counts.get("/firmware/output", 0) <= N_TICKS


def test_reads_a_log_written_by_mcap_python(tmp_path):
    """Channels and schemas inside chunks (as mcap's own Writer puts them), lz4 or zstd: read the same."""
    from mcap.writer import CompressionType, Writer

    from logs import schemas

    enc_in, enc_out = schemas.input_encoder(), schemas.output_encoder()
    ticks = list(random_ticks(500, 8))
    for compression in (CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE):
        path = tmp_path / f"foreign-{compression.name}.mcap"
        with open(path, "wb") as f:
            w = Writer(f, chunk_size=16 * 1024, compression=compression)
            w.start()
            sid_in = w.register_schema("nxtway.FirmwareInput", "jsonschema", schemas.schema_bytes(schemas.input_schema()))
            sid_out = w.register_schema("nxtway.FirmwareOutput", "jsonschema", schemas.schema_bytes(schemas.output_schema()))
            ch_in = w.register_channel("/firmware/input", "json", sid_in)
            ch_out = w.register_channel("/firmware/output", "json", sid_out)
            w.add_metadata("nxtway.run", {"kind": '"sil"'})
            for t in ticks:
                k = t.timing.tick
                w.add_message(ch_in, k * 4_000_000, enc_in(k, t.sensor, t.command), k * 4_000_000, k)
                w.add_message(ch_out, k * 4_000_000, enc_out(k, t.actuator, t.state, t.timing), k * 4_000_000, k)
            w.finish()
        with LogReader(path) as r:
            got = [(g.tick, g.sensor, g.command, g.actuator, g.state) for g in r.ticks()]
            assert r.problems == [] and r.metadata() == {"nxtway.run": {"kind": "sil"}}
            assert r.message_counts() == {"/firmware/input": 500, "/firmware/output": 500}
        assert got == [(t.timing.tick, t.sensor, t.command, t.actuator, t.state) for t in ticks]


def test_a_byte_flipped_anywhere_in_a_finished_log_is_never_called_finished(good_log, tmp_path):
    """Issue 32, probe M1: a flip inside a message index (which no chunk CRC covers) was read as finished; the DataEnd
    record's CRC of the data section now catches it, so no single flipped byte of the file passes for the log as written."""
    from logs.info import summarize

    path, data, _ = good_log
    assert summarize(path)["verdict"] == "finished"
    rng = np.random.default_rng(77)
    index_positions, pos = [], 8
    while pos < len(data) - 8:  # the message index records' bytes, and random bytes anywhere
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 2:
            break
        if op == 7:
            index_positions.extend(range(pos + 9, pos + 9 + length))
        pos += 9 + length
    picks = list(rng.choice(index_positions, 40, replace=False)) + list(rng.integers(0, len(data), 100))
    called_finished = []
    for k, at in enumerate(picks):
        bad = bytearray(data)
        bad[int(at)] ^= 1 << int(rng.integers(0, 8))
        p = tmp_path / f"flip{k}.mcap"
        p.write_bytes(bytes(bad))
        try:
            verdict = summarize(p)["verdict"]
        except NxtwayError:
            continue  # not readable as an nxtway log at all (a flipped magic or header): also not finished
        if verdict == "finished":
            called_finished.append(int(at))
    assert called_finished == []
