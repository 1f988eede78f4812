"""LogReader: reads an MCAP log record by record, robust to damage, in flat memory.

The file is scanned with our own record parser (not mcap's high-level
reader, which can raise or stall on damaged files): truncated files (a
killed writer), chunks with a bad CRC or undecompressable data, garbage
between records, non-MCAP and empty files. What can be read is read; what
cannot is described in ``problems`` ("chunk at byte 123456: CRC mismatch;
250 ticks after tick 1500 could not be read").
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import orjson
import zstandard

from core.errors import NxtwayError, require_regular_file
from core.records import ActuatorCommand, ControllerState, DriveCommand, ModeEvent, SensorSample, TaskTiming, TickRecord
from logs.schemas import INPUT_TOPIC, MODE_TOPIC, OUTPUT_TOPIC

try:
    import lz4.frame as _lz4
except ImportError:  # lz4 is optional: our writer uses zstd
    _lz4 = None

MAGIC = b"\x89MCAP0\r\n"
MAX_PROBLEMS = 50
TRUNCATION_SAID = "(truncated: the writer was probably killed)"
_FOOTER_HEAD = b"\x02" + (20).to_bytes(8, "little")  # opcode and length of the footer record
_TAIL_BYTES = 9 + 20 + len(MAGIC)  # footer record + closing magic
_OPNAMES = {1: "header", 2: "footer", 3: "schema", 4: "channel", 5: "message", 6: "chunk", 7: "message index", 8: "chunk index",
            9: "attachment", 10: "attachment index", 11: "statistics", 12: "metadata", 13: "metadata index", 14: "summary offset", 15: "data end"}
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, uncompressed crc, compression length
_BLOCK = 1 << 20


class Message(NamedTuple):
    """One decoded message: its topic, log time [ns], sequence and JSON payload."""

    topic: str
    log_time_ns: int
    sequence: int
    data: Any


@dataclass
class ChannelInfo:
    """A channel as declared in the log."""

    id: int
    topic: str
    message_encoding: str
    schema_id: int


class LogReader:
    """Streams the messages and metadata of an MCAP log, collecting problems instead of raising."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.problems: list[str] = []
        self.fatal: str | None = None
        self.closed_by_writer = False
        self.profile: str | None = None
        self.library: str | None = None
        self.channels: dict[int, ChannelInfo] = {}
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.finished = False
        self._dropped = 0
        self._chunk_offsets: list[int] = []
        self._metadata_offsets: list[tuple[int, int]] = []
        self._summary_counts: dict[int, int] | None = None
        self._last_tick: int | None = None
        self._pending_gaps: list[str] = []
        self._json_errors: dict[str, int] = {}
        require_regular_file(self.path, "a log")
        try:
            self.size = self.path.stat().st_size
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed by close()/__exit__
        except OSError as exc:
            raise NxtwayError(f"cannot read log {self.path}: {exc.strerror or exc}") from exc
        self._open()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    def require_readable(self) -> None:
        """Raise a one-line NxtwayError if nothing at all can be read from the file."""
        if self.fatal:
            raise NxtwayError(f"{self.path}: {self.fatal}")

    # ---------------------------------------------------------------- public reading

    def metadata(self) -> dict[str, dict]:
        """All metadata records, name -> {key: JSON-decoded value} (a later record of the same name wins)."""
        out: dict[str, dict] = {}
        if self.fatal:
            return out
        if self._metadata_offsets:
            records = ((12, self._read_at(off + 9, length - 9)) for off, length in self._metadata_offsets)
        else:
            records = ((op, body) for op, _pos, body in self._top_records(skip_chunks=True) if op == 12)
        for _op, body in records:
            if body is None:
                continue
            parsed = _parse_metadata(body)
            if parsed is None:
                self._problem("a metadata record could not be parsed")
                continue
            name, raw = parsed
            out[name] = {k: _json_or_str(v) for k, v in raw.items()}
        return out

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Message]:
        """Decoded messages in file order, optionally only those on `topics`."""
        wanted = None if topics is None else set(topics)
        for channel, log_time, seq, payload in self._raw_messages(wanted):
            try:
                data = orjson.loads(payload)
            except orjson.JSONDecodeError:
                self._json_errors[channel.topic] = self._json_errors.get(channel.topic, 0) + 1
                continue
            if channel.topic == OUTPUT_TOPIC and isinstance(data, dict):
                self._note_tick(data.get("tick"))
            yield Message(channel.topic, log_time, seq, data)
        self._finish_scan()

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, int, bytes]]:
        """(topic, log time [ns], sequence, JSON bytes) in file order, undecoded: for counting and selective decoding."""
        wanted = None if topics is None else set(topics)
        for channel, log_time, seq, payload in self._raw_messages(wanted):
            if channel.topic == OUTPUT_TOPIC:
                self._note_tick(seq)
            yield channel.topic, log_time, seq, payload
        self._finish_scan()

    def tick_payloads(self) -> Iterator[tuple[int, int, dict, dict, list[dict]]]:
        """(tick, time_ns, input, output, mode events) per recorded tick, as decoded JSON dicts.

        One pass, no record objects (timed_ticks builds the records from it). A tick is yielded
        once its input and output are read and the next tick begins (mode events
        follow their tick's output in the log); ticks missing either half are skipped.
        """
        wanted = {INPUT_TOPIC, OUTPUT_TOPIC, MODE_TOPIC}
        loads, note = orjson.loads, self._note_tick
        current: list | None = None  # [tick, time_ns, input, output, events]
        for channel, log_time, _seq, payload in self._raw_messages(wanted):
            topic = channel.topic
            try:
                data = loads(payload)
            except orjson.JSONDecodeError:
                self._json_errors[topic] = self._json_errors.get(topic, 0) + 1
                continue
            if topic == INPUT_TOPIC:
                if current is not None and current[3] is not None:
                    yield tuple(current)
                current = [data.get("tick"), log_time, data, None, []]
            elif current is None:
                continue
            elif topic == OUTPUT_TOPIC:
                if data.get("tick") == current[0]:
                    current[3] = data
                    note(current[0])
            else:
                current[4].append(data)
        if current is not None and current[3] is not None:
            yield tuple(current)
        self._finish_scan()

    def ticks(self) -> Iterator[TickRecord]:
        """Each recorded tick rebuilt as the TickRecord the firmware produced (its mode events included)."""
        for _time_ns, rec in self.timed_ticks():
            yield rec

    def timed_ticks(self) -> Iterator[tuple[int, TickRecord]]:
        """(log time [ns], TickRecord) per recorded tick; ticks whose messages lack fields are skipped and named in problems.

        The first such tick of each kind is named at once (a reader that stops
        at the gap, as replay does, still learns why); the count when the scan ends.
        """
        bad: dict[str, list[int]] = {}
        commands: dict[tuple, DriveCommand] = {}  # a run holds few distinct commands: build each once
        timing, sensor, actuator, state = TaskTiming.from_dict, SensorSample.from_dict, ActuatorCommand.from_dict, ControllerState.from_dict
        for tick, time_ns, inp, out, events in self.tick_payloads():
            try:
                c = inp["command"]
                key = tuple(c.items())
                command = commands.get(key)
                if command is None:
                    if len(commands) >= 4096:
                        commands.clear()
                    command = commands[key] = DriveCommand.from_dict(c)
                rec = TickRecord(timing(out["timing"]), sensor(inp["sensor"]), command, actuator(out["actuator"]), state(out["state"]),
                                 tuple(ModeEvent.from_dict(e) for e in events) if events else ())
            except (KeyError, TypeError, AttributeError) as exc:
                why = str(exc).strip("'\"")
                if why not in bad:
                    bad[why] = [tick, 0]
                    self._problem(f"tick {tick}: the recorded messages do not hold the expected fields ({why}); the tick was skipped")
                bad[why][1] += 1
                continue
            yield time_ns, rec
        for why, (first, count) in bad.items():
            if count > 1:
                self._problem(f"{count} tick(s) from tick {first} on could not be rebuilt as records: {why}")

    def message_counts(self) -> dict[str, int]:
        """Messages per topic: from the summary when the log is intact, else by scanning the chunks."""
        if self._summary_counts is not None:
            return {self.channels[cid].topic: n for cid, n in self._summary_counts.items() if cid in self.channels}
        counts = {c.topic: 0 for c in self.channels.values()}
        for channel, *_rest in self._raw_messages(None):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        return counts

    # ---------------------------------------------------------------- opening

    def _open(self) -> None:
        if self.size == 0:
            self.fatal = "empty file (0 bytes): not an MCAP log"
            return
        head = self._file.read(8)
        self.closed_by_writer = self._ends_closed()
        if head != MAGIC:
            kind = "too short to be" if len(head) < 8 else "not"
            self.fatal = f"{kind} an MCAP log (the file starts with {head[:8]!r}, an MCAP file with {MAGIC!r})"
            return
        rec = self._read_record_header(8)
        if rec is None or rec[0] != 1 or 8 + 9 + rec[1] > self.size:
            self._problem("no valid MCAP header record after the magic bytes")
        else:
            body = self._read_at(8, rec[1] + 9)
            if body is not None:
                strings = _strings(body[9:], 2)
                if strings:
                    self.profile, self.library = strings
        self._read_summary()

    def _read_summary(self) -> None:
        tail_len = 8 + 9 + 20
        if self.size < 8 + tail_len:
            self._problem(f"the log has no footer: the recording did not finish (the writer was killed or is still running); "
                          f"file size {self.size} bytes")
            return
        tail = self._read_at(self.size - tail_len, tail_len)
        if tail is None or tail[-8:] != MAGIC or tail[0] != 2:
            self._problem(f"the log has no footer: the recording did not finish (the writer was killed or is still running); "
                          f"file size {self.size} bytes")
            return
        summary_start, offset_start, crc = struct.unpack_from("<QQI", tail, 9)
        self.finished = True
        if summary_start == 0:
            return
        if not 8 <= summary_start <= self.size - tail_len:
            self._problem(f"footer points to a summary at byte {summary_start}, outside the file; ignoring the summary")
            return
        summary = self._read_at(summary_start, self.size - tail_len - summary_start)
        if summary is None:
            return
        if crc and zlib.crc32(tail[:9 + 16], zlib.crc32(summary)) != crc:
            self._problem(f"summary at byte {summary_start}: CRC mismatch; ignoring the summary and scanning the file")
            return
        chunk_offsets, metadata_offsets, counts = [], [], None
        for op, body in _iter_records(summary):
            if op == 3:
                self._add_schema(body)
            elif op == 4:
                self._add_channel(body)
            elif op == 8 and len(body) >= 24:
                chunk_offsets.append(struct.unpack_from("<Q", body, 16)[0])
            elif op == 13 and len(body) >= 16:
                metadata_offsets.append(struct.unpack_from("<QQ", body, 0))
            elif op == 11 and len(body) >= 46:
                (n,) = struct.unpack_from("<I", body, 42)
                counts = {cid: c for cid, c in struct.iter_unpack("<HQ", body[46:46 + n])} if n % 10 == 0 else None
        self._chunk_offsets = sorted(chunk_offsets)
        self._metadata_offsets = metadata_offsets
        self._summary_counts = counts

    def _ends_closed(self) -> bool:
        """The file ends with a footer record or with the closing magic: its writer finished it, so damage in it is corruption."""
        if self.size < len(MAGIC) + _TAIL_BYTES:
            return False
        tail = self._read_at(self.size - _TAIL_BYTES, _TAIL_BYTES)
        return tail is not None and (tail[:9] == _FOOTER_HEAD or tail[-len(MAGIC):] == MAGIC)

    def _cut_short(self) -> str:
        """How a record running off the end is described: the file was cut short, unless its writer finished it."""
        if self.closed_by_writer:
            return "(corrupt: the file was finished by its writer, so this length is damaged, not cut short)"
        return TRUNCATION_SAID

    # ---------------------------------------------------------------- scanning

    def _top_records(self, skip_chunks: bool) -> Iterator[tuple[int, int, bytes | None]]:
        """(opcode, offset, body) of each top-level record; chunk bodies are None when skipped.

        Damage is reported only by the full pass (skip_chunks=False), which can say which ticks it cost.
        """
        gap = self._gap if not skip_chunks else _ignore
        pos = 8
        end = self.size
        while pos < end:
            rec = self._read_record_header(pos)
            if rec is None:
                if pos + 8 == end and self._read_at(pos, 8) == MAGIC:
                    return
                gap(f"file ends at byte {end} inside a record header at byte {pos} {self._cut_short()}")
                return
            op, length = rec
            if not 1 <= op <= 15 and op < 0x80:
                nxt = self._resync(pos + 1)
                gap(f"bytes {pos}..{nxt if nxt is not None else end} are not MCAP records (corrupt data)")
                if nxt is None:
                    return
                pos = nxt
                continue
            if pos + 9 + length > end:
                nxt = self._resync(pos + 1)
                if nxt is None:
                    gap(f"file ends at byte {end} inside a {_OPNAMES.get(op, 'private')} record that starts at byte {pos} "
                              f"and should be {length + 9} bytes long {self._cut_short()}")
                    return
                gap(f"record at byte {pos} claims {length} bytes, past the end of the file (corrupt length); skipped to byte {nxt}")
                pos = nxt
                continue
            if op == 2:
                return
            if op == 15 and not skip_chunks:
                self._check_data_crc(pos)
            if op == 6 and skip_chunks:
                yield op, pos, None
            else:
                body = self._read_at(pos + 9, length)
                if body is None:
                    return
                yield op, pos, body
            pos += 9 + length

    def _check_data_crc(self, data_end: int) -> None:
        """The DataEnd record at `data_end` holds the CRC-32 of every byte before it (magic included): a mismatch is a byte
        changed after the writer wrote it, somewhere no other check covers (a message index, say). 0: none recorded."""
        body = self._read_at(data_end + 9, 4)
        if body is None:
            return
        (want,) = struct.unpack("<I", body)
        if not want or self.problems or self._pending_gaps:  # none recorded, or the damage is already found and named
            return
        crc, pos = 0, 0
        while pos < data_end:
            block = self._read_at(pos, min(1 << 20, data_end - pos))
            if block is None:
                return
            crc = zlib.crc32(block, crc)
            pos += len(block)
        if crc != want:  # every record read: no tick is lost, the file is only not what was written
            self._problem(f"the data section's CRC-32 is {crc:#010x}, not the {want:#010x} its writer recorded in DataEnd: "
                "bytes changed after the log was written (corrupt)")

    def _raw_messages(self, wanted: set[str] | None) -> Iterator[tuple[ChannelInfo, int, int, bytes]]:
        self._last_tick = None
        channels = self.channels
        unpack_rec, unpack_msg = _REC.unpack_from, _MSG.unpack_from
        if self.fatal:
            return
        for op, pos, body in self._top_records(skip_chunks=False):
            if op == 5 and len(body) >= 22:
                cid, seq, log_time, _pub = unpack_msg(body, 0)
                ch = channels.get(cid)
                if ch is not None and (wanted is None or ch.topic in wanted):
                    yield ch, log_time, seq, body[22:]
                continue
            if op == 3:
                self._add_schema(body)
            elif op == 4:
                self._add_channel(body)
            if op != 6:
                continue
            data = self._chunk_data(pos, body)
            if data is None:
                continue
            off, n = 0, len(data)
            while off + 9 <= n:
                rop, rlen = unpack_rec(data, off)
                start = off + 9
                off = start + rlen
                if off > n:
                    self._gap(f"chunk at byte {pos}: a record runs past the end of the chunk data (corrupt chunk)")
                    break
                if rop == 5:
                    if rlen < 22:
                        self._gap(f"chunk at byte {pos}: a message record of {rlen} bytes, shorter than its 22-byte header (corrupt chunk)")
                        continue
                    cid, seq, log_time, _pub = unpack_msg(data, start)
                    ch = channels.get(cid)
                    if ch is not None and (wanted is None or ch.topic in wanted):
                        yield ch, log_time, seq, data[start + 22:off]
                elif rop == 3:
                    self._add_schema(data[start:off])
                elif rop == 4:
                    self._add_channel(data[start:off])

    def _chunk_data(self, pos: int, body: bytes) -> bytes | None:
        try:
            start, end, usize, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
            compression = body[32:32 + clen].decode()
            (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
            raw = body[40 + clen:40 + clen + dlen]
            if len(raw) != dlen:
                raise ValueError("chunk data shorter than declared")
        except (struct.error, UnicodeDecodeError, ValueError) as exc:
            self._gap(f"chunk at byte {pos}: header cannot be parsed ({exc})")
            return None
        try:
            if compression == "zstd":
                data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
            elif compression == "lz4" and _lz4 is not None:
                data = _lz4.decompress(raw)
            elif compression == "":
                data = raw
            else:
                self._gap(f"chunk at byte {pos}: unsupported compression {compression!r}")
                return None
        except Exception as exc:  # noqa: BLE001 - any decompressor failure means this chunk is unreadable
            self._gap(f"chunk at byte {pos}: {compression} data cannot be decompressed ({exc})")
            return None
        if len(data) != usize:
            self._gap(f"chunk at byte {pos}: decompressed to {len(data)} bytes, the header says {usize}")
            return None
        if crc and zlib.crc32(data) != crc:
            self._gap(f"chunk at byte {pos}: CRC mismatch")
            return None
        return data

    def _resync(self, pos: int) -> int | None:
        """The offset of the next plausible chunk or metadata record at or after `pos`, or None."""
        if self._chunk_offsets:
            later = [off for off in self._chunk_offsets if off >= pos]
            return later[0] if later else None
        overlap = 64
        while pos < self.size:
            block = self._read_at(pos, min(_BLOCK + overlap, self.size - pos)) or b""
            i = 0
            while True:
                cands = [j for j in (block.find(b"\x06", i), block.find(b"\x0c", i)) if j >= 0]
                if not cands:
                    break
                j = min(cands)
                if self._plausible(pos + j):
                    return pos + j
                i = j + 1
            pos += _BLOCK
        return None

    def _plausible(self, pos: int) -> bool:
        head = self._read_at(pos, 9 + 64)
        if head is None or len(head) < 9 + 8:
            return False
        op, length = _REC.unpack_from(head, 0)
        if pos + 9 + length > self.size:
            return False
        if op == 6 and len(head) >= 9 + 36:
            start, end, usize, _crc, clen = _CHUNK_HEAD.unpack_from(head, 9)
            if start > end or usize > 1 << 32 or clen > 8 or len(head) < 9 + 32 + clen + 8:
                return False
            if head[41:41 + clen] not in (b"", b"zstd", b"lz4"):
                return False
            (dlen,) = struct.unpack_from("<Q", head, 41 + clen)
            return 32 + clen + 8 + dlen == length
        if op == 12:
            body = self._read_at(pos + 9, min(length, 1 << 20))
            return body is not None and _parse_metadata(body) is not None
        return False

    # ---------------------------------------------------------------- bookkeeping

    def _note_tick(self, tick: Any) -> None:
        """A complete tick was read: settle the description of any gap before it."""
        if not isinstance(tick, int):
            return
        if self._pending_gaps:
            if self._last_tick is None:
                lost = f"the ticks before tick {tick} could not be read"
            else:
                lost = f"{max(0, tick - self._last_tick - 1)} ticks after tick {self._last_tick} could not be read"
            for desc in self._pending_gaps:
                self._problem(f"{desc}; {lost}")
            self._pending_gaps = []
        self._last_tick = tick

    def _finish_scan(self) -> None:
        for desc in self._pending_gaps:
            after = f"after tick {self._last_tick}" if self._last_tick is not None else "in the log"
            self._problem(f"{desc}; the ticks {after} could not be read")
        self._pending_gaps = []
        for topic, n in self._json_errors.items():
            self._problem(f"{n} message(s) on {topic} are not valid JSON and were skipped")
        self._json_errors = {}

    def _gap(self, desc: str) -> None:
        self._pending_gaps.append(desc)

    def _problem(self, text: str) -> None:
        if text in self.problems:
            return
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append(text)
        else:
            self._dropped += 1
            more = f"... and {self._dropped} more problem(s)"
            if self.problems[-1].startswith("... and "):
                self.problems[-1] = more
            else:
                self.problems.append(more)

    def _add_schema(self, body: bytes) -> None:
        try:
            (sid,) = struct.unpack_from("<H", body, 0)
            name, encoding = _strings(body[2:], 2, strict=False)
            off = 2 + 8 + len(name.encode()) + len(encoding.encode())
            (n,) = struct.unpack_from("<I", body, off)
            self.schemas[sid] = (name, encoding, bytes(body[off + 4:off + 4 + n]))
        except (struct.error, TypeError, ValueError):
            self._problem("a schema record could not be parsed")

    def _add_channel(self, body: bytes) -> None:
        try:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, encoding = _strings(body[4:], 2, strict=False)
            self.channels[cid] = ChannelInfo(cid, topic, encoding, sid)
        except (struct.error, TypeError, ValueError):
            self._problem("a channel record could not be parsed")

    def _read_record_header(self, pos: int) -> tuple[int, int] | None:
        head = self._read_at(pos, 9)
        if head is None or len(head) < 9:
            return None
        return _REC.unpack(head)

    def _read_at(self, pos: int, length: int) -> bytes | None:
        length = max(0, min(length, self.size - pos))
        try:
            self._file.seek(pos)
            return self._file.read(length)
        except OSError as exc:
            self._problem(f"read error at byte {pos}: {exc.strerror or exc}")
            return None


def _ignore(_text: str) -> None:
    return None


def _iter_records(buf: bytes) -> Iterator[tuple[int, bytes]]:
    off, n = 0, len(buf)
    while off + 9 <= n:
        op, length = _REC.unpack_from(buf, off)
        if off + 9 + length > n:
            return
        yield op, buf[off + 9:off + 9 + length]
        off += 9 + length


def _strings(buf: bytes, count: int, strict: bool = True) -> list[str] | None:
    out, off = [], 0
    for _ in range(count):
        if off + 4 > len(buf):
            if strict:
                return None
            raise ValueError("truncated string")
        (n,) = struct.unpack_from("<I", buf, off)
        if off + 4 + n > len(buf):
            if strict:
                return None
            raise ValueError("truncated string")
        out.append(buf[off + 4:off + 4 + n].decode("utf-8", "replace"))
        off += 4 + n
    return out


def _parse_metadata(body: bytes) -> tuple[str, dict[str, str]] | None:
    try:
        (n,) = struct.unpack_from("<I", body, 0)
        name = body[4:4 + n].decode()
        off = 4 + n
        (maplen,) = struct.unpack_from("<I", body, off)
        off += 4
        end = off + maplen
        if end != len(body):
            return None
        out = {}
        while off < end:
            (kl,) = struct.unpack_from("<I", body, off)
            key = body[off + 4:off + 4 + kl].decode()
            off += 4 + kl
            (vl,) = struct.unpack_from("<I", body, off)
            out[key] = body[off + 4:off + 4 + vl].decode()
            off += 4 + vl
        if off != end:
            return None
        return name, out
    except (struct.error, UnicodeDecodeError):
        return None


def _json_or_str(text: str) -> Any:
    try:
        return orjson.loads(text)
    except orjson.JSONDecodeError:
        return text
