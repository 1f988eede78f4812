"""Spec conformance of our MCAP files, checked by an independent minimal parser written from the MCAP spec.

The parser below uses neither the mcap package nor logs.reader: it walks the
records (magic, header, data section, data end, summary, summary offsets,
footer, magic) and cross-checks every offset, length, index and CRC.
"""

from __future__ import annotations

import struct
import zlib

import pytest
import zstandard

from logs.recorder import Recorder
from logs.synthetic import random_ticks
from plant.truth import PlantTruth

pytestmark = pytest.mark.e2e

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 11, 12, 13, 14, 15
DATA_SECTION_OPS = {SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, 9, METADATA}
SUMMARY_OPS = {SCHEMA, CHANNEL, CHUNK_INDEX, 10, STATISTICS, METADATA_INDEX}


def _records(buf: bytes, start: int, end: int):
    pos = start
    while pos < end:
        op, length = struct.unpack_from("<BQ", buf, pos)
        assert pos + 9 + length <= end, f"record at {pos} overruns its section"
        yield pos, op, buf[pos + 9:pos + 9 + length]
        pos += 9 + length
    assert pos == end


def _string(body: bytes, off: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, off)
    return body[off + 4:off + 4 + n].decode("utf-8"), off + 4 + n


def _check_file(buf: bytes) -> dict:
    assert buf[:8] == MAGIC and buf[-8:] == MAGIC
    footer_pos = len(buf) - 8 - 29
    op, length = struct.unpack_from("<BQ", buf, footer_pos)
    assert (op, length) == (FOOTER, 20)
    summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", buf, footer_pos + 9)
    assert summary_crc == zlib.crc32(buf[summary_start:footer_pos + 9 + 16])

    data = list(_records(buf, 8, summary_start))
    assert data[0][1] == HEADER
    profile, off = _string(data[0][2], 0)
    library, _ = _string(data[0][2], off)
    assert data[-1][1] == DATA_END
    (data_crc,) = struct.unpack_from("<I", data[-1][2], 0)
    assert data_crc == zlib.crc32(buf[:data[-1][0]])
    assert all(op in DATA_SECTION_OPS for _, op, _ in data[1:-1])

    summary = list(_records(buf, summary_start, summary_offset_start))
    offsets = list(_records(buf, summary_offset_start, footer_pos))
    assert all(op in SUMMARY_OPS for _, op, _ in summary)
    assert all(op == SUMMARY_OFFSET for _, op, _ in offsets)
    for _, _, body in offsets:
        group_op, group_start, group_length = struct.unpack_from("<BQQ", body, 0)
        group = list(_records(buf, group_start, group_start + group_length))
        assert group and all(op == group_op for _, op, _ in group)
    assert {struct.unpack_from("<B", b, 0)[0] for _, _, b in offsets} == {op for _, op, _ in summary}

    schemas = {struct.unpack_from("<H", b, 0)[0] for _, op, b in summary if op == SCHEMA}
    channels = {}
    for _, op, b in summary:
        if op == CHANNEL:
            cid, sid = struct.unpack_from("<HH", b, 0)
            assert sid in schemas
            channels[cid], _ = _string(b, 4)
    chunks = {pos: body for pos, op, body in data if op == CHUNK}
    counts: dict[int, int] = {}
    times = []
    for _, _op, ci in (r for r in summary if r[1] == CHUNK_INDEX):
        start, end, chunk_pos, chunk_len, idx_len = struct.unpack_from("<QQQQI", ci, 0)
        idx_offsets = dict(struct.iter_unpack("<HQ", ci[36:36 + idx_len]))
        (msg_idx_length,) = struct.unpack_from("<Q", ci, 36 + idx_len)
        compression, off = _string(ci, 36 + idx_len + 8)
        compressed_size, uncompressed_size = struct.unpack_from("<QQ", ci, off)
        body = chunks.pop(chunk_pos)
        assert 9 + len(body) == chunk_len
        c_start, c_end, c_usize, c_crc = struct.unpack_from("<QQQI", body, 0)
        c_compression, off = _string(body, 28)
        (c_len,) = struct.unpack_from("<Q", body, off)
        assert (c_start, c_end, c_usize, c_compression, c_len) == (start, end, uncompressed_size, compression, compressed_size)
        assert compression == "zstd"
        raw = zstandard.ZstdDecompressor().decompress(body[off + 8:off + 8 + c_len], max_output_size=c_usize)
        assert len(raw) == c_usize and zlib.crc32(raw) == c_crc
        messages = {}
        for mpos, mop, mb in _records(raw, 0, len(raw)):
            assert mop in (SCHEMA, CHANNEL, MESSAGE)
            if mop == MESSAGE:
                cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", mb, 0)
                assert cid in channels and start <= log_time <= end
                messages[mpos] = (cid, log_time)
                counts[cid] = counts.get(cid, 0) + 1
                times.append(log_time)
        indexed = {}
        idx_start = chunk_pos + chunk_len
        assert min(idx_offsets.values()) == idx_start
        total = 0
        for cid, ipos in idx_offsets.items():
            iop, ilen = struct.unpack_from("<BQ", buf, ipos)
            assert iop == MESSAGE_INDEX
            total += 9 + ilen
            icid, n = struct.unpack_from("<HI", buf, ipos + 9)
            assert icid == cid
            for log_time, moff in struct.iter_unpack("<QQ", buf[ipos + 15:ipos + 15 + n]):
                indexed[moff] = (cid, log_time)
        assert total == msg_idx_length
        assert indexed == messages
    assert not chunks, "every chunk is indexed"
    (stats,) = [b for _, op, b in summary if op == STATISTICS]
    message_count, _schema_count, channel_count, _att, metadata_count, chunk_count, t0, t1, n = struct.unpack_from("<QHIIIIQQI", stats, 0)
    assert message_count == sum(counts.values()) and channel_count == len(channels)
    assert chunk_count == sum(1 for _, op, _ in summary if op == CHUNK_INDEX)
    assert (t0, t1) == (min(times), max(times))
    stat_counts = {cid: c for cid, c in struct.iter_unpack("<HQ", stats[46:46 + n]) if c}
    assert stat_counts == counts
    meta_idx = [b for _, op, b in summary if op == METADATA_INDEX]
    assert len(meta_idx) == metadata_count
    for b in meta_idx:
        mpos, mlen = struct.unpack_from("<QQ", b, 0)
        name, _ = _string(b, 16)
        mop, ml = struct.unpack_from("<BQ", buf, mpos)
        assert mop == METADATA and 9 + ml == mlen and _string(buf[mpos + 9:mpos + mlen], 0)[0] == name
    return {"profile": profile, "library": library, "counts": {channels[c]: n for c, n in counts.items()}}


