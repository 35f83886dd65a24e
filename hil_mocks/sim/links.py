"""Where simulated devices send what they emit: the python-can virtual bus, an SLCAN adapter on
a real pty, a pty, or a list (tests).

A :class:`FrameLink` carries CAN frames, a :class:`ByteLink` serial bytes; both have
``set_plugged(bool)`` for the unplug fault. Links with a host side to service have ``poll()``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from types import TracebackType
from typing import Protocol

import can

from hil_mocks.pty import PtyDevice
from hil_mocks.slcan import SlcanEngine


class FrameLink(Protocol):
    def send_frame(self, msg: can.Message) -> None: ...

    def set_plugged(self, plugged: bool) -> None: ...


class ByteLink(Protocol):
    def write(self, data: bytes) -> int: ...

    def set_plugged(self, plugged: bool) -> None: ...


FrameHandler = Callable[[can.Message], None]


class ListFrameLink:
    """Collects frames in :attr:`frames` (and whether the device was plugged). A test double:
    no bus at all, so nothing of a bus is modelled."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self.plugged = True

    def send_frame(self, msg: can.Message) -> None:
        self.frames.append(msg)

    def set_plugged(self, plugged: bool) -> None:
        self.plugged = plugged


class ListByteLink:
    """Collects bytes in :attr:`data`."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.plugged = True

    def write(self, data: bytes) -> int:
        self.data += data
        return len(data)

    def set_plugged(self, plugged: bool) -> None:
        self.plugged = plugged


class VirtualBusLink:
    """A device on python-can's in-process ``virtual`` bus ``channel``.

    Frames keep their simulated timestamps (``preserve_timestamps=True``). Frames the host sends
    on the channel reach ``on_frame`` when :meth:`poll` runs. Unplugged = the device is silent
    and ignores the bus (the bus itself stays, as a CAN bus without the node would).
    Not modelled: what the virtual bus does not (arbitration, bit timing, error frames, ACK).
    """

    def __init__(self, channel: str, on_frame: FrameHandler | None = None) -> None:
        self.channel = channel
        self.on_frame = on_frame
        self.plugged = True
        self._bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    def send_frame(self, msg: can.Message) -> None:
        if self.plugged:
            self._bus.send(msg)

    def set_plugged(self, plugged: bool) -> None:
        self.plugged = plugged

    def poll(self, timeout_s: float = 0.0) -> int:
        """Deliver frames the host sent to ``on_frame``; returns how many."""
        n = 0
        msg = self._bus.recv(timeout_s)
        while msg is not None:
            if self.plugged and self.on_frame is not None:
                self.on_frame(msg)
            n += 1
            msg = self._bus.recv(0.0)
        return n

    def close(self) -> None:
        self._bus.shutdown()

    def __enter__(self) -> VirtualBusLink:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class SlcanPtyLink:
    """A USB-CAN adapter speaking SLCAN on a real pty, with the device behind it.

    The host opens :attr:`path` with ``can.Bus(interface="slcan", channel=path)``. :meth:`poll`
    reads host commands from the pty and answers them (:class:`~hil_mocks.slcan.SlcanEngine`);
    frames the host transmits go to ``on_frame``. Device frames are written as SLCAN lines
    while the channel is open (stamped with the simulated ms clock if ``Z1``). Unplug closes
    the pty master and removes the link (the adapter is pulled out); replug brings a fresh,
    closed adapter back under the same path, which the host must open again (``O``).
    Not modelled: see :mod:`hil_mocks.slcan` (protocol) and :mod:`hil_mocks.pty` (line); the
    adapter forwards every frame at once (no USB latency, no FIFO overrun).
    """

    def __init__(
        self,
        link_path: str | os.PathLike[str] | None = None,
        on_frame: FrameHandler | None = None,
        engine: SlcanEngine | None = None,
    ) -> None:
        self.engine = engine or SlcanEngine()
        self.on_frame = on_frame
        self.pty = PtyDevice(link_path)

    @property
    def path(self) -> str:
        return self.pty.path

    def send_frame(self, msg: can.Message) -> None:
        line = self.engine.encode_rx(msg, round(msg.timestamp * 1000))
        if line is not None:
            self.pty.write(line)

    def set_plugged(self, plugged: bool) -> None:
        if plugged:
            self.pty.replug()
        else:
            self.pty.unplug()
            # power cycle: the adapter comes back closed, at its default rate
            self.engine = SlcanEngine(
                default_bitrate=self.engine.default_bitrate,
                serial_number=self.engine.serial_number,
                counters=self.engine.counters,
            )

    def poll(self, timeout_s: float = 0.0) -> int:
        """Answer the host's pending commands; returns the number of bytes read."""
        data = self.pty.read(timeout_s)
        if not data:
            return 0
        reply, frames = self.engine.feed(data)
        if reply:
            self.pty.write(reply)
        if self.on_frame is not None:
            for frame in frames:
                self.on_frame(frame)
        return len(data)

    def close(self) -> None:
        self.pty.close()

    def __enter__(self) -> SlcanPtyLink:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
