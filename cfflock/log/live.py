"""Live view: the run's topics served over the Foxglove WebSocket protocol while it flies (``--live``).

Why it looks like this:
* foxglove-sdk's server (Rust, its own threads) does the protocol: ``serverInfo``, ``advertise``, subscriptions,
  one queue per client. A message goes out only to a client that subscribed to its channel; with nobody
  subscribed :meth:`LiveServer.log` returns before encoding anything.
* The loop never waits on a viewer: ``Channel.log`` hands the bytes to the per-client queues and returns. A
  slow or vanished client costs bounded memory: its queue holds at most ``message_backlog_size`` messages
  (BACKLOG) and the SDK drops the oldest data message when it is full (a full control queue disconnects the
  client), so the memory is at most BACKLOG times the largest message per client.
* The payloads, schemas and log times are the recorder's (``cfflock.log.schema``): a viewer sees what the log
  will hold. With the recorder on too, :class:`Tee` encodes a payload once for both.
* Bound to 127.0.0.1 unless asked: a ground station's flight data is not for the whole network by default.
* Some topics are said once (/mission at the start): the server keeps the last message of each (LATCHED) and
  sends it again when a viewer subscribes, so a viewer that connects mid-flight sees the mission too.
"""

from __future__ import annotations

import json
import logging
import re
import time
from typing import Any

from cfflock.errors import UsageError
from cfflock.log.schema import ALL_SCHEMAS, TOPIC_SCHEMAS, V1_TOPIC_SCHEMAS, complete_payload, encode_json, log_time

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
BACKLOG = 256  # messages queued per client before the oldest is dropped
#: advertised from the start, so a viewer that connects before take-off can subscribe to everything
LIVE_TOPICS = tuple(t for t in TOPIC_SCHEMAS if t not in V1_TOPIC_SCHEMAS and t != "/summary")
#: logged once per flight: the last message is re-sent to each viewer that subscribes later
LATCHED = ("/mission",)


class _Resend:
    """foxglove's ServerListener: a subscription to a latched topic gets its last message again."""

    def __init__(self, live: LiveServer) -> None:
        self.live = live

    def on_subscribe(self, client: Any, channel: Any) -> None:
        last = self.live._latched.get(channel.topic)
        if last is not None:
            self.live._channel(channel.topic).log(last[0], log_time=last[1])


def parse_address(text: str) -> tuple[str, int]:
    """``--live [HOST:]PORT`` as (host, port); a mistake is a one-line UsageError."""
    m = re.fullmatch(r"(?:\[?([^\s\]]*?)\]?:)?(\d{1,5})", text.strip())
    if m is None or not 0 <= int(m.group(2)) <= 65535:
        raise UsageError(f"--live {text}: expected [HOST:]PORT, e.g. {DEFAULT_ADDRESS} or 8765")
    return m.group(1) or DEFAULT_HOST, int(m.group(2))


class _RateLimit(logging.Filter):
    """The SDK logs every failed send to a viewer that went away (through Python logging, ``foxglove.*``): one
    line per message and client until it is dropped. A flight's terminal gets at most one such line per
    ``every_s``; the rest are counted."""

    def __init__(self, every_s: float = 10.0) -> None:
        super().__init__()
        self.every_s, self.suppressed, self._last = every_s, 0, -float("inf")

    def filter(self, record: logging.LogRecord) -> bool:
        now = time.monotonic()
        if now - self._last < self.every_s:
            self.suppressed += 1
            return False
        self._last = now
        return True


def _quiet_sdk_log() -> None:
    """The SDK's records (``foxglove.*``) go to stderr through one handler with the rate limit, not further up."""
    sdk = logging.getLogger("foxglove")
    if not any(isinstance(f, _RateLimit) for h in sdk.handlers for f in h.filters):
        h = logging.StreamHandler()
        h.setFormatter(logging.Formatter("cfflock live view: %(message)s (further such lines within 10 s left out)"))
        h.addFilter(_RateLimit())
        sdk.addHandler(h)
        sdk.propagate = False


