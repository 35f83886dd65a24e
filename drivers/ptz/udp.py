"""VISCA over IP's transport: a UDP socket the PTZ driver reads and writes like a serial port,
tapped like one.

Public API (stable)::

    parse_udp_address(text) -> (host, port)   # "udp://h:p", "h:p", "h" (port 52381), "[::1]:p"
    open_udp(address, *, tap=None, clock=None, topic_prefix=None, timeout=0.0) -> UdpPort
    UdpPort: .write(datagram) -> int; .read(size=65536) -> bytes (one datagram, b"" on timeout)
             .in_waiting; .timeout; .fileno(); .close() (idempotent); .port -> "udp://h:p"
             .datagrams = True; .tap_errors

The socket is *connected* to the camera: only the camera's datagrams are received, and a
camera that is not there (an ICMP port unreachable, e.g. nothing listening on localhost)
makes the next ``read`` or ``write`` raise ``ConnectionRefusedError``, an ``OSError`` the
driver treats as a failed link (closed, reopened with back-off). A camera that is merely
silent is noticed by the driver's reply timeouts instead.

Taps: with ``tap`` given, every datagram sent and received goes to
``tap.on_serial_chunk(datagram, "tx"|"rx", "udp://host:port", clock.now_ns(), topic_prefix)``
after the operation succeeded: the same call as :class:`drivers.transport.TappedSerial`, so a
VISCA-over-IP head is logged on ``/ptz/serial/rx`` and ``/ptz/serial/tx`` exactly as a serial
one (one chunk = one datagram, header included). A tap that raises is logged and counted.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
from types import TracebackType

from drivers.errors import ConfigError, TransportError
from drivers.ptz.visca_ip import DEFAULT_PORT
from hil_base.clock import Clock, SystemClock
from hil_base.taps import Direction, Tap

LOG = logging.getLogger(__name__)
MAX_DATAGRAM = 65536


def parse_udp_address(text: str) -> tuple[str, int]:
    """``udp://host:port``, ``host:port`` or ``host`` (port 52381); IPv6 as ``[addr]:port``."""
    raw = text.strip()
    rest = raw[len("udp://"):] if raw.lower().startswith("udp://") else raw
    rest = rest.rstrip("/")
    if not rest:
        raise ConfigError(f"UDP address {text!r}: expected [udp://]host[:port]")
    if rest.startswith("["):
        host, bracket, tail = rest[1:].partition("]")
        if not bracket or (tail and not tail.startswith(":")):
            raise ConfigError(f"UDP address {text!r}: expected [ipv6]:port")
        port_text = tail[1:]
    elif rest.count(":") == 1:
        host, _, port_text = rest.partition(":")
    elif ":" in rest:
        raise ConfigError(f"UDP address {text!r}: write an IPv6 host as [addr]:port")
    else:
        host, port_text = rest, ""
    if not host:
        raise ConfigError(f"UDP address {text!r}: no host")
    if not port_text:
        return host, DEFAULT_PORT
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ConfigError(f"UDP address {text!r}: port must be 1..65535, got {port_text!r}")
    return host, int(port_text)


class UdpPort:
    """A UDP socket connected to one camera; see the module docstring."""

    datagrams = True  #: the driver hands each read to its state machine on its own

    def __init__(
        self,
        host: str,
        port: int,
        *,
        tap: Tap | None = None,
        clock: Clock | None = None,
        topic_prefix: str | None = None,
        timeout: float | None = 0.0,
    ) -> None:
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except (OSError, UnicodeError) as exc:
            raise TransportError(f"cannot resolve UDP camera {host}:{port}: {exc}") from exc
        family, kind, proto, _, address = infos[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.connect(address)
        except OSError as exc:
            sock.close()
            raise TransportError(f"cannot open UDP socket to {host}:{port}: {exc}") from exc
        self._sock = sock
        self._tap = tap
        self._clock: Clock = clock or SystemClock()
        self.topic_prefix = topic_prefix
        self.tap_errors = 0
        self.port = f"udp://{host}:{port}" if ":" not in host else f"udp://[{host}]:{port}"
        self.remote = (host, port)
        self.timeout = timeout
        self.is_open = True

    # ---------------------------------------------------------------------------- tap
    def _call_tap(self, data: bytes, direction: Direction) -> None:
        if self._tap is None:
            return
        try:
            self._tap.on_serial_chunk(data, direction, self.port, self._clock.now_ns(),
                                      self.topic_prefix)
        except Exception:
            self.tap_errors += 1
            LOG.exception("UDP tap failed on a %s datagram (%d tap errors)", direction,
                          self.tap_errors)

    # ---------------------------------------------------------------------------- I/O
    def _check_open(self) -> socket.socket:
        if not self.is_open:
            raise TransportError(f"{self.port} is closed")
        return self._sock

    def read(self, size: int = MAX_DATAGRAM) -> bytes:
        """One datagram (truncated to ``size``), waiting up to :attr:`timeout` seconds
        (None: for ever, 0: not at all); b"" if none came."""
        sock = self._check_open()
        if self.timeout is None or self.timeout > 0:
            ready, _, _ = select.select([sock], [], [], self.timeout)
            if not ready:
                return b""
        try:
            data = sock.recv(max(size, 1), socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return b""
        if data:
            self._call_tap(data, "rx")
        return data

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Send ``data`` as one datagram; returns its length."""
        payload = bytes(data)
        n = self._check_open().send(payload)
        if n:
            self._call_tap(payload[:n], "tx")
        return n

    @property
    def in_waiting(self) -> int:
        """Bytes of the next queued datagram (0: none)."""
        sock = self._check_open()
        try:
            return len(sock.recv(MAX_DATAGRAM, socket.MSG_PEEK | socket.MSG_DONTWAIT))
        except (BlockingIOError, InterruptedError):
            return 0

    def fileno(self) -> int:
        return self._check_open().fileno()

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            with contextlib.suppress(OSError):
                self._sock.close()

    def __enter__(self) -> UdpPort:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"UdpPort({self.port!r}, open={self.is_open})"


def open_udp(
    address: str,
    *,
    tap: Tap | None = None,
    clock: Clock | None = None,
    topic_prefix: str | None = None,
    timeout: float | None = 0.0,
) -> UdpPort:
    """A :class:`UdpPort` to ``address`` (:func:`parse_udp_address`). ``ConfigError`` for a
    malformed address, :class:`TransportError` naming it if it cannot be resolved or opened."""
    host, port = parse_udp_address(address)
    return UdpPort(host, port, tap=tap, clock=clock, topic_prefix=topic_prefix, timeout=timeout)
