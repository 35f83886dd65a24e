"""A generated test pattern as a :class:`~drivers.camera.source.FrameSource`: a camera that
is always there, for the command line, tests and benchmarks (``pattern:640x480@30``).

Frame ``n`` shows a fixed gradient, a bar at a position that moves with ``n``, the frame
number in digits and noise from a seeded generator (so JPEG sizes are like a real scene's and
two frames never repeat). Like a camera, it keeps time itself: frame ``n`` is ready at
``start + n / fps`` on the injected ``monotonic``; a reader that comes later than a frame
period finds the newest frame and the ones it missed counted in ``counters.dropped`` (a
sensor overwrites what nobody read). ``fps = 0`` makes every read return a new frame at once.
``frames`` > 0 ends the source after that many frames (:attr:`ended`).

Public API::

    parse_pattern(text) -> (width, height, fps)       # "pattern:640x480@30" (fps optional)
    PatternSource(clock, *, width=640, height=480, fps=30.0, frames=0, seed=0,
                  frame_id="camera", sleep=time.sleep, monotonic=time.monotonic)
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable

import numpy as np

from drivers.camera.source import Frame, FrameSource
from drivers.errors import ConfigError
from hil_base.clock import Clock

_PATTERN = re.compile(r"^pattern:(\d+)x(\d+)(?:@(\d+(?:\.\d+)?))?$")


def parse_pattern(text: str) -> tuple[int, int, float]:
    m = _PATTERN.match(text.strip())
    if m is None:
        raise ConfigError(f"pattern source {text!r}: expected pattern:WIDTHxHEIGHT[@FPS]")
    width, height = int(m.group(1)), int(m.group(2))
    fps = float(m.group(3)) if m.group(3) else 30.0
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise ConfigError(f"pattern source {text!r}: size must be 16..8192 pixels a side")
    if fps > 1000:
        raise ConfigError(f"pattern source {text!r}: fps must be <= 1000")
    return width, height, fps


class PatternSource(FrameSource):
    """A generated, paced test pattern (module docstring)."""

    def __init__(
        self,
        clock: Clock,
        *,
        width: int = 640,
        height: int = 480,
        fps: float = 30.0,
        frames: int = 0,
        seed: int = 0,
        frame_id: str = "camera",
        sleep: Callable[[float], None] = time.sleep,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(stale_check="both", frame_id=frame_id, monotonic=monotonic)
        if not (math.isfinite(fps) and fps >= 0):
            raise ConfigError(f"pattern fps must be a finite number >= 0, got {fps}")
        self._clock = clock
        self._sleep = sleep
        self.width, self.height, self.fps = width, height, fps
        self.limit = frames
        self._rng = np.random.default_rng(seed)
        y = np.linspace(0, 230, height, dtype=np.float32)[:, None]  # + noise < 256
        x = np.linspace(0, 230, width, dtype=np.float32)[None, :]
        base = np.empty((height, width, 3), dtype=np.uint8)
        base[..., 0] = x.astype(np.uint8)
        base[..., 1] = y.astype(np.uint8)
        base[..., 2] = ((x + y) / 2).astype(np.uint8)
        self._base = base
        self._start_s: float | None = None
        self._next = 0  # the next frame number to hand out

    def describe(self) -> str:
        return f"pattern {self.width}x{self.height}@{self.fps:g}"

    def render(self, n: int) -> np.ndarray:
        """Frame ``n``'s pixels."""
        import cv2

        image = self._base.copy()
        bar = (n * 7) % self.width
        image[:, bar:bar + max(2, self.width // 40)] = (230, 230, 230)
        noise = self._rng.integers(0, 24, size=(self.height // 8, self.width // 8, 1),
                                   dtype=np.uint8)
        grain = np.asarray(cv2.resize(noise, (self.width, self.height),
                                      interpolation=cv2.INTER_NEAREST), dtype=np.uint8)
        image += grain[..., None]
        cv2.putText(image, f"{n:06d}", (8, max(24, self.height // 10)), cv2.FONT_HERSHEY_SIMPLEX,
                    max(0.5, self.height / 480), (0, 0, 0), 2)
        return image

    def _read_frame(self, timeout_s: float | None) -> Frame | None:
        now = self._monotonic()
        if self._start_s is None:
            self._start_s = now
        n = self._next
        if self.fps > 0:
            due = self._start_s + n / self.fps
            if now < due:
                wait = due - now
                if timeout_s is not None and wait > timeout_s:
                    self._sleep(timeout_s)
                    return None
                self._sleep(wait)
                now = self._monotonic()
            newest = int((now - self._start_s) * self.fps)  # the frame the sensor holds now
            if newest > n:
                self.counters.dropped += newest - n
                n = newest
        if self.limit and n >= self.limit:
            self.ended = True
            return None
        self._next = n + 1
        image = self.render(n)
        host_ns = self._clock.now_ns()
        return Frame(host_ns, image=image, sequence=n, frame_id=self.frame_id,
                     device_ns=None)
