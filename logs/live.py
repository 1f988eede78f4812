"""The live view: a run's log messages served to Foxglove over WebSocket as they are written (foxglove-sdk).

`LiveWriter` has the message-writing interface of `McapFileWriter`, so the
Recorder hands Foxglove exactly the topics, schemas and encoded bytes it
writes to the file (`TeeWriter` feeds both). The SDK keeps a bounded queue per
client and drops the oldest data message when a client does not keep up, so
no client, late, gone or stalled, can hold up the run; a failure of the live
side ends the live view with a warning, never the run or its log.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from core.errors import ConfigError, NxtwayError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
LIVE_EXTRA = "pip install 'nxtway[live]' (from a checkout: pip install '.[live]')"
DRAIN_S = 0.5  # at the end, how long subscribed clients get to receive what is still queued for them
STOP_S = 2.0  # then how long the server gets to close its connections

LogFunction = Callable[..., None]
# (topic, schema name, schema encoding, schema data, message encoding): one channel, as the MCAP log's Channel and Schema records have it
ChannelSpec = tuple[str, str, str, bytes, str]


def parse_address(text: str) -> tuple[str, int]:
    """'[HOST:]PORT' -> (host, port); the host defaults to the loopback address, port 0 picks a free one."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"--live {text!r}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"--live {text!r}: the port must be in 0..65535")
    return host, port


class _Subscriptions:
    """The SDK's server listener: how many client subscriptions each channel (by SDK channel id) has now.

    Publishing checks this first: the SDK's own log() costs some 2 us a message
    even with nobody subscribed, a dict lookup here 0.05 us.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.by_channel: dict[int, int] = {}

    @property
    def count(self) -> int:
        """All subscriptions, over every channel."""
        return sum(self.by_channel.values())

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self.by_channel[channel.id] = self.by_channel.get(channel.id, 0) + 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            left = self.by_channel.get(channel.id, 0) - 1
            if left > 0:
                self.by_channel[channel.id] = left
            else:
                self.by_channel.pop(channel.id, None)


class LiveServer:
    """A Foxglove WebSocket server with its own SDK context; `channel()` makes a topic, `close()` drains and stops it (bounded in time).

    `channels` are the run's channels, made on the context before the server
    listens: foxglove-sdk 0.30 advertises a context's channels to a client as it
    connects, before it reads anything the client sends, so a subscription to
    them always finds them; a channel made while a client is connected is
    advertised to it from the thread that makes it, and a subscribe sent the
    instant that advertisement arrives can reach the server before the channel
    is in its map for that client ("Unknown channel ID"). The server binds its
    address here, at once: an address in use is an error before any log.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = "nxtway", channels: Iterable[ChannelSpec] = ()) -> None:
        try:
            import foxglove
        except ImportError:
            raise NxtwayError(f"--live needs the Foxglove SDK (foxglove-sdk), which is not installed: {LIVE_EXTRA}") from None
        self._fox = foxglove
        self._context = foxglove.Context()
        self._subscriptions = _Subscriptions()
        self._topics: dict[ChannelSpec, LogFunction] = {}
        self._channels: list[Any] = []
        self._closed = False
        self._server: Any = None
        self.late_topics: list[str] = []  # topics made after the server started listening (not declared in `channels`)
        for spec in channels:
            self.channel(*spec)
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                                 server_listener=self._subscriptions)
        except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError (address in use, bad host) and others
            self._close_channels()
            raise NxtwayError(f"--live {host}:{port}: cannot serve the live view: {exc}") from None
        self.host = host
        self.port: int = self._server.port

    @property
    def url(self) -> str:
        """The address a Foxglove client opens."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def subscriptions(self) -> int:
        """How many channel subscriptions clients hold now."""
        return self._subscriptions.count

    @property
    def subscribed_channels(self) -> dict[int, int]:
        """{SDK channel id: subscriptions} of the channels some client subscribes to now (the live dict, empty while none does)."""
        return self._subscriptions.by_channel

    def channel(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes, message_encoding: str) -> LogFunction:
        """publish(data: bytes, log_time=ns) for `topic`; a channel already made with the same topic, schema and encoding
        is shared, not advertised twice."""
        spec = (topic, schema_name, schema_encoding, bytes(schema_data), message_encoding)
        known = self._topics.get(spec)
        if known is not None:
            return known
        if self._server is not None:
            self.late_topics.append(topic)
        fox = self._fox
        schema = fox.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
        channel = fox.Channel(topic, schema=schema, message_encoding=message_encoding, context=self._context)
        self._channels.append(channel)
        publish = self._topics[spec] = _publisher(channel.log, channel.id(), topic, self._subscriptions.by_channel)
        return publish

    def writer(self) -> LiveWriter:
        """A writer with McapFileWriter's message interface publishing on this server."""
        return LiveWriter(self)

    def _close_channels(self) -> None:
        for channel in self._channels:
            try:
                channel.close()
            except Exception:  # noqa: BLE001 - closing the live view must never fail a run
                pass
        self._channels.clear()
        self._topics.clear()

    def close(self) -> None:
        """Give subscribed clients DRAIN_S to receive what is queued, then stop the server; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.subscriptions:
                time.sleep(DRAIN_S)
        finally:  # Ctrl-C in the drain still closes the server
            self._close_channels()
            # foxglove-sdk 0.30's stop() waits for every client's pending writes: with a client that stopped reading it never returns
            stopping = threading.Thread(target=self._stop_server, name="nxtway-live-stop", daemon=True)
            stopping.start()
            stopping.join(STOP_S)
            if stopping.is_alive():
                print(f"nxtway: warning: the live view did not close within {STOP_S:g} s (a client stopped reading); left to the process exit",
                      file=sys.stderr)

    def _stop_server(self) -> None:
        if self._server is None:
            return
        try:
            self._server.stop()
        except Exception:  # noqa: BLE001 - closing the live view must never fail a run
            pass

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _publisher(log: LogFunction, channel_id: int, topic: str, subscribed: dict[int, int]) -> LogFunction:
    """log(data, log_time=ns) that hands the message to the SDK only while some client subscribes to the channel.

    Its first failure ends this channel's live stream with a warning; it is never raised into the run.
    """
    failed = False

    def publish(data: bytes, log_time: int) -> None:
        nonlocal failed
        if channel_id in subscribed and not failed:
            try:
                log(data, log_time=log_time)
            except Exception as exc:  # noqa: BLE001 - the stream observes the run, it never stops it
                failed = True
                print(f"nxtway: warning: the live view stopped sending {topic}: {exc}", file=sys.stderr)
    return publish


class LiveWriter:
    """McapFileWriter's schema/channel/message calls, published live; metadata has no live form and is skipped."""

    def __init__(self, server: LiveServer) -> None:
        self._server = server
        self.subscribed = server.subscribed_channels
        self._schemas: list[tuple[str, str, bytes]] = []
        self._logs: list[LogFunction] = []

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Remember a schema; its id (from 1, as in MCAP) is what register_channel takes."""
        self._schemas.append((name, encoding, data))
        return len(self._schemas)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None) -> int:
        """Advertise a topic; its id (from 0) is what add_message takes."""
        name, encoding, data = self._schemas[schema_id - 1]
        self._logs.append(self._server.channel(topic, name, encoding, data, message_encoding))
        return len(self._logs) - 1

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, sequence: int = 0) -> None:
        """Publish one message (to the clients subscribed to its channel; never raises into the run)."""
        self._logs[channel_id](data, log_time=log_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Metadata is the file's alone."""

    def flush(self) -> None:
        """Nothing is held back: each message is queued to the clients as it comes."""

    def finish(self) -> None:
        """Nothing: the channels stay advertised until the server closes (after its drain), and a next run on the same server shares them."""


