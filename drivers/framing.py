"""Stream framing shared by the serial drivers: the buffer, its counters and the feed loop.

A protocol's framer subclasses :class:`StreamFramer` and says, for the bytes at the head of
the buffer, what they are (:meth:`StreamFramer._cut`): a whole frame, junk before a frame
start, a partial frame abandoned (junk, and counted once more as a resynchronisation), or an
incomplete frame to wait on. The loop here applies that rule, so that in every framer each
byte fed ends up in exactly one of: a frame, ``junk_bytes``, ``pending``. Frames are stamped
with the ``host_ns`` of the chunk that completed them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from hil_base.frozen import fast_init


@fast_init
@dataclass(frozen=True, slots=True)
class FramedPacket:
    """One frame, start and terminator included, stamped at its last byte's arrival."""

    data: bytes
    host_ns: int


class Cut(enum.Enum):
    FRAME = "frame"  # the first n bytes are a frame
    JUNK = "junk"  # the first n bytes cannot start a frame
    ABANDON = "abandon"  # the first n bytes are a partial frame given up (junk, resync counted)
    WAIT = "wait"  # an incomplete frame: wait for more bytes


class StreamFramer:
    """The buffer and counters of a framer; subclasses implement :meth:`_cut`."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.junk_bytes = 0
        self.frames = 0
        self._abandoned = 0

    @property
    def pending(self) -> bytes:
        return bytes(self._buf)

    def reset(self) -> None:
        """Drop the partial frame (counted as junk), e.g. after the port was reopened."""
        self.junk_bytes += len(self._buf)
        self._buf.clear()

    def _cut(self, buf: bytearray) -> tuple[Cut, int]:  # pragma: no cover - abstract
        raise NotImplementedError

    def feed(self, chunk: bytes, host_ns: int) -> list[FramedPacket]:
        out: list[FramedPacket] = []
        buf = self._buf
        buf += chunk
        while buf:
            kind, n = self._cut(buf)
            if kind is Cut.WAIT:
                break
            if kind is Cut.FRAME:
                out.append(FramedPacket(bytes(buf[:n]), host_ns))
                self.frames += 1
            else:
                self.junk_bytes += n
                if kind is Cut.ABANDON:
                    self._abandoned += 1
            del buf[:n]
        return out
