"""``.mcap`` reader and writer for python-can (entry points ``can.io.message_reader`` /
``can.io.message_writer``), so ``can.LogReader("x.mcap")``, ``can.Logger("x.mcap")``,
``python -m can.player x.mcap`` and ``python -m can.logger -f x.mcap`` work.

Frames go to ``/can/rx`` or ``/can/tx`` (by ``Message.is_rx``) as ``hil.CanFrame`` through the
project's :class:`logs.Recorder`; ``log_time`` = ``publish_time`` = the frame's timestamp
(converted once by :func:`drivers.transport.can_timestamp_ns`, microsecond resolution, so a
candump or ASC log survives ``.log -> .mcap -> .log`` exactly). The reader yields both topics in
log-time order with the recorded timestamps and directions.

Not kept: python-can ``Message`` fields the CAN frame schema lacks (none for classic CAN and FD
frames as python-can reads them from files); ``append=True`` is refused (an MCAP file is closed
by its footer).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
from can.io.generic import MessageReader, MessageWriter

from drivers.transport import can_timestamp_ns
from hil_mocks._source import CAN_TOPICS, _decoded, frame_to_message
from hil_mocks.errors import CanLogFormatError, ReplaySourceError
from logs import Recorder, read_messages
from logs.errors import LogError
from logs.schemas import CanFrame
from logs.taps import can_frame_from_message


def _as_path(file: Any, role: str) -> Path:
    if isinstance(file, (str, os.PathLike)):
        return Path(file)
    name = getattr(file, "name", None)
    if isinstance(name, str) and name.lower().endswith(".mcap"):
        return Path(name)
    raise CanLogFormatError(f"MCAP {role} needs a file path, got {type(file).__name__}")


class McapCanReader(MessageReader):
    """Iterate the CAN frames of an MCAP file (both directions, log-time order)."""

    def __init__(
        self, file: Any, *, topics: tuple[str, ...] = CAN_TOPICS, **kwargs: Any
    ) -> None:
        self.path = _as_path(file, "reader")
        if not self.path.is_file():
            raise ReplaySourceError(f"{self.path}: no such MCAP file")
        self.topics = tuple(topics)
        self._stopped = False

    def __iter__(self) -> Iterator[can.Message]:
        try:
            with read_messages([self.path], topics=list(self.topics)) as stream:
                for record in stream:
                    if self._stopped:
                        return
                    frame = _decoded(record)
                    if isinstance(frame, CanFrame):
                        yield frame_to_message(frame, record.log_time_ns)
        except LogError as exc:
            raise ReplaySourceError(f"{self.path}: {exc}") from exc

    def stop(self) -> None:
        self._stopped = True


class McapCanWriter(MessageWriter):
    """Write python-can messages to an MCAP file (``/can/rx`` and ``/can/tx``)."""

    def __init__(self, file: Any, *, append: bool = False, **kwargs: Any) -> None:
        if append:
            raise CanLogFormatError("MCAP files cannot be appended to (use a new file)")
        self.path = _as_path(file, "writer")
        self._recorder = Recorder(self.path, overwrite=True)
        self.frames_written = 0

    def on_message_received(self, msg: can.Message) -> None:
        stamp_ns = can_timestamp_ns(msg)
        direction = "rx" if msg.is_rx else "tx"
        frame = can_frame_from_message(msg, direction, None, stamp_ns)
        self._recorder.write(f"/can/{direction}", frame, log_time_ns=stamp_ns,
                             publish_time_ns=stamp_ns)
        self.frames_written += 1

    def stop(self) -> None:
        self._recorder.close()
