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

from drivers.framing import Cut, FramedPacket, StreamFramer

__all__ = ["FramedPacket", "StartTerminatorFramer"]


class StartTerminatorFramer(StreamFramer):
    def __init__(self, start: bytes = b"R", terminator: bytes = b"\r", max_len: int = 6) -> None:
        if len(start) != 1 or len(terminator) != 1 or start == terminator:
            raise ValueError("start and terminator must be two different single bytes")
        if max_len < 2:
            raise ValueError(f"max_len must be >= 2, got {max_len}")
        super().__init__()
        self._start = start[0]
        self._term = terminator[0]
        self.max_len = max_len

    @property
    def overruns(self) -> int:
        """Partial frames abandoned (a new start before the terminator, or too long)."""
        return self._abandoned

    def _cut(self, buf: bytearray) -> tuple[Cut, int]:
        if buf[0] != self._start:
            i = buf.find(self._start)
            return Cut.JUNK, len(buf) if i < 0 else i
        limit = min(len(buf), self.max_len)
        end = buf.find(self._term, 1, limit)
        again = buf.find(self._start, 1, end if end >= 0 else limit)
        if again >= 0:  # a new start before the terminator: abandon the partial frame
            return Cut.ABANDON, again
        if end >= 0:
            return Cut.FRAME, end + 1
        if len(buf) >= self.max_len:  # too long without a terminator
            return Cut.ABANDON, 1
        return Cut.WAIT, 0  # incomplete frame: wait for more bytes
