"""The simulated camera (``[camera] source = "sim:render"``): a
:class:`~drivers.camera.source.FrameSource` that renders the simulated field
(:mod:`hil_mocks.render`) from the simulated robot's pose and the simulated PTZ head's pan,
tilt and zoom at the frame's time.

Frame ``n`` is due at ``start_ns + n / fps`` on the injected clock. ``_read_frame(timeout)``
waits for it on the time base (real time: :class:`~hil_mocks.timebase.RealTimebase`; a
stepped run calls ``read(0)`` exactly at the due times and never waits), renders the scene as
it is then, and returns the BGR frame stamped with the clock (``host_ns``). A reader late by
more than one period skips the frames it missed and counts them ``dropped``, as a sensor that
overwrites its buffer. Each rendered frame and its truth (:class:`RenderedFrame`: exact marker
corners and ids, post boxes, the camera pose) go to ``on_truth(frame, rendered, truth)``
before the frame is returned, so a recorder writes the truth next to the image.

Faults (:class:`CameraFaultConfig`, seeded): ``drop_rate`` (a frame is lost: ``dropped``),
``corrupt_rate`` (the frame is delivered as JPEG bytes cut short and garbled: a consumer's
decoder fails on it). Counted in :attr:`RenderFrameSource.injected`.

Not modelled: exposure time and motion blur, rolling shutter, the lens's zoom and focus
dynamics, a camera's own clock (``device_ns`` is None), and everything the renderer leaves out
(docs/mocks.md, "Camera renderer").
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.camera.source import CameraInfo, Frame, FrameSource
from hil_base.checks import Integer, Real, check_fields, rule
from hil_base.clock import Clock
from hil_mocks.errors import SimConfigError
from hil_mocks.motion import Pose2D
from hil_mocks.render import RenderedFrame, Renderer
from hil_mocks.sim.route import integrate_unicycle
from hil_mocks.timebase import Timebase

NS = 1_000_000_000
_P = Real("(probability)", ge=0, le=1)


@dataclass(frozen=True)
class CameraFaultConfig:
    seed: int = rule(Integer(), 0)
    drop_rate: float = rule(_P, 0.0)
    corrupt_rate: float = rule(_P, 0.0)

    def __post_init__(self) -> None:
        check_fields(self, SimConfigError, "camera faults")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> CameraFaultConfig:
        unknown = set(cfg) - {"seed", "drop_rate", "corrupt_rate"}
        if unknown:
            raise SimConfigError(f"unknown [camera.faults] keys: {sorted(unknown)}")
        return cls(**dict(cfg))


@dataclass
class CameraFaultCounts:
    dropped: int = 0
    corrupted: int = 0
    late_skipped: int = 0  #: frames skipped because the reader was late (real time)


@dataclass(frozen=True)
class FrameTruth:
    """What a frame was rendered from: the robot pose and head angles at ``stamp_ns``."""

    stamp_ns: int
    pose: Pose2D
    pan_rad: float
    tilt_rad: float
    zoom_ratio: float


def pose_at(sim: Any, stamp_ns: int) -> Pose2D:
    """The simulated robot's pose at ``stamp_ns``: the last tick's pose, moved on at that
    tick's speeds for the time since (a frame between two ticks)."""
    motion = sim.motion
    dt_s = (stamp_ns - sim.t_ns) / NS
    if dt_s <= 0:
        return motion.pose
    return integrate_unicycle(motion.pose, motion.v_mps, motion.omega_radps, dt_s)


def camera_info(renderer: Renderer, frame_id: str = "camera") -> CameraInfo:
    """The renderer's camera as the calibration a real camera would publish."""
    cam = renderer.camera
    K = cam.K
    return CameraInfo(cam.width_px, cam.height_px, tuple(float(v) for v in K.ravel()),
                      tuple(float(v) for v in cam.D), distortion_model=cam.distortion_model,
                      frame_id=frame_id)


HeadAt = Callable[[], tuple[float, float, float]]
TruthSink = Callable[[Frame, RenderedFrame, FrameTruth], None]


class RenderFrameSource(FrameSource):
    """Rendered frames of the simulated field (module docstring)."""

    def __init__(
        self,
        renderer: Renderer,
        sim: Any,
        *,
        clock: Clock,
        timebase: Timebase,
        fps: float,
        head_at: HeadAt | None = None,
        frame_id: str = "camera",
        faults: CameraFaultConfig | None = None,
        on_truth: TruthSink | None = None,
    ) -> None:
        if not (math.isfinite(fps) and fps > 0):
            raise SimConfigError(f"camera fps must be > 0, got {fps}")
        super().__init__(stale_check="none", frame_id=frame_id,
                         monotonic=lambda: timebase.now_ns() / NS)
        self.renderer = renderer
        self.sim = sim
        self.clock = clock
        self.timebase = timebase
        self.fps = float(fps)
        self.head_at = head_at or (lambda: (0.0, 0.0, 1.0))
        self.faults = faults or CameraFaultConfig()
        self.injected = CameraFaultCounts()
        self.on_truth = on_truth
        self.calibration = camera_info(renderer, frame_id)
        self._rng = random.Random(self.faults.seed)
        self.start_ns = clock.now_ns()
        self._n = 0  # the next frame's index

    def describe(self) -> str:
        return "simulated camera sim:render"

    def due_ns(self, n: int | None = None) -> int:
        """When frame ``n`` (default: the next) is due on the clock."""
        k = self._n if n is None else n
        return self.start_ns + round(k * NS / self.fps)

    def _read_frame(self, timeout_s: float | None) -> Frame | None:
        now = self.clock.now_ns()
        due = self.due_ns()
        if now < due:
            wait_s = (due - now) / NS
            if timeout_s is not None and wait_s > timeout_s:
                self.timebase.sleep(timeout_s)
                return None
            self.timebase.sleep(wait_s)
            now = self.clock.now_ns()
            if now < due:  # a time base that did not move (a stepped run): not yet
                return None
        behind = int((now - due) * self.fps // NS)  # whole periods late
        if behind > 0:
            self._n += behind
            self.counters.dropped += behind
            self.injected.late_skipped += behind
        self._n += 1
        lost = self.faults.drop_rate > 0 and self._rng.random() < self.faults.drop_rate
        corrupt = self.faults.corrupt_rate > 0 and self._rng.random() < self.faults.corrupt_rate
        pose = pose_at(self.sim, now)
        pan, tilt, zoom = self.head_at()
        rendered = self.renderer.render(pose.x_m, pose.y_m, pose.theta_rad, pan, tilt, zoom)
        if lost:
            self.injected.dropped += 1
            self.counters.dropped += 1
            return None
        truth = FrameTruth(now, pose, pan, tilt, zoom)
        if corrupt:
            import cv2

            self.injected.corrupted += 1
            ok, buf = cv2.imencode(".jpg", rendered.image)
            # the start-of-image marker, then a third of the frame's length of noise: no
            # header, no image a JPEG decoder can find
            data = bytes(buf[:2]) + self._rng.randbytes(max(16, len(buf) // 3))
            frame = Frame(now, data=data, format="jpeg", sequence=self._n,
                          frame_id=self.frame_id)
        else:
            frame = Frame(now, image=rendered.image, sequence=self._n, frame_id=self.frame_id)
        if self.on_truth is not None:
            self.on_truth(frame, rendered, truth)
        return frame
