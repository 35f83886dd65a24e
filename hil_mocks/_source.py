"""Streaming recorded messages out of MCAP for replay, with bounded memory.

:class:`RecordStream` is the general reader: the messages of some topics of one file in log-time
order, pulled one at a time from :func:`logs.read_messages` (which holds at most about one
chunk), each converted only when it is pulled (``convert``; ``None`` skips a record). Nothing is
loaded ahead, so a replay of a 1 GB log of 50 kB images costs about one chunk of memory.
:func:`frame_stream` (CAN) and :func:`chunk_stream` (serial bytes) are built on it; a replay of
another topic (camera frames) takes a ``RecordStream`` with its own ``convert`` (or none, to
get :class:`logs.LogRecord` and decode when due).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar, cast

import can

from hil_base.frozen import fast_init
from hil_mocks.errors import ReplaySourceError
from logs import LogRecord, MessageStream, read_messages
from logs.errors import LogError
from logs.schemas import CanFrame, SerialChunk
from logs.schemas import decode as decode_schema

CAN_TOPICS = ("/can/rx", "/can/tx")
T = TypeVar("T")


@fast_init
@dataclass(frozen=True, slots=True)
class TimedFrame:
    log_time_ns: int
    message: can.Message


@fast_init
@dataclass(frozen=True, slots=True)
class TimedChunk:
    log_time_ns: int
    data: bytes


def _decoded(record: Any) -> Any:
    return decode_schema(record.schema_name, bytes(record.data))


def frame_to_message(frame: CanFrame, log_time_ns: int) -> can.Message:
    """A recorded frame as python-can gave it: its own stamp, else the host receive time."""
    stamp_ns = frame.stamp_ns or log_time_ns
    return can.Message(
        timestamp=stamp_ns / 1_000_000_000,  # int/int: correctly rounded
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        is_fd=frame.is_fd,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
        dlc=frame.dlc,
        data=frame.data,
        channel=channel_from_log(frame.channel),
        is_rx=frame.direction == "rx",
        check=False,
    )


def channel_from_log(text: str) -> str | int | None:
    """The python-can channel for a recorded ``CanFrame.channel`` (a string in the schema).

    The mapping (python-can -> MCAP -> python-can): ``None`` -> ``""`` -> ``None``; an int
    ``n`` -> ``"n"`` -> ``n`` (the file formats .asc, .blf, .trc number their channels); any
    other channel -> ``str(channel)`` -> that string, except that a string of decimal digits
    (``"1"``) comes back as the int it spells.
    """
    if not text:
        return None
    if text.isascii() and text.isdigit():
        return int(text)
    return text


def _check_path(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.is_file():
        raise ReplaySourceError(f"{p}: no such MCAP file")
    return p


class RecordStream(Generic[T]):
    """The messages of ``topics`` in one MCAP file, in log-time order, one at a time.

    ``convert(record)`` turns a :class:`logs.LogRecord` into the item handed out (None: skip
    it); it runs when the item is pulled (:meth:`peek`, :meth:`pop`, iteration), never ahead.
    The file is opened and checked at once; errors (missing file, not MCAP, a record that does
    not convert) are :class:`~hil_mocks.errors.ReplaySourceError`. Not thread-safe: callers
    lock. ``close()`` (idempotent) releases the file; it is also released at the end.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        topics: Iterable[str],
        convert: Callable[[LogRecord], T | None] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> None:
        self.path = _check_path(path)
        self.topics = tuple(topics)
        self._convert = convert
        try:
            self._stream: MessageStream | None = read_messages(
                [self.path], topics=self.topics, start_ns=start_ns, end_ns=end_ns)
        except LogError as exc:
            raise ReplaySourceError.of(self.path, exc) from exc
        self._head: T | None = None
        self._has_head = False
        self.delivered = 0  #: items handed out by pop / iteration

    def _pull(self) -> T | None:
        stream = self._stream
        while stream is not None:
            try:
                record = next(stream, None)
                if record is None:
                    self.close()
                    return None
                item = record if self._convert is None else self._convert(record)
            except LogError as exc:
                self.close()
                raise ReplaySourceError.of(self.path, exc) from exc
            except BaseException:
                self.close()
                raise
            if item is not None:
                return cast(T, item)
        return None

    def peek(self) -> T | None:
        """The next item without taking it (None at the end)."""
        if not self._has_head:
            self._head = self._pull()
            self._has_head = True
        return self._head

    def pop(self) -> T | None:
        """Take the next item (None at the end)."""
        item = self.peek()
        self._has_head = False
        self._head = None
        if item is not None:
            self.delivered += 1
        return item

    @property
    def exhausted(self) -> bool:
        return self.peek() is None

    def __iter__(self) -> Iterator[T]:
        while (item := self.pop()) is not None:
            yield item

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def __enter__(self) -> RecordStream[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def frame_stream(
    path: str | os.PathLike[str], topic: str, *, can_channel: str | None = None
) -> RecordStream[TimedFrame]:
    """The frames on ``topic`` (log-time order), optionally only those of ``can_channel``."""
    p = _check_path(path)

    def convert(record: LogRecord) -> TimedFrame | None:
        frame = _decoded(record)
        if not isinstance(frame, CanFrame):
            raise ReplaySourceError(f"{p}: {topic} carries {record.schema_name}")
        if can_channel is not None and frame.channel != can_channel:
            return None
        return TimedFrame(record.log_time_ns, frame_to_message(frame, record.log_time_ns))

    return RecordStream(p, [topic], convert)


def chunk_stream(path: str | os.PathLike[str], topic: str) -> RecordStream[TimedChunk]:
    """The serial chunks on ``topic`` (log-time order)."""
    p = _check_path(path)

    def convert(record: LogRecord) -> TimedChunk:
        chunk = _decoded(record)
        if not isinstance(chunk, SerialChunk):
            raise ReplaySourceError(f"{p}: {topic} carries {record.schema_name}")
        return TimedChunk(record.log_time_ns, chunk.data)

    return RecordStream(p, [topic], convert)


def load_frames(
    path: str | os.PathLike[str], topic: str, *, can_channel: str | None = None
) -> list[TimedFrame]:
    """Every frame on ``topic`` in a list (the whole topic in memory: for small logs/tests)."""
    with frame_stream(path, topic, can_channel=can_channel) as stream:
        return list(stream)


def load_chunks(path: str | os.PathLike[str], topic: str) -> list[TimedChunk]:
    """Every serial chunk on ``topic`` in a list (the whole topic in memory)."""
    with chunk_stream(path, topic) as stream:
        return list(stream)