def test_log_is_spec_conformant(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, {"nxtway.run": {"kind": "sil"}}, chunk_size=48 * 1024) as rec:
        for t in random_ticks(3000, 11):
            k = t.timing.tick
            rec.record_tick(t, k * 4_000_000)
            rec.record_truth(PlantTruth(k * 4000, *([0.1] * 14), False, False), k, k * 4_000_000)
        rec.add_metadata("nxtway.result", {"passed": True})
    info = _check_file(path.read_bytes())
    assert info["profile"] == "nxtway"
    assert info["counts"]["/firmware/input"] == info["counts"]["/firmware/output"] == info["counts"]["/plant/truth"] == 3000


def test_empty_log_is_spec_conformant(tmp_path):
    path = tmp_path / "empty.mcap"
    Recorder(path, {}).close()
    buf = path.read_bytes()
    assert buf[:8] == MAGIC and buf[-8:] == MAGIC
    footer_pos = len(buf) - 8 - 29
    summary_start, summary_offset_start, crc = struct.unpack_from("<QQI", buf, footer_pos + 9)
    assert crc == zlib.crc32(buf[summary_start:footer_pos + 9 + 16])
    ops = [op for _, op, _ in _records(buf, 8, footer_pos)]
    assert ops[0] == HEADER and DATA_END in ops and CHUNK not in ops


def test_the_checker_rejects_damage(tmp_path):
    path = tmp_path / "run.mcap"
    with Recorder(path, {}) as rec:
        for t in random_ticks(200, 2):
            rec.record_tick(t, t.timing.tick * 4_000_000)
    good = path.read_bytes()
    _check_file(good)
    for pos in (len(good) // 3, len(good) - 60):  # inside the chunk; inside the summary
        bad = bytearray(good)
        bad[pos] ^= 0x10
        try:
            _check_file(bytes(bad))
        except (AssertionError, zstandard.ZstdError, struct.error, KeyError, UnicodeDecodeError):
            continue
        raise AssertionError(f"a flipped byte at {pos} went unnoticed")
