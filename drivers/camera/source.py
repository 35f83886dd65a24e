"""Camera frames: :class:`Frame`, :class:`CameraInfo` and the :class:`FrameSource` protocol.

Modelled on python-can's ``BusABC``: the public :meth:`FrameSource.read` owns the timeout loop
and the bookkeeping (stale-frame detection, counters); a backend implements one private hook,
``_read_frame(timeout_s) -> Frame | None`` (a frame, or None if none came within
``timeout_s``), and raises :class:`FrameSourceError` when the device is gone (the driver then
reopens it). Backends: :class:`drivers.camera.opencv.VideoCaptureSource` (device, URL, file),
:class:`drivers.camera.pattern.PatternSource` (a generated test pattern),
``hil_mocks.camera_replay.McapFrameSource`` (a logged ``foxglove.CompressedImage`` topic).

Stale frames: a frame whose content (its compressed bytes, else its pixels: a 64-bit BLAKE2b)
or whose device timestamp (``device_ns``, when the backend has one > 0) equals the previous
frame's is counted in ``counters.stale`` and not returned (``stale_check``: ``"both"``,
``"content"``, ``"timestamp"`` or ``"none"``).

Public API (stable)::

    Frame(host_ns, *, image=None, data=None, format="bgr8", device_ns=None, sequence=0,
          frame_id="camera")          # .image decodes ``data`` lazily; .width, .height
    CameraInfo(width, height, k, d=(), r=identity, p=None, distortion_model="plumb_bob",
               frame_id="camera")     # intrinsics as foxglove.CameraCalibration carries them
    SourceCounters                    # frames, stale, decode_failures, read_errors, dropped
    class FrameSource(ABC): read(timeout_s=None) -> Frame | None; close(); ended; calibration;
        counters; describe(); context manager
    FrameSourceError (TransportError), FrameDecodeError (DecodeError)
"""

from __future__ import annotations

import hashlib
import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np

from drivers.errors import ConfigError, DecodeError, TransportError

LOG = logging.getLogger(__name__)

STALE_CHECKS = ("both", "content", "timestamp", "none")
ENCODED_FORMATS = ("jpeg", "png")
IDENTITY3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


class FrameSourceError(TransportError):
    """A frame source could not be opened, or its device went away."""


class FrameDecodeError(DecodeError):
    """A compressed frame that does not decode."""


@dataclass(slots=True)
class SourceCounters:
    frames: int = 0  #: frames returned by read()
    stale: int = 0  #: frames refused as repeats (content or device timestamp)
    decode_failures: int = 0  #: frames (or records) that did not decode
    read_errors: int = 0  #: failed reads (the device went away)
    dropped: int = 0  #: frames the source knows it lost (overwritten before they were read)


class Frame:
    """One frame, stamped ``host_ns`` (injected clock) on arrival.

    Either ``image`` (BGR ``uint8`` H x W x 3, or H x W for grey) or ``data`` (the compressed
    bytes as they came, ``format`` ``"jpeg"``/``"png"``) is given; :attr:`image` decodes
    ``data`` on first use (``FrameDecodeError`` if it does not decode) and keeps the result.
    """

    __slots__ = ("host_ns", "data", "format", "device_ns", "sequence", "frame_id", "_image",
                 "_on_decode_error")

    def __init__(
        self,
        host_ns: int,
        *,
        image: np.ndarray | None = None,
        data: bytes | None = None,
        format: str = "bgr8",
        device_ns: int | None = None,
        sequence: int = 0,
        frame_id: str = "camera",
        on_decode_error: Callable[[], None] | None = None,
    ) -> None:
        if image is None and data is None:
            raise ValueError("a Frame needs an image or compressed data")
        self.host_ns = host_ns
        self.data = data
        self.format = format if image is None or data is not None else "bgr8"
        self.device_ns = device_ns
        self.sequence = sequence
        self.frame_id = frame_id
        self._image = image
        self._on_decode_error = on_decode_error

    @property
    def encoded(self) -> bool:
        return self.data is not None

    @property
    def image(self) -> np.ndarray:
        """The pixels (decoded from :attr:`data` on first use)."""
        if self._image is None:
            assert self.data is not None
            from drivers.camera.jpeg import decode_unchanged

            image = decode_unchanged(self.data)  # cv2.imdecode's pixels (IMREAD_UNCHANGED)
            if image is None:
                if self._on_decode_error is not None:
                    self._on_decode_error()
                    self._on_decode_error = None  # count a frame once
                raise FrameDecodeError(f"frame {self.sequence}: {len(self.data)} bytes of "
                                       f"{self.format} do not decode")
            self._image = image
        return self._image

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    def content_key(self) -> bytes:
        """A 64-bit digest of the frame's bytes (compressed if it came compressed)."""
        if self.data is not None:
            return hashlib.blake2b(self.data, digest_size=8).digest()
        image = np.ascontiguousarray(self.image)
        return hashlib.blake2b(image.data.cast("B"), digest_size=8).digest()

    def __repr__(self) -> str:
        kind = f"{len(self.data)} bytes {self.format}" if self.data is not None else (
            f"{self.image.shape} {self.format}")
        return f"Frame(#{self.sequence}, host_ns={self.host_ns}, {kind})"


