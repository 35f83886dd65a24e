"""Replay of logged camera frames: a ``foxglove.CompressedImage`` topic (and its
``foxglove.CameraCalibration`` topic) of an MCAP file as a
:class:`~drivers.camera.source.FrameSource`.

The log is streamed through :func:`logs.read_messages` (one record at a time, in log-time
order; memory does not grow with the log) and each image is decoded lazily: a frame carries
its JPEG/PNG bytes as recorded and decodes them only when :attr:`Frame.image` is used.
Timing is the recording's: frame ``i`` is released at its log time mapped onto the time base
(``rate`` 0 as fast as possible, 1 real time, ``r`` r times faster; the clock starts at the
first read, as :mod:`hil_mocks.pacing` does for the CAN and serial replays), and its
``host_ns`` is the recorded log time, so a replay gives the same frames with the same stamps as
the run that was logged. ``device_ns`` is the message's own ``timestamp``.

Counted, never fatal: records that do not parse as ``CompressedImage`` and images that do not
decode (``counters.decode_failures``); stale frames as in every source. Calibration records
update :attr:`calibration` when they are passed (the camera driver publishes a change).

Public API::

    McapFrameSource(path, *, topic="/camera/image", calibration_topic="/camera/calibration",
                    timebase=None, rate=0.0, stale_check="both", at_end="none")
    calibration_from_message(msg) -> CameraInfo
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from drivers.camera.source import CameraInfo, Frame, FrameSource
from drivers.errors import ConfigError
from hil_mocks.errors import ReplayExhaustedError, ReplaySourceError
from hil_mocks.pacing import Pacer, parse_end, parse_rate
from hil_mocks.timebase import RealTimebase, Timebase
from logs import LogRecord, read_messages
from logs.errors import LogError, MessageDecodeError

IMAGE_SCHEMA = "foxglove.CompressedImage"
CALIBRATION_SCHEMA = "foxglove.CameraCalibration"


def calibration_from_message(msg: Any) -> CameraInfo:
    """A ``foxglove.CameraCalibration`` as :class:`CameraInfo` (ConfigError if malformed)."""
    return CameraInfo(int(msg.width), int(msg.height), tuple(msg.K), tuple(msg.D),
                      tuple(msg.R) or (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                      tuple(msg.P) or None, msg.distortion_model or "plumb_bob",
                      msg.frame_id or "camera")


class McapFrameSource(FrameSource):
    """Frames of a logged CompressedImage topic (module docstring)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        topic: str = "/camera/image",
        calibration_topic: str | None = "/camera/calibration",
        timebase: Timebase | None = None,
        rate: float = 0.0,
        stale_check: str = "both",
        at_end: str = "none",
    ) -> None:
        self.timebase = timebase or RealTimebase()
        super().__init__(stale_check=stale_check,
                         monotonic=lambda: self.timebase.now_ns() / 1e9)
        self.path = Path(path)
        if not self.path.is_file():
            raise ReplaySourceError(f"{self.path}: no such MCAP file")
        self.rate = parse_rate(rate)
        self.at_end = parse_end(at_end)
        self.topic = topic
        topics = [topic] + ([calibration_topic] if calibration_topic else [])
        try:
            self._stream = read_messages([self.path], topics=topics)
        except LogError as exc:
            raise ReplaySourceError.of(self.path, exc) from exc
        self._records: Iterator[LogRecord] = iter(self._stream)
        self._next: LogRecord | None = None
        self._pacer: Pacer | None = None
        self._sequence = 0
        self.records = 0  #: image records read from the log

    def describe(self) -> str:
        return f"camera replay {self.path}:{self.topic}"

    def _peek(self) -> LogRecord | None:
        """The next image record (calibration records on the way are applied)."""
        while self._next is None:
            try:
                record = next(self._records)
            except StopIteration:
                return None
            except LogError as exc:
                raise ReplaySourceError.of(self.path, exc) from exc
            if record.topic != self.topic:
                self._apply_calibration(record)
                continue
            self._next = record
        return self._next

    def _apply_calibration(self, record: LogRecord) -> None:
        if record.schema_name != CALIBRATION_SCHEMA:
            self.counters.decode_failures += 1
            return
        try:
            self.calibration = calibration_from_message(record.decode())
        except (MessageDecodeError, ConfigError, ValueError):
            self.counters.decode_failures += 1

    def _frame(self, record: LogRecord) -> Frame | None:
        self.records += 1
        if record.schema_name != IMAGE_SCHEMA:
            self.counters.decode_failures += 1
            return None
        try:
            msg = record.decode()
        except MessageDecodeError:
            self.counters.decode_failures += 1
            return None
        fmt = (msg.format or "jpeg").lower()
        device_ns = msg.timestamp.ToNanoseconds() if msg.HasField("timestamp") else None
        self._sequence += 1

        def count() -> None:
            self.counters.decode_failures += 1

        return Frame(record.log_time_ns, data=bytes(msg.data), format=fmt,
                     device_ns=device_ns or None, sequence=self._sequence,
                     frame_id=msg.frame_id or "camera", on_decode_error=count)

    def _read_frame(self, timeout_s: float | None) -> Frame | None:
        record = self._peek()
        if record is None:
            self.ended = True
            self._stream.close()
            if self.at_end == "raise":
                raise ReplayExhaustedError(f"{self.path}: {self.topic} has no more frames")
            return None
        if self._pacer is None:
            self._pacer = Pacer(self.timebase, self.rate, record.log_time_ns)
        wait = self._pacer.wait_s(record.log_time_ns)
        if wait > 0:
            if timeout_s is not None and wait > timeout_s:
                self.timebase.sleep(timeout_s)
                return None
            self.timebase.sleep(wait)
        self._next = None
        return self._frame(record)

    def _close(self) -> None:
        self._stream.close()
