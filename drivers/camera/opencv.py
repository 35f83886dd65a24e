"""OpenCV ``VideoCapture`` as a :class:`~drivers.camera.source.FrameSource`: a device, a
stream URL or a video file, chosen by one source string.

Source strings (:func:`parse_source`)::

    "0", "2"                      device index (V4L2 on Linux)
    "/dev/video0"                 device path
    "rtsp://host/stream", "http://host/mjpg"    any URL OpenCV's FFmpeg back end opens
    "run.mp4", "file:run.avi"     a video file (must exist)

Frames are stamped on arrival (``host_ns`` = the injected clock right after ``read``
returned); ``device_ns`` is ``CAP_PROP_POS_MSEC`` in ns when the back end reports a position
> 0 (a file's presentation time, a V4L2 buffer's time), used for stale-frame detection.
A file is read at ``rate`` times its frame rate (0: as fast as possible, the default); its end
sets :attr:`ended`. A device or URL whose ``read`` fails raises :class:`FrameSourceError`
(the camera driver closes it and reopens with back-off). OpenCV's ``read`` blocks with no
timeout of its own: ``timeout_s`` bounds only the pacing wait.

Public API (stable)::

    parse_source(text) -> (kind, value)      # kind: "device" | "url" | "file"
    VideoCaptureSource(source, clock, *, width=None, height=None, fps=None, rate=0.0,
                       stale_check="both", frame_id="camera", sleep=time.sleep)
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.camera.source import Frame, FrameSource, FrameSourceError, _Pace
from drivers.errors import ConfigError
from hil_base.clock import Clock

LOG = logging.getLogger(__name__)
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def parse_source(text: str) -> tuple[str, Any]:
    """A VideoCapture source string -> ("device", index or path) | ("url", url) |
    ("file", path); ConfigError if empty or a file that does not exist."""
    raw = str(text).strip()
    if not raw:
        raise ConfigError("camera source is empty")
    if raw.isdigit():
        return "device", int(raw)
    if raw.startswith("/dev/video"):
        return "device", raw
    if raw.startswith("file:"):
        raw = raw[len("file:"):]
    elif _URL.match(raw):
        return "url", raw
    path = Path(raw)
    if not path.is_file():
        raise ConfigError(f"camera source {text!r}: no such video file (a device is an index "
                          "or /dev/videoN, a stream a URL)")
    return "file", str(path)


class VideoCaptureSource(FrameSource):
    """Frames from ``cv2.VideoCapture`` (module docstring)."""

    def __init__(
        self,
        source: str,
        clock: Clock,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        rate: float = 0.0,
        stale_check: str = "both",
        frame_id: str = "camera",
        sleep: Callable[[float], None] = time.sleep,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(stale_check=stale_check, frame_id=frame_id, monotonic=monotonic)
        import cv2

        if not (math.isfinite(rate) and rate >= 0):
            raise ConfigError(f"camera rate must be a finite number >= 0, got {rate}")
        self.kind, value = parse_source(source)
        self.source = source
        self._clock = clock
        self._sleep = sleep
        quiet = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # our own one line
        try:
            cap = cv2.VideoCapture(value)
            opened = cap.isOpened()
        finally:
            cv2.utils.logging.setLogLevel(quiet)
        if not opened:
            cap.release()
            raise FrameSourceError(f"cannot open camera {source}")
        for prop, wanted in ((cv2.CAP_PROP_FRAME_WIDTH, width),
                             (cv2.CAP_PROP_FRAME_HEIGHT, height), (cv2.CAP_PROP_FPS, fps)):
            if wanted is not None and self.kind == "device":
                cap.set(prop, float(wanted))
        self._cap = cap
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        #: (width, height) the back end reports (0, 0 if it does not know before a frame)
        self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0),
                     int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0))
        self._pace = _Pace(self.fps, rate if self.kind == "file" else 0.0)
        #: frames a file's container declares (0: unknown); fewer read by its end are dropped
        self.declared_frames = (int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
                                if self.kind == "file" else 0)
        self._sequence = 0
        self._pos_msec = cv2.CAP_PROP_POS_MSEC

    def describe(self) -> str:
        return f"camera {self.source}"

    def _read_frame(self, timeout_s: float | None) -> Frame | None:
        due = self._pace.due_s(self._monotonic())
        wait = due - self._monotonic()
        if wait > 0:
            if timeout_s is not None and wait > timeout_s:
                self._sleep(timeout_s)
                return None
            self._sleep(wait)
        ok, image = self._cap.read()
        host_ns = self._clock.now_ns()
        if not ok or image is None:
            if self.kind == "file":
                self.ended = True
                missing = self.declared_frames - self._pace.n
                if missing > 0:  # a damaged or cut file: what could not be read is counted
                    self.counters.dropped += missing
                    LOG.warning("camera %s: the file ended after %d of its %d frames (%d "
                                "unreadable, counted as dropped)", self.source, self._pace.n,
                                self.declared_frames, missing)
                return None
            raise FrameSourceError(f"camera {self.source}: read failed (device gone?)")
        self._pace.n += 1
        pos_ms = float(self._cap.get(self._pos_msec) or 0.0)
        device_ns = round(pos_ms * 1e6) if pos_ms > 0 else None
        self._sequence += 1
        return Frame(host_ns, image=image, device_ns=device_ns, sequence=self._sequence,
                     frame_id=self.frame_id)

    def _close(self) -> None:
        self._cap.release()