class TeeWriter:
    """A file writer and a live writer as one: every schema, channel and message goes to both; the file's ids are the ones returned."""

    def __init__(self, file_writer: Any, live_writer: LiveWriter) -> None:
        self._file = file_writer
        self._file_add = file_writer.add_message
        self._live = live_writer
        self._live_add = live_writer.add_message
        self._subscribed = live_writer.subscribed
        self._live_schema: dict[int, int] = {}
        self._live_channel: dict[int, int] = {}

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register in both; the file's schema id."""
        sid = self._file.register_schema(name, encoding, data)
        self._live_schema[sid] = self._live.register_schema(name, encoding, data)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None) -> int:
        """Register in both; the file's channel id."""
        cid = self._file.register_channel(topic, message_encoding, schema_id, metadata)
        self._live_channel[cid] = self._live.register_channel(topic, message_encoding, self._live_schema[schema_id], metadata)
        return cid

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, sequence: int = 0) -> None:
        """Write to the file, then publish (skipped at once while no client subscribes to anything)."""
        self._file_add(channel_id, log_time_ns, data, sequence)
        if self._subscribed:
            self._live_add(self._live_channel[channel_id], log_time_ns, data, sequence)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Metadata goes to the file."""
        self._file.add_metadata(name, data)

    def flush(self) -> None:
        """Flush the file."""
        self._file.flush()

    def finish(self) -> None:
        """Finish the file, then end the live channels (whatever happened to the file)."""
        try:
            self._file.finish()
        finally:
            self._live.finish()