def _floats(name: str, values: Sequence[float], n: int | None) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if (n is not None and len(out) != n) or not all(np.isfinite(out)):
        want = f"{n} finite numbers" if n is not None else "finite numbers"
        raise ConfigError(f"camera calibration: {name} must be {want}, got {list(values)}")
    return out


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """Intrinsics in the layout of ``foxglove.CameraCalibration`` (and ROS CameraInfo):
    ``k`` 3x3 row-major, ``d`` the distortion coefficients of ``distortion_model``
    (``plumb_bob``: k1 k2 p1 p2 k3), ``r`` the rectification, ``p`` 3x4 (default [K | 0])."""

    width: int
    height: int
    k: tuple[float, ...]
    d: tuple[float, ...] = ()
    r: tuple[float, ...] = IDENTITY3
    p: tuple[float, ...] | None = None
    distortion_model: str = "plumb_bob"
    frame_id: str = "camera"

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ConfigError(f"camera calibration: {name} must be an integer > 0, "
                                  f"got {value!r}")
        object.__setattr__(self, "k", _floats("k", self.k, 9))
        object.__setattr__(self, "d", _floats("d", self.d, None))
        object.__setattr__(self, "r", _floats("r", self.r, 9))
        k = self.k
        p = self.p if self.p is not None else (k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0,
                                               k[6], k[7], k[8], 0.0)
        object.__setattr__(self, "p", _floats("p", p, 12))
        if not self.distortion_model:
            raise ConfigError("camera calibration: distortion_model must be non-empty")

    @classmethod
    def pinhole(cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                d: Sequence[float] = (), **kw: Any) -> CameraInfo:
        return cls(width, height, (fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0), tuple(d), **kw)


class FrameSource(ABC):
    """A source of frames (module docstring). Subclasses implement :meth:`_read_frame`."""

    def __init__(self, *, stale_check: str = "both", frame_id: str = "camera",
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if stale_check not in STALE_CHECKS:
            raise ConfigError(f"stale_check must be one of {STALE_CHECKS}, got {stale_check!r}")
        self.stale_check = stale_check
        self.frame_id = frame_id
        self.counters = SourceCounters()
        self.calibration: CameraInfo | None = None
        self.ended = False  #: a finite source (file, log) has given its last frame
        self.closed = False
        self._monotonic = monotonic
        self._last_key: bytes | None = None
        self._last_device_ns: int | None = None

    # --------------------------------------------------------------------- backend
    @abstractmethod
    def _read_frame(self, timeout_s: float | None) -> Frame | None:
        """One frame from the device, waiting at most ``timeout_s`` (None: until one comes);
        None if none came. Raise :class:`FrameSourceError` if the device is gone."""

    def _close(self) -> None:  # noqa: B027 - optional hook, most back ends hold nothing
        """Release the device."""

    def describe(self) -> str:
        return type(self).__name__

    # ---------------------------------------------------------------------- public
    def read(self, timeout_s: float | None = None) -> Frame | None:
        """The next fresh frame within ``timeout_s`` seconds (None: wait), or None. Stale frames
        are counted and skipped inside the same time budget."""
        if self.closed:
            raise FrameSourceError(f"{self.describe()} is closed")
        deadline = None if timeout_s is None else self._monotonic() + max(0.0, timeout_s)
        while True:
            left = None if deadline is None else max(0.0, deadline - self._monotonic())
            try:
                frame = self._read_frame(left)
            except FrameSourceError:
                self.counters.read_errors += 1
                raise
            if frame is not None:
                if not self._stale(frame):
                    self.counters.frames += 1
                    return frame
                self.counters.stale += 1
            if self.ended or (deadline is not None and self._monotonic() >= deadline):
                return None

    def _stale(self, frame: Frame) -> bool:
        check = self.stale_check
        if check == "none":
            return False
        stale = False
        if check in ("both", "timestamp") and frame.device_ns is not None and frame.device_ns > 0:
            stale = frame.device_ns == self._last_device_ns
            self._last_device_ns = frame.device_ns
        if check in ("both", "content"):
            try:
                key = frame.content_key()
            except FrameDecodeError:
                return False  # let the consumer see (and count) the broken frame
            stale = stale or key == self._last_key
            self._last_key = key
        return stale

    def close(self) -> None:
        """Release the device; idempotent."""
        if not self.closed:
            self.closed = True
            self._close()

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


@dataclass(slots=True)
class _Pace:
    """Frame n of a paced source is due at ``start + n / fps / rate`` (rate 0: at once)."""

    fps: float
    rate: float
    start_s: float | None = None
    n: int = 0

    def due_s(self, now_s: float) -> float:
        if self.start_s is None:
            self.start_s = now_s
        if self.rate == 0 or self.fps <= 0:
            return now_s
        return self.start_s + self.n / (self.fps * self.rate)
