"""Stream framer for start-byte/terminator protocols (``R....\\r``): resynchronises after junk.

Framing only; payload checks belong to the codec (:mod:`drivers.rangefinder.codec`).

Public API (stable)::

    FramedPacket(data: bytes, host_ns: int)
    StartTerminatorFramer(start=b"R", terminator=b"\\r", max_len=6)
        .feed(chunk: bytes, host_ns: int) -> list[FramedPacket]
        .junk_bytes, .frames, .overruns    # counters; .pending -> bytes; .reset()

Rules: bytes before a start byte are junk; a frame is start .. terminator of at most
``max_len`` bytes; a start byte seen again before the terminator, or ``max_len`` bytes without
one, abandons the partial frame (its bytes counted as junk, ``overruns`` += 1) and resumes
at the next start byte. Every frame is stamped with the ``host_ns`` of the chunk that carried
its terminator. Every byte fed ends up in exactly one of: a frame, ``junk_bytes``, ``pending``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class FramedPacket:
    """One frame, start and terminator included, stamped at its terminator's arrival."""

    data: bytes
    host_ns: int


class StartTerminatorFramer:
    def __init__(self, start: bytes = b"R", terminator: bytes = b"\r", max_len: int = 6) -> None:
        if len(start) != 1 or len(terminator) != 1 or start == terminator:
            raise ValueError("start and terminator must be two different single bytes")
        if max_len < 2:
            raise ValueError(f"max_len must be >= 2, got {max_len}")
        self._start = start[0]
        self._term = terminator[0]
        self.max_len = max_len
        self._buf = bytearray()
        self.junk_bytes = 0
        self.frames = 0
        self.overruns = 0

    @property
    def pending(self) -> bytes:
        return bytes(self._buf)

    def reset(self) -> None:
        """Drop the partial frame (counted as junk), e.g. after the port was reopened."""
        self.junk_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, chunk: bytes, host_ns: int) -> list[FramedPacket]:
        out: list[FramedPacket] = []
        buf = self._buf
        buf += chunk
        while buf:
            if buf[0] != self._start:
                i = buf.find(self._start)
                cut = len(buf) if i < 0 else i
                self.junk_bytes += cut
                del buf[:cut]
                continue
            limit = min(len(buf), self.max_len)
            end = buf.find(self._term, 1, limit)
            again = buf.find(self._start, 1, end if end >= 0 else limit)
            if again >= 0:  # a new start before the terminator: abandon the partial frame
                self.junk_bytes += again
                self.overruns += 1
                del buf[:again]
                continue
            if end >= 0:
                out.append(FramedPacket(bytes(buf[: end + 1]), host_ns))
                self.frames += 1
                del buf[: end + 1]
                continue
            if len(buf) >= self.max_len:  # too long without a terminator
                self.junk_bytes += 1
                self.overruns += 1
                del buf[:1]
                continue
            break  # incomplete frame: wait for more bytes
        return out
