"""A Foxglove WebSocket client for the tests and benchmarks of the live view (the `websockets` package, not the SDK).

It speaks the protocol as the Foxglove SDK documents it (subprotocol
"foxglove.sdk.v1"): JSON text ops (serverInfo, advertise, unadvertise,
subscribe) and binary message-data frames (opcode 1, subscription id u32,
log time u64, payload), independently of the server side it checks.
"""

from __future__ import annotations

import contextlib
import json
import re
import struct
import subprocess
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from hil_testing.harness import readline_within

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 1
_MESSAGE_HEAD = struct.Struct("<BIQ")
_URL = re.compile(r"live view on (ws://\S+)")


@dataclass
class Received:
    """One message as the client got it."""

    topic: str
    log_time_ns: int
    payload: bytes


def live_url(proc: subprocess.Popen, timeout_s: float = 60.0) -> str:
    """Read a command's stderr until it announces its live view; the URL (AssertionError if it ends or stays silent)."""
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = readline_within(proc, proc.stderr, max(0.0, deadline - time.monotonic()))
        if not line:
            raise AssertionError(f"the command ended without a live view (exit {proc.wait()}): {''.join(seen)}")
        seen.append(line)
        found = _URL.search(line)
        if found:
            return found.group(1)
    raise AssertionError(f"no live view announced within {timeout_s:g} s: {''.join(seen)}")


@dataclass
class FoxgloveClient:
    """One connection: the channels advertised so far, subscriptions by id, and the messages received."""

    url: str
    max_queue: int | None = 4096  # 1 and keepalive False: a client that stops reading (its library reads one frame ahead, then nothing)
    keepalive: bool = True
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    server_info: dict[str, Any] | None = None
    advertised: dict[str, dict[str, Any]] = field(default_factory=dict)  # every channel ever advertised, by topic
    advertisements: list[list[str]] = field(default_factory=list)  # the topics of each advertise op, in arrival order
    statuses: list[dict[str, Any]] = field(default_factory=list)  # every status op the server sent (errors such as "Unknown channel ID: 3")
    unadvertised: set[int] = field(default_factory=set)  # ids of the channels the server unadvertised (closed)
    _subscriptions: dict[int, str] = field(default_factory=dict)
    _sub_of_channel: dict[int, int] = field(default_factory=dict)
    _stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)
    _ws: ClientConnection | None = None

    def connect(self, timeout_s: float = 30.0) -> FoxgloveClient:
        """Open the connection, retrying while the server is not listening yet."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._ws = self._stack.enter_context(connect(self.url, subprotocols=[SUBPROTOCOL], max_queue=self.max_queue, open_timeout=timeout_s,
                                                              ping_interval=20 if self.keepalive else None))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        assert self._ws.subprotocol == SUBPROTOCOL, self._ws.subprotocol
        return self

    def close(self) -> None:
        """Close the connection."""
        self._stack.close()

    def subscribe(self, topics: list[str], timeout_s: float = 30.0) -> dict[str, dict[str, Any]]:
        """Wait until every topic is advertised, subscribe to them; {topic: its advertised channel}."""
        deadline = time.monotonic() + timeout_s
        while not set(topics) <= {c["topic"] for c in self.channels.values()}:
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"not advertised within {timeout_s:g} s: {set(topics) - {c['topic'] for c in self.channels.values()}}"
            self._handle(self._ws.recv(timeout=remaining))
        wanted = {c["topic"]: c for c in self.channels.values() if c["topic"] in topics}
        for channel in wanted.values():
            sub_id = len(self._subscriptions) + 1
            self._subscriptions[sub_id] = channel["topic"]
            self._sub_of_channel[channel["id"]] = sub_id
            self._send_subscribe(channel["id"])
        return wanted

    def unknown_channel_statuses(self) -> list[str]:
        """The server's "Unknown channel ID" answers to this client's subscriptions."""
        return [s.get("message", "") for s in self.statuses if s.get("message", "").startswith("Unknown channel ID")]

    def refused_open_channels(self) -> list[int]:
        """The channels whose subscription the server refused as unknown although it never unadvertised them (a channel closed
        as the run ends, its unadvertisement crossing the subscription, is no such case)."""
        ids = [int(m.rsplit(":", 1)[1]) for m in self.unknown_channel_statuses() if m.rsplit(":", 1)[1].strip().isdigit()]
        return [i for i in ids if i not in self.unadvertised]

    def _send_subscribe(self, channel_id: int) -> None:
        self._ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": self._sub_of_channel[channel_id], "channelId": channel_id}]}))

    def receive_all(self, timeout_s: float = 120.0) -> list[Received]:
        """Every message until the server closes the connection (the run ended), in arrival order."""
        got: list[Received] = []
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                remaining = deadline - time.monotonic()
                assert remaining > 0, f"the server did not close the connection within {timeout_s:g} s"
                message = self._handle(self._ws.recv(timeout=remaining))
                if message is not None:
                    got.append(message)
        except ConnectionClosed:
            return got

    def _handle(self, frame: str | bytes) -> Received | None:
        if isinstance(frame, str):
            op = json.loads(frame)
            if op.get("op") == "serverInfo":
                self.server_info = op
            elif op.get("op") == "advertise":
                self.advertisements.append([channel["topic"] for channel in op["channels"]])
                for channel in op["channels"]:
                    self.channels[channel["id"]] = channel
                    self.advertised[channel["topic"]] = channel
            elif op.get("op") == "status":
                self.statuses.append(op)  # kept, never acted on: a subscription the server refused stays refused
            elif op.get("op") == "unadvertise":
                for cid in op["channelIds"]:
                    self.channels.pop(cid, None)
                    self.unadvertised.add(cid)
            return None
        if frame[0] != MESSAGE_DATA:
            return None
        _op, sub_id, log_time = _MESSAGE_HEAD.unpack_from(frame)
        return Received(self._subscriptions[sub_id], log_time, bytes(frame[_MESSAGE_HEAD.size:]))
