"""Opening CAN buses and serial ports from strings, optionally tapped.

Public API (stable)::

    open_can(config: str | Mapping[str, Any], *, tap: Tap | None = None) -> can.BusABC
    parse_can_config(config: str) -> dict[str, Any]       # the string grammar below
    open_serial(url: str, *, tap: Tap | None = None, clock: Clock | None = None,
                topic_prefix: str | None = None, **kw) -> serial.SerialBase
    can_timestamp_ns(msg: can.Message) -> int             # python-can float s -> int ns
    Tap, Direction                                        # re-exported from hil_base.taps
    class TappedBus(can.BusABC), class TappedSerial(serial.SerialBase)
    register_serial_url_handlers() -> list[str]            # entry-point URL schemes, once

CAN config string grammar::

    config    := interface ":" channel ["@" bitrate] ["?" option ("&" option)*]
    option    := key "=" value          # value: int, float, true/false or text
    e.g.  "socketcan:can0"   "virtual:bus1"   "slcan:/dev/ttyUSB0@500000"
          "virtual:bus1?receive_own_messages=true"   "mcap:run.mcap"

The interface is split at the first ``:`` (so channels may contain ``:``); ``@digits`` at the
end of the channel is the bitrate. A mapping is passed to ``can.Bus(**config)`` unchanged
(``interface``, ``channel``, ``bitrate``, ...). Every interface python-can knows is accepted,
including those registered by entry point (the project's replay interface ``mcap``).

Serial URLs are anything :func:`serial.serial_for_url` accepts: a tty path, ``loop://``,
``socket://``, ``rfc2217://``, ``spy://``, and the schemes of installed packages that declare
an entry point in the group ``hil.serial_url_handlers`` (value: a package holding pyserial's
``protocol_<scheme>`` modules, e.g. the project's ``mcapreplay://``). ``open_serial`` adds
those packages to ``serial.protocol_handler_packages`` itself (once); plain pyserial users call
:func:`register_serial_url_handlers` first. Like python-can's ``can.interface`` entry points,
this needs no import of the providing package here.

Taps: with ``tap`` given, every frame (CAN) or chunk (serial) crossing the transport in either
direction is passed to the tap, after the operation succeeded. A tap that raises is logged and
counted (``tap_errors``), never propagated into the receive path.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Mapping
from typing import Any

import can
import serial

from drivers.errors import ConfigError, DecodeError, TransportError
from hil_base.clock import Clock, SystemClock
from hil_base.taps import Direction, Tap

__all__ = [
    "Direction", "Tap", "TappedBus", "TappedSerial", "can_timestamp_ns", "open_can",
    "SERIAL_URL_HANDLERS_GROUP", "open_serial", "parse_can_config", "register_serial_url_handlers",
]

LOG = logging.getLogger(__name__)


def can_timestamp_ns(msg: can.Message) -> int:
    """python-can's ``Message.timestamp`` (float s since the epoch) to integer ns; 0 stays 0.

    The one place in the stack where python-can's float seconds become ns (taps get the result
    as ``stamp_ns``). Rounded to the microsecond first: a float64 near 1.7e9 s resolves about
    0.24 us, and every interface python-can ships stamps in us or coarser, so ``round(t * 1e9)``
    would invent digits. A non-finite stamp raises :class:`~drivers.errors.DecodeError`.
    """
    t = msg.timestamp
    if not math.isfinite(t):
        raise DecodeError(f"CAN timestamp must be finite seconds, got {t!r}")
    return round(t * 1_000_000) * 1000


# --------------------------------------------------------------------------------------- CAN


def _parse_value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_can_config(config: str) -> dict[str, Any]:
    """Parse the config string grammar (module docstring) into ``can.Bus`` keyword arguments."""
    text = config.strip()
    head, sep, query = text.partition("?")
    interface, colon, channel = head.partition(":")
    if not colon or not interface or not channel:
        raise ConfigError(
            f"CAN config {config!r}: expected 'interface:channel[@bitrate][?key=value&...]'"
        )
    out: dict[str, Any] = {"interface": interface}
    base, at, rate = channel.rpartition("@")
    if at and rate.isdigit() and base:
        out["channel"] = base
        out["bitrate"] = int(rate)
    else:
        out["channel"] = channel
    if sep:
        for item in filter(None, query.split("&")):
            key, eq, value = item.partition("=")
            if not eq or not key:
                raise ConfigError(f"CAN config {config!r}: option {item!r} is not key=value")
            out[key] = _parse_value(value)
    return out


def _describe(kwargs: Mapping[str, Any]) -> str:
    return f"{kwargs.get('interface', '?')}:{kwargs.get('channel', '?')}"


def open_can(config: str | Mapping[str, Any], *, tap: Tap | None = None) -> can.BusABC:
    """Open a python-can bus from a config string or mapping; wrap it in a tap if given.

    Raises :class:`ConfigError` for a malformed string and :class:`TransportError` (one line,
    naming the device) if python-can cannot open it.
    """
    kwargs = parse_can_config(config) if isinstance(config, str) else dict(config)
    if "interface" not in kwargs:
        raise ConfigError(f"CAN config {dict(kwargs)!r}: missing 'interface'")
    name = _describe(kwargs)
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TransportError(f"cannot open CAN bus {name}: {detail}") from exc
    if tap is None:
        return bus
    return TappedBus(bus, tap, channel_name=str(kwargs.get("channel", name)))


class TappedBus(can.BusABC):
    """A bus that forwards to ``inner`` and shows every rx/tx frame to a :class:`Tap`.

    Filters set on this bus are passed to the inner bus (hardware filtering where it has it).
    ``shutdown()`` is idempotent and shuts the inner bus down.
    """

    def __init__(self, inner: can.BusABC, tap: Tap, *, channel_name: str | None = None) -> None:
        self._tap = tap
        self.tap_errors = 0
        self.channel_name = channel_name or str(getattr(inner, "channel_info", "can"))
        self.channel_info = f"tapped {getattr(inner, 'channel_info', self.channel_name)}"
        super().__init__(channel=self.channel_name)  # calls set_filters(None): not forwarded
        self._inner = inner  # from here on, set_filters() goes to the inner bus
        self._can_protocol = inner.protocol

    @property
    def inner(self) -> can.BusABC:
        """The wrapped bus."""
        return self._inner

    def _call_tap(self, msg: can.Message, direction: Direction) -> None:
        try:
            self._tap.on_can_frame(msg, direction, self.channel_name, can_timestamp_ns(msg))
        except Exception:
            self.tap_errors += 1
            LOG.exception("CAN tap failed on a %s frame (%d tap errors)", direction,
                          self.tap_errors)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            msg = self._inner.recv(timeout)
        except (ValueError, IndexError) as exc:
            # python-can's text interfaces (slcan, ...) parse a garbled line with int(): line
            # noise or a wrong baud rate is a failed receive (counted), not a loop crash
            raise can.CanOperationError(f"garbled frame from {self.channel_name}: "
                                        f"{type(exc).__name__}: {exc}") from exc
        if msg is not None:
            self._call_tap(msg, "rx")
        return msg, True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)
        self._call_tap(msg, "tx")

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        # BusABC.__init__ calls this before _inner is set: keep the inner bus's own filters
        if hasattr(self, "_inner"):
            self._inner.set_filters(filters)

    def flush_tx_buffer(self) -> None:
        self._inner.flush_tx_buffer()

    def fileno(self) -> int:
        return self._inner.fileno()

    @property
    def state(self) -> can.BusState:
        return self._inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._inner.state = new_state

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._inner.shutdown()


# ------------------------------------------------------------------------------------ serial


SERIAL_URL_HANDLERS_GROUP = "hil.serial_url_handlers"
_serial_handlers_lock = threading.Lock()
_serial_handlers_registered = False


def register_serial_url_handlers() -> list[str]:
    """Add the package of every installed ``hil.serial_url_handlers`` entry point to
    ``serial.protocol_handler_packages`` (once; thread-safe). Returns the packages added by
    this call. Afterwards ``serial.serial_for_url`` opens their URL schemes."""
    from importlib.metadata import entry_points  # only when a port is opened

    global _serial_handlers_registered
    with _serial_handlers_lock:
        if _serial_handlers_registered:
            return []
        added: list[str] = []
        for ep in entry_points(group=SERIAL_URL_HANDLERS_GROUP):
            package = ep.value.split(":")[0].strip()
            if package and package not in serial.protocol_handler_packages:
                serial.protocol_handler_packages.append(package)
                added.append(package)
        _serial_handlers_registered = True
        return added


def open_serial(
    url: str,
    *,
    tap: Tap | None = None,
    clock: Clock | None = None,
    topic_prefix: str | None = None,
    **kw: Any,
) -> serial.SerialBase:
    """Open ``url`` with :func:`serial.serial_for_url` (``**kw``: baudrate, timeout, ...).

    With ``tap``, return a :class:`TappedSerial` stamping chunks with ``clock`` (default
    :class:`SystemClock`). Raises :class:`TransportError` naming the port if it cannot open.
    """
    register_serial_url_handlers()
    try:
        port = serial.serial_for_url(url, **kw)
    except (serial.SerialException, OSError, ValueError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TransportError(f"cannot open serial port {url}: {detail}") from exc
    if tap is None:
        return port
    return TappedSerial(port, tap, clock=clock or SystemClock(), topic_prefix=topic_prefix)


class TappedSerial(serial.SerialBase):
    """A serial port forwarding to ``inner`` and showing every chunk read/written to a tap.

    Same ``read``/``write``/``timeout`` semantics as the inner port (settings are passed
    through); ``close()`` is idempotent and closes the inner port.
    """

    def __init__(
        self,
        inner: serial.SerialBase,
        tap: Tap,
        *,
        clock: Clock,
        topic_prefix: str | None = None,
    ) -> None:
        super().__init__()  # port=None: does not open anything
        self._inner = inner
        self._tap = tap
        self._clock = clock
        self.topic_prefix = topic_prefix
        self.tap_errors = 0
        self._port = inner.port
        self._baudrate = inner.baudrate
        self._timeout = inner.timeout
        self._write_timeout = inner.write_timeout
        self._inter_byte_timeout = inner.inter_byte_timeout
        self.is_open = inner.is_open

    @property
    def inner(self) -> serial.SerialBase:
        """The wrapped port."""
        return self._inner

    def _call_tap(self, data: bytes, direction: Direction) -> None:
        try:
            self._tap.on_serial_chunk(
                data, direction, str(self._port), self._clock.now_ns(), self.topic_prefix
            )
        except Exception:
            self.tap_errors += 1
            LOG.exception("serial tap failed on a %s chunk (%d tap errors)", direction,
                          self.tap_errors)

    def open(self) -> None:
        if not self._inner.is_open:
            self._inner.open()
        self.is_open = True

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            self._inner.close()

    def _reconfigure_port(self) -> None:
        inner = self._inner
        inner.timeout = self._timeout
        inner.write_timeout = self._write_timeout
        inner.inter_byte_timeout = self._inter_byte_timeout
        if inner.baudrate != self._baudrate:
            inner.baudrate = self._baudrate

    def read(self, size: int = 1) -> bytes:
        data = bytes(self._inner.read(size))
        if data:
            self._call_tap(data, "rx")
        return data

    def write(self, data: Any) -> int | None:
        payload = bytes(data)
        n = self._inner.write(payload)
        written = payload if n is None else payload[:n]
        if written:
            self._call_tap(written, "tx")
        return n

    def flush(self) -> None:
        self._inner.flush()

    @property
    def in_waiting(self) -> int:
        return int(self._inner.in_waiting)

    def reset_input_buffer(self) -> None:
        self._inner.reset_input_buffer()

    def reset_output_buffer(self) -> None:
        self._inner.reset_output_buffer()

    def send_break(self, duration: float = 0.25) -> None:
        self._inner.send_break(duration)

    def _update_break_state(self) -> None:
        self._inner.break_condition = self._break_state

    def _update_rts_state(self) -> None:
        self._inner.rts = self._rts_state

    def _update_dtr_state(self) -> None:
        self._inner.dtr = self._dtr_state

    @property
    def cts(self) -> bool:
        return bool(self._inner.cts)

    @property
    def dsr(self) -> bool:
        return bool(self._inner.dsr)

    @property
    def ri(self) -> bool:
        return bool(self._inner.ri)

    @property
    def cd(self) -> bool:
        return bool(self._inner.cd)

    def fileno(self) -> int:
        return int(self._inner.fileno())
