"""What a replay's live view shows beside the replayed firmware: the recording's other channels, forwarded at their log time.

Replay recomputes /firmware/input, /firmware/output and /firmware/mode; the
plant truth, the 3D robot, faults, link counters and a device's channels
exist only in the recording, so they are sent on as recorded (same topic,
schema and bytes), each once the replay has reached its log time, and the
same layout shows a replayed run as it shows a live one.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

from core.errors import NxtwayError
from core.records import TickRecord
from logs.live import ChannelSpec, LiveServer, LogFunction
from logs.reader import LogReader
from logs.schemas import INPUT_TOPIC, MODE_TOPIC, OUTPUT_TOPIC

REPLAYED_TOPICS = frozenset({INPUT_TOPIC, OUTPUT_TOPIC, MODE_TOPIC})


def recorded_channels(path: str | os.PathLike) -> list[ChannelSpec]:
    """The recording's channels a replay forwards (all but the replayed ones), from its summary, for the live view to
    declare before it listens; none if the log cannot be read (the replay says why) or has no summary (then they are
    made as their first message comes)."""
    try:
        with LogReader(path) as reader:
            return [_spec(reader, info) for info in reader.channels.values() if info.topic not in REPLAYED_TOPICS]
    except (NxtwayError, OSError):
        return []


def _spec(reader: LogReader, info) -> ChannelSpec:
    name, encoding, data = reader.schemas.get(info.schema_id, ("", "", b""))
    return info.topic, name, encoding, data, info.message_encoding


class RecordedChannels:
    """An observer of the replay run: publishes the recording's other messages up to each tick's log time; `close()` sends the rest."""

    def __init__(self, path: str | os.PathLike, live: LiveServer) -> None:
        self._reader = LogReader(path)
        self._live = live
        self._logs: dict[str, LogFunction] = {}
        self._messages: Iterator[tuple[str, int, int, bytes]] = self._reader.raw_messages()
        self._next: tuple[str, int, int, bytes] | None = next(self._messages, None)

    def __call__(self, rec: TickRecord, time_ns: int) -> None:
        """Take one replayed tick: send what was recorded up to its time."""
        self._send_until(time_ns)

    def close(self) -> None:
        """Send the messages after the last replayed tick, then close the recording."""
        self._send_until(None)
        self._reader.close()

    def _send_until(self, time_ns: int | None) -> None:
        message = self._next
        while message is not None and (time_ns is None or message[1] <= time_ns):
            topic, log_time, _seq, data = message
            if topic not in REPLAYED_TOPICS:
                log = self._logs.get(topic) or self._channel(topic)
                log(data, log_time=log_time)
            message = next(self._messages, None)
        self._next = message

    def _channel(self, topic: str) -> LogFunction:
        reader = self._reader
        info = next(c for c in reader.channels.values() if c.topic == topic)
        log = self._logs[topic] = self._live.channel(*_spec(reader, info))
        return log
