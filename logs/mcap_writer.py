"""A small, fast, spec-conformant MCAP writer for per-tick logging.

mcap's own ``Writer`` builds a ``Message`` dataclass and several struct
packs per message (about 3.5 us); at three messages per 4 ms tick that alone
would eat the SIL logging budget. This writer keeps mcap's record classes
for everything written rarely (header, schemas, channels, metadata, chunk
and summary records) and packs only the per-message path by hand (about
0.7 us). Records go straight to the file descriptor as each chunk completes
(no user-space buffer), so a process killed hard leaves every completed
chunk readable. The file is written as `NAME.partial.mcap` and renamed into
place when finished (logs.log_file). Every write and the bookkeeping around
it run under `core.interrupts.held()`, so Ctrl-C or SIGTERM never lands in
the middle of one; a failed write (a full disk) ends the writing with one
clear error, and what was written stays readable.
"""

from __future__ import annotations

import os
import struct
import sys
import zlib
from array import array

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from core.interrupts import held
from logs.log_file import LogFile, LogWriteError

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_INDEX_HEADER = struct.Struct("<BQHI")  # opcode, record length, channel id, records byte length
_NO_TIME = 2**64 - 1
_SWAP = sys.byteorder != "little"


class McapFileWriter:
    """Writes one MCAP file: zstd chunks with message indexes, then summary, chunk indexes and statistics."""

    def __init__(self, path: str | os.PathLike, *, profile: str = "", library: str = "", chunk_size: int = 1 << 20, zstd_level: int = 1) -> None:
        self._file = LogFile(path)
        self.path = self._file.path
        self._fd: int | None = self._file.fd
        self._failed: LogWriteError | None = None
        self._pos = 0
        self._data_crc = 0
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._chunk = bytearray()
        self._chunk_index: dict[int, array] = {}
        self._chunk_start = _NO_TIME
        self._chunk_end = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._message_counts: dict[int, int] = {}
        self._message_start = _NO_TIME
        self._message_end = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        with held():
            try:
                self._write(MAGIC)
                self._write_record(Header(profile=profile, library=library))
            except BaseException:
                self._fd = None
                self._file.discard()
                raise

    @property
    def closed(self) -> bool:
        """True once finish() has run (or the file could not be finished)."""
        return self._fd is None

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema (written at once, outside any chunk, and again in the summary); returns its id."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        with held():
            self._write_record(schema)
            self._schemas.append(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None) -> int:
        """Add a channel (written at once, outside any chunk, so a damaged chunk never hides it); returns its id."""
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata or {}))
        with held():
            self._write_record(channel)
            self._channels.append(channel)
            self._message_counts[channel.id] = 0
            self._chunk_index[channel.id] = array("Q")
        return channel.id

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, sequence: int = 0) -> None:
        """Append one message to the chunk in progress (publish time = log time); call it inside `held()` (the recorder does)."""
        chunk = self._chunk
        offset = len(chunk)
        chunk += _MESSAGE_HEADER.pack(5, 22 + len(data), channel_id, sequence, log_time_ns, log_time_ns) + data
        self._chunk_index[channel_id].extend((log_time_ns, offset))
        if offset >= self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record now (outside the chunks) and index it in the summary."""
        with held():
            offset = self._pos
            length = self._write_record(Metadata(name=name, metadata=data))
            self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def flush(self) -> None:
        """Close the chunk in progress and write it, so everything logged so far is on disk."""
        with held():
            self._finish_chunk()

    def finish(self) -> None:
        """Write the last chunk, data end, summary, footer and closing magic, then put the file in place; safe to call twice.

        After a failed write (a full disk) the file is not put in place: it stays NAME.partial.mcap with what was written,
        which reads as incomplete, and a log already at NAME is untouched.
        """
        if self._fd is None:
            return
        with held():
            try:
                if self._failed is None:
                    self._finish_chunk()
                    self._write_record(DataEnd(data_section_crc=self._data_crc))
                    self._write_summary()
            finally:
                self._fd = None
                if self._failed is None:
                    self._file.commit()
                else:
                    self._file.keep_unfinished()

    def _finish_chunk(self) -> None:
        """Write the chunk in progress and its message indexes as one write (callers hold Ctrl-C/SIGTERM off).

        An interrupt can therefore never leave a half-written chunk or one that is
        on disk but missing from the summary (or written twice).
        """
        if not self._chunk:
            return
        if self._failed is not None:
            raise self._failed
        times = [entries[0::2] for entries in self._chunk_index.values() if entries]
        self._chunk_start = min(min(t) for t in times)
        self._chunk_end = max(max(t) for t in times)
        data = bytes(self._chunk)
        compressed = self._compressor.compress(data)
        builder = RecordBuilder()
        Chunk(compression="zstd", data=compressed, message_start_time=self._chunk_start, message_end_time=self._chunk_end,
              uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data)).write(builder)
        chunk_record = builder.end()
        chunk_offset = self._pos
        index_start = pos = chunk_offset + len(chunk_record)
        index_offsets: dict[int, int] = {}
        parts = [chunk_record]
        for channel_id, entries in self._chunk_index.items():
            if not entries:
                continue
            body = (array("Q", entries) if _SWAP else entries)
            if _SWAP:
                body.byteswap()
            body = body.tobytes()
            record = _MESSAGE_INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 6 + len(body), channel_id, len(body)) + body
            index_offsets[channel_id] = pos
            pos += len(record)
            parts.append(record)
        index = ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end, chunk_start_offset=chunk_offset,
            chunk_length=len(chunk_record), message_index_offsets=index_offsets, message_index_length=pos - index_start,
            compression="zstd", compressed_size=len(compressed), uncompressed_size=len(data))
        self._write(b"".join(parts))
        self._chunk_indexes.append(index)
        self._message_start = min(self._message_start, self._chunk_start)
        self._message_end = max(self._message_end, self._chunk_end)
        self._chunk.clear()
        for channel_id, entries in self._chunk_index.items():
            self._message_counts[channel_id] += len(entries) // 2
            del entries[:]
        self._chunk_start = _NO_TIME
        self._chunk_end = 0

    def _write_summary(self) -> None:
        summary_start = self._pos
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def add_group(opcode: Opcode, records) -> None:
            """Write one summary group and remember its summary offset."""
            start = builder.count
            for rec in records:
                rec.write(builder)
            if builder.count > start:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start, group_length=builder.count - start))

        message_count = sum(self._message_counts.values())
        stats = Statistics(
            message_count=message_count, schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=0, metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._message_start if message_count else 0, message_end_time=self._message_end,
            channel_message_counts=dict(self._message_counts))
        add_group(Opcode.SCHEMA, self._schemas)
        add_group(Opcode.CHANNEL, self._channels)
        add_group(Opcode.STATISTICS, [stats])
        add_group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        add_group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        footer_prefix = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start)
        summary_crc = zlib.crc32(footer_prefix, zlib.crc32(summary))
        footer = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=summary_crc).write(footer)
        self._write(summary + footer.end() + MAGIC, data_section=False)

    def _write_record(self, record) -> int:
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._write(data)
        return len(data)

    def _write(self, data: bytes, data_section: bool = True) -> None:
        if self._failed is not None:
            raise self._failed
        view = memoryview(data)
        try:
            while view:
                written = os.write(self._fd, view)
                view = view[written:]
        except OSError as exc:
            kept = self._file.partial
            where = f"what was written before is in {kept}" if kept is not None else "it holds what was written before"
            self._failed = LogWriteError(f"cannot write log {self.path}: {exc.strerror or exc}; {where}")
            raise self._failed from exc
        if data_section:
            self._data_crc = zlib.crc32(data, self._data_crc)
        self._pos += len(data)