class LiveServer:
    """A Foxglove WebSocket server with one JSON channel per cfflock topic (the log's embedded schemas)."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = "cfflock",
                 backlog: int = BACKLOG) -> None:
        try:
            import foxglove
        except ImportError as exc:  # pragma: no cover - a dependency; only a broken install lacks it
            raise UsageError(f"--live needs foxglove-sdk ({exc}); pip install foxglove-sdk") from None
        self._fg = foxglove
        _quiet_sdk_log()
        self.context = foxglove.Context()
        self._latched: dict[str, tuple[bytes, int]] = {}  # topic -> (the last message, its log time)
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                                message_backlog_size=backlog, server_listener=_Resend(self))
        except Exception as exc:  # noqa: BLE001 - port taken, host unknown: the user's to fix
            raise UsageError(f"--live {host}:{port}: cannot serve there ({exc})") from None
        self.host, self.port = host, int(self.server.port)
        self.created_unix_ns = time.time_ns()
        self.start_unix_ns: int | None = None
        self._channels: dict[str, Any] = {}
        for topic in LIVE_TOPICS:
            self._channel(topic)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _channel(self, topic: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            name = TOPIC_SCHEMAS.get(topic, "cfflock.Any")
            schema = self._fg.Schema(name=name, encoding="jsonschema",
                                     data=json.dumps(ALL_SCHEMAS[name], separators=(",", ":")).encode())
            ch = self._channels[topic] = self._fg.Channel(topic, schema=schema, message_encoding="json",
                                                          context=self.context)
        return ch

    def start(self, start_unix_ns: int | None = None) -> None:
        """Mission time 0 (as the recorder's :meth:`~cfflock.log.writer.Recorder.start`)."""
        if self.start_unix_ns is None:
            self.start_unix_ns = int(time.time_ns() if start_unix_ns is None else start_unix_ns)

    def log_time(self, t: float) -> int:
        return time.time_ns() if self.start_unix_ns is None else log_time(self.start_unix_ns, t)

    def wants(self, topic: str) -> bool:
        """Someone is subscribed to ``topic`` (or it is latched: kept for a viewer that subscribes later)."""
        return topic in LATCHED or self._channel(topic).has_sinks()

    def log(self, topic: str, t: float, payload: dict | None, data: bytes | None = None) -> None:
        """Send one message to the clients subscribed to ``topic`` (nothing is encoded for no one)."""
        ch = self._channel(topic)
        if not ch.has_sinks() and topic not in LATCHED:
            return
        lt = self.log_time(t)
        data = data if data is not None else encode_json(complete_payload(topic, lt, payload))
        if topic in LATCHED:
            self._latched[topic] = (data, lt)
        ch.log(data, log_time=lt)

    def close(self, summary: dict | None = None) -> None:
        self.server.stop()


class Tee:
    """The recorder and the live view as one sink (the RecorderSink's and the journal's): each payload is
    encoded once, in the loop's thread, when a viewer wants it, and the recorder writes the same bytes."""

    def __init__(self, rec: Any, live: LiveServer) -> None:
        self.rec, self.live = rec, live

    @property
    def start_unix_ns(self) -> int | None:
        return self.rec.start_unix_ns

    def start(self, start_unix_ns: int | None = None) -> None:
        t0 = time.time_ns() if start_unix_ns is None else start_unix_ns
        self.rec.start(t0)
        self.live.start(t0)

    def log(self, topic: str, t: float, payload: dict | None, data: bytes | None = None) -> None:
        live = self.live
        if data is None and live.wants(topic):
            lt = live.log_time(t)
            payload = complete_payload(topic, lt, payload)
            data = encode_json(payload)
        if data is not None:
            live.log(topic, t, payload, data)
        self.rec.log(topic, t, payload, data)


__all__ = ["BACKLOG", "DEFAULT_ADDRESS", "LIVE_TOPICS", "LiveServer", "Tee", "parse_address"]
