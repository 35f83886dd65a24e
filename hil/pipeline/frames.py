"""One camera frame -> ``hil.LandmarkObservations``: the perception part of the stages, shared by
the replay (:class:`hil.pipeline.stages.FieldReplay`) and the live pipeline (``hil run``,
:mod:`hil.pipeline.live`), so a frame gives the same observations in both.

:class:`FramePerception` holds the camera model (from a ``CameraInfo``, zoomed by the head's
zoom), the marker and blob extractors and the mount of the :class:`Settings`; the head's
:class:`~drivers.ptz.history.PositionHistory` (:attr:`FramePerception.history`, None: no head,
a fixed camera at pan 0 unless ``has_head``); the truth of the drawn frames
(:attr:`FramePerception.drawn`, :attr:`FramePerception.truth_landmarks`) for the ``true_id``
labels. :meth:`FramePerception.covered` says whether the history has the samples a frame's pan
needs (one poll period after it); :meth:`FramePerception.perceive` decodes the frame, looks up
the pointing at its stamp (docs/perception.md, "Pan at the frame's time"), extracts and turns
the detections into the robot frame. Every frame left out is counted by reason in
:attr:`FramePerception.counters`, never raised.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.camera.source import Frame, FrameDecodeError
from drivers.errors import DriverError
from drivers.ptz.errors import PointingUnavailableError
from drivers.ptz.history import PositionHistory
from hil.pipeline import truth
from logs.schemas import LandmarkObservation, LandmarkObservations

if TYPE_CHECKING:
    from hil.pipeline.stages import Settings

LOG = logging.getLogger(__name__)
NS = 1_000_000_000
#: the timing uncertainty of a polled head position (half a VISCA pan-tilt inquiry's round
#: trip at 9600 baud: 16 bytes, 17 ms): adds |pan rate| x this to the pan's standard deviation
POINTING_TIME_SIGMA_S = 0.0085
#: the pan's own resolution: one unit of a Sony EVI-D70 (0.075 deg) / sqrt(12)
PAN_RESOLUTION_SIGMA_RAD = math.radians(0.075) / math.sqrt(12)
#: frames' truth kept for frames not perceived yet (dropped frames' truth is forgotten)
MAX_DRAWN = 64

#: ``add(stage, t0)``: time spent in a stage since ``t0`` = :func:`stamp`'s (wall, CPU) pair
TimeSink = Callable[[str, tuple[float, float]], None]


def stamp() -> tuple[float, float]:
    """(wall, this thread's CPU) seconds, for the per-stage times."""
    return time.perf_counter(), time.thread_time()


def wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


class FramePerception:
    """Frames -> observations in the robot frame (module docstring)."""

    def __init__(self, settings: Settings, *, poll_period_ns: int, has_head: bool,
                 labelled: bool, counters: Counter[str] | None = None,
                 add_time: TimeSink | None = None, keep_pointing: bool = True) -> None:
        self.settings = settings
        self.poll_period_ns = poll_period_ns
        #: the log or the robot has a PTZ head: without its history a frame has no pointing
        self.has_head = has_head
        #: truth is expected (a frame without drawn truth is counted)
        self.labelled = labelled
        self.counters: Counter[str] = counters if counters is not None else Counter()
        self._add = add_time or (lambda stage, t0: None)
        self.history: PositionHistory | None = None
        self.pan_speed_max_rad_s = math.radians(100.0)  # a head of unknown model
        self.truth_landmarks: dict[int, truth.LandmarkTruth] = {}
        self.drawn: dict[int, Any] = {}
        self.calibration: Any = None
        self.last_pixels: tuple[np.ndarray, ...] = ()
        #: per perceived frame: (stamp_ns, pan_rad, tilt_rad, zoom, pan_std_rad) it was given
        #: (kept only with ``keep_pointing``: a live run would grow it without end)
        self.frame_pointing: list[tuple[int, float, float, float, float]] = []
        self.keep_pointing = keep_pointing

    # ------------------------------------------------------------------ set-up
    def set_calibration(self, calibration: Any) -> None:
        """The camera model of a ``CameraInfo`` (or ``foxglove.CameraCalibration``)."""
        from perception import (
            BlobExtractor,
            BlobSettings,
            CameraModel,
            HeadMount,
            MarkerExtractor,
            MarkerSettings,
        )

        c = calibration
        d = getattr(c, "d", None)
        if d is None:  # foxglove.CameraCalibration
            d, k, r, p = c.D, c.K, c.R, c.P
        else:
            k, r, p = c.k, c.r, c.p
        self._camera = CameraModel.from_fields(
            width=c.width, height=c.height, distortion_model=c.distortion_model, D=list(d),
            K=list(k), R=list(r), P=list(p or ()))
        s = self.settings
        self._markers = MarkerExtractor(self._camera, MarkerSettings.from_mapping(s.markers))
        self._blobs = (BlobExtractor(self._camera, BlobSettings.from_mapping(s.blobs))
                       if s.blobs else None)
        self._mount = HeadMount.from_mapping(s.mount)
        self.calibration = calibration
        self._zoomed: dict[float, Any] = {}

    def add_drawn(self, stamp_ns: int, message: Any) -> None:
        """A frame's ``/groundtruth/detections``."""
        self.drawn[stamp_ns] = truth.parse_detections(message)
        if len(self.drawn) > MAX_DRAWN:  # frames that never came (dropped): forget their truth
            for k in sorted(self.drawn)[:-MAX_DRAWN]:
                del self.drawn[k]

    # ------------------------------------------------------------------ pointing
    def covered(self, stamp_ns: int, after_ns: int | None = None) -> bool:
        """True when the head's history reaches ``after_ns`` (default one poll period) past
        ``stamp_ns`` (the pan's rate and curvature at the frame need the samples either side),
        or there is no head."""
        hist = self.history
        after = self.poll_period_ns if after_ns is None else after_ns
        return hist is None or (hist.latest is not None and hist.latest.stamp_ns >=
                                stamp_ns + after)

    def pointing(self, stamp_ns: int) -> tuple[float, float, float, float] | None:
        """(pan, tilt, zoom, pan_std) at ``stamp_ns``, or None."""
        hist = self.history
        if hist is None:
            if self.has_head:
                return None
            return (0.0, 0.0, 1.0, 0.0)  # no head: a fixed camera
        try:
            p = hist.at(stamp_ns)
        except PointingUnavailableError:
            return None
        # the pan's uncertainty: the sample times' (|rate| x POINTING_TIME_SIGMA_S), the units'
        # resolution, and linear interpolation across a change of speed (the head starting,
        # stopping, turning back between two samples): a quarter of the second difference of
        # the interpolated pan one poll period either side
        rate = curvature = 0.0
        step = self.poll_period_ns
        before, after = hist.get(stamp_ns - step), hist.get(stamp_ns + step)
        if before is not None and after is not None:
            d1 = wrap(after.pan_rad - p.pan_rad)
            d0 = wrap(p.pan_rad - before.pan_rad)
            rate = (d0 + d1) / (2 * step / NS)
            curvature = abs(d1 - d0) / 4
        var = (rate * POINTING_TIME_SIGMA_S) ** 2 + PAN_RESOLUTION_SIGMA_RAD ** 2 \
            + curvature ** 2
        if p.kind == "extrapolated":
            # past the samples the head may have started or stopped: as far as its top speed
            # takes it in that time (conservative; the filter then barely uses the bearing)
            self.counters["extrapolated_pointing"] += 1
            latest = hist.latest
            past_ns = (stamp_ns - latest.stamp_ns if latest is not None and stamp_ns >
                       latest.stamp_ns else hist.max_extrapolation_ns)  # (before the first)
            var += (self.pan_speed_max_rad_s * past_ns / NS) ** 2
        std = math.sqrt(var)
        return p.pan_rad, p.tilt_rad, p.zoom_ratio, std

    # ------------------------------------------------------------------ labels
    def true_ids(self, stamp_ns: int, dets: list[Any]) -> list[int | None]:
        drawn = self.drawn.pop(stamp_ns, None)
        if drawn is None:
            if self.labelled:
                self.counters["frames_without_truth"] += 1
            return [d.true_id if d.kind == "marker" else None for d in dets]
        markers, posts = drawn
        out: list[int | None] = []
        for d in dets:
            lid = -1
            if d.kind == "marker":
                for m in markers:
                    if m.marker_id == d.true_id and m.dictionary == d.label:
                        lid = m.landmark_id
                        break
            else:
                cx, cy = (float(v) for v in np.asarray(d.image_points_px).mean(axis=0))
                for p in posts:
                    lm = self.truth_landmarks.get(p.landmark_id)
                    x0, y0, x1, y1 = p.bbox_px
                    if lm is not None and lm.kind == "blob" and lm.colour == d.label and \
                            x0 - 2 <= cx <= x1 + 2 and y0 - 2 <= cy <= y1 + 2:
                        lid = p.landmark_id
                        break
            if lid == -1:
                self.counters["unmatched_detections"] += 1
            out.append(lid)
        return out

    # ------------------------------------------------------------------ one frame
    def _decode(self, frame: Frame) -> np.ndarray:
        """The frame's pixels: a JPEG decoded straight to grey when only markers run (the
        decoder's luma, 0.6 instead of 1.5 ms at 640x480, and no conversion after), else
        the frame's own decode (colour for the blobs)."""
        data = frame.data
        if self.settings.blobs or not data or frame.format not in ("jpeg", "jpg"):
            return frame.image
        import cv2

        gray = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
        return gray if gray is not None else frame.image  # (raises, counted, if it is bad)

    def perceive(self, frame: Frame, calibration: Any = None) -> LandmarkObservations | None:
        """The frame's observations (None: left out, counted). ``calibration``: the camera's,
        used if none was set yet."""
        from perception import to_robot_frame

        c = self.counters
        stamp_ns = frame.host_ns
        t0 = stamp()  # decoded first: every frame that does not decode is counted as such
        try:
            image = self._decode(frame)
        except FrameDecodeError:
            self._add("jpeg_decode", t0)
            c["frames_undecodable"] += 1
            return None
        self._add("jpeg_decode", t0)
        if self.calibration is None:
            if calibration is None:
                c["frames_without_calibration"] += 1
                return None
            self.set_calibration(calibration)
        pointing = self.pointing(stamp_ns)
        if pointing is None:
            c["frames_without_pointing"] += 1
            return None
        pan, tilt, zoom, pan_std = pointing
        if self.keep_pointing:
            self.frame_pointing.append((stamp_ns, pan, tilt, zoom, pan_std))
        t1 = stamp()
        cam = self._camera
        if abs(zoom - 1.0) > 1e-6:
            key = round(zoom, 4)
            if key not in self._zoomed:
                self._zoomed[key] = self._camera.zoomed(key)
            cam = self._zoomed[key]
        try:
            found = self._markers.extract(image, camera=cam)
            self._add("markers", t1)
            t2 = stamp()
            if self._blobs is not None:
                found = found + self._blobs.extract(image, camera=cam)
                self._add("blobs", t2)
        except DriverError:
            raise
        except Exception as exc:  # a frame of the wrong size, a degenerate image: counted
            c["frames_failed"] += 1
            LOG.debug("perception failed on frame %d: %s", frame.sequence, exc)
            return None
        t3 = stamp()
        c["frames"] += 1
        c["detections"] += len(found.detections)
        c["candidates_rejected"] += found.n_candidates_rejected
        for g in found.gated:
            c[f"gated_{g.reason}"] += 1
        obs = to_robot_frame(found.detections, pan, tilt, self._mount, pan_std_rad=pan_std)
        c["skipped_detections"] += len(found.detections) - len(obs)
        ids = self.true_ids(stamp_ns, [o.detection for o in obs])
        msg = LandmarkObservations(stamp_ns=stamp_ns, observations=tuple(
            LandmarkObservation(range_m=o.range_m, bearing_rad=o.bearing_rad,
                                covariance=tuple(o.covariance.ravel().tolist()),
                                label=o.label, true_id=lid)
            for o, lid in zip(obs, ids)))
        c["observations"] += len(obs)
        #: each observation's outline in the image of the last frame perceived ((k, 2) pixels:
        #: a marker's 4 corners, a blob's box), in the order of its observations
        self.last_pixels = tuple(
            np.zeros((0, 2)) if o.detection is None else
            np.asarray(o.detection.image_points_px, dtype=float).reshape(-1, 2) for o in obs)
        self._add("robot_frame", t3)
        return msg
