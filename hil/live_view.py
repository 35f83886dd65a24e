"""A live view of a running session in Foxglove: the Foxglove WebSocket protocol, served by the
official SDK (``foxglove-sdk``, the optional ``live`` extra).

Every message the session's :class:`logs.Recorder` writes is also logged to the server, as the
same bytes with the same schema (protobuf, the file descriptor set of the MCAP) and the same log
time: what Foxglove shows live is what the MCAP holds. In Foxglove: *Open connection* ->
*Foxglove WebSocket* -> ``ws://HOST:PORT``; the replay layout (``hil/layouts``) works unchanged.

What it does not do: it keeps no history (a client sees the messages from the time it
connects, and ``/groundtruth/landmarks`` only if it was connected when it was sent, at the
start); it offers no services or parameters; it does not throttle for a slow client (the SDK's
own per-client queue drops the oldest messages, see its documentation).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

from hil.config import ConfigFileError

LOG = logging.getLogger(__name__)

#: the port Foxglove proposes for a Foxglove WebSocket connection
DEFAULT_PORT = 8765


@dataclass(frozen=True)
class LiveViewAddress:
    host: str
    port: int

    @classmethod
    def parse(cls, spec: str) -> LiveViewAddress:
        """``PORT`` (on 127.0.0.1), ``HOST:PORT`` or ``:PORT`` (every interface: 0.0.0.0);
        port 0 picks a free one."""
        host, sep, port_s = spec.rpartition(":")
        if not sep:
            host = "127.0.0.1"
        elif not host:
            host = "0.0.0.0"
        try:
            port = int(port_s)
        except ValueError:
            raise ConfigFileError(
                f"--live-view {spec!r}: expected PORT or HOST:PORT (e.g. {DEFAULT_PORT})"
            ) from None
        if not 0 <= port <= 65535:
            raise ConfigFileError(f"--live-view {spec!r}: port must be 0-65535")
        return cls(host, port)


class FoxgloveLiveView:
    """The server and one SDK channel per topic (made on the topic's first message).

    :meth:`publish` is a :meth:`logs.Recorder.add_listener` listener: it never raises (a
    failure is counted in ``errors`` and logged once per topic)."""

    def __init__(self, address: LiveViewAddress, *, name: str = "hil") -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigFileError(
                "--live-view needs the Foxglove SDK: pip install 'hil-slam-stack[live]' "
                "(or foxglove-sdk)"
            ) from None
        self._fg = foxglove
        #: this view's own channels and server (not the SDK's global context)
        self._context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=address.host,
                                                port=address.port, context=self._context)
        except Exception as exc:  # the SDK's error for a port in use, a bad host, ...
            raise ConfigFileError(
                f"--live-view {address.host}:{address.port}: cannot serve: {exc}") from None
        self.host = address.host
        self.port = int(self.server.port)
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.messages = 0
        self.errors = 0
        self._failed_topics: set[str] = set()
        self._closed = False

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"ws://{host}:{self.port}"

    def publish(self, topic: str, schema_name: str, schema_data: bytes, data: bytes,
                log_time_ns: int) -> None:
        try:
            with self._lock:
                if self._closed:
                    return
                channel = self._channels.get(topic)
                if channel is None:
                    fg = self._fg
                    channel = self._channels[topic] = fg.Channel(
                        topic, message_encoding="protobuf", context=self._context,
                        schema=fg.Schema(name=schema_name, encoding="protobuf",
                                         data=bytes(schema_data)))
                channel.log(bytes(data), log_time=log_time_ns)
                self.messages += 1
        except Exception as exc:
            self.errors += 1
            if topic not in self._failed_topics:
                self._failed_topics.add(topic)
                LOG.warning("live view: cannot send %s: %s: %s", topic, type(exc).__name__,
                            exc)

    def report(self) -> dict[str, Any]:
        return {"url": self.url, "messages": self.messages, "errors": self.errors,
                "channels": len(self._channels)}

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for channel in self._channels.values():
                try:
                    channel.close()
                except Exception as exc:  # closing is best effort
                    LOG.debug("live view: closing a channel: %s", exc)
        try:
            self.server.stop()
        except Exception as exc:
            LOG.debug("live view: stopping the server: %s", exc)


def add_live_view_argument(p: Any) -> None:
    """``--live-view [HOST:]PORT`` on a command's parser."""
    p.add_argument("--live-view", default=None, metavar="[HOST:]PORT",
                   help="also serve every message live to Foxglove (Foxglove WebSocket, "
                   f"e.g. {DEFAULT_PORT}: ws://127.0.0.1:{DEFAULT_PORT}; :PORT on every "
                   "interface); needs the 'live' extra (foxglove-sdk)")


def open_live_view(spec: str | None, *, name: str) -> FoxgloveLiveView | None:
    """The view of ``--live-view`` (None without it); ConfigFileError when it cannot serve."""
    if spec is None:
        return None
    return FoxgloveLiveView(LiveViewAddress.parse(spec), name=name)
