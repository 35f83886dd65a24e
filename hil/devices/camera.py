"""The camera as a device of ``hil record``: table ``[camera]``.

Keys: ``source`` (one string: a device index ``"0"`` or ``/dev/videoN``, a stream URL, a video
file, ``"pattern:640x480@30"`` (a generated test pattern), ``"replay:run.mcap"`` (the
``/camera/image`` topic of a log), ``"sim:render"`` (the simulated camera: renders the
simulated field from the simulated robot and PTZ head, :mod:`hil_mocks.sim.camera`; its truth
goes to ``/groundtruth/detections``, ``[camera.faults]`` ``drop_rate``, ``corrupt_rate``,
``seed``)),
``width``, ``height``, ``fps`` (asked of a device), ``rate`` (files and replays: 1 real time,
0 as fast as possible; default 1), ``quality`` (JPEG, 1..100, default 90), ``frame_id``,
``stale_check`` (both | content | timestamp | none), ``[camera.calibration]`` (``fx, fy, cx,
cy`` in pixels, ``d`` = distortion coefficients, ``distortion_model`` (plumb_bob),
``width``/``height`` (default: the table's)), ``[camera.driver]``
(:class:`drivers.camera.CameraConfig`), ``optional``, ``enabled``.

Topics: ``/camera/image`` (``foxglove.CompressedImage``, JPEG; frames that came compressed,
as from a replay, are logged as they came, not re-encoded) and ``/camera/calibration``
(``foxglove.CameraCalibration``: before the first frame and whenever it changes; a live source
has one only if ``[camera.calibration]`` gives it). Log time = the frame's arrival stamp.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.camera.driver import CameraConfig, CameraDriver
from drivers.camera.source import CameraInfo, Frame, FrameSource, FrameSourceError
from drivers.errors import ConfigError
from hil.config import ConfigFileError
from hil.devices.base import DeviceContext, DeviceKind, Publish, register, sub_table
from hil_base.checks import Integer, Real, Text
from hil_base.clock import Clock

if TYPE_CHECKING:
    from hil_mocks.sim.rig import CameraSim, SimRig


def rendered_posts(rendered: Any) -> range:
    """Post indices of a rendered frame's world when the rig names no landmark ids."""
    n = max([m.post_index for m in rendered.markers] + [p.post_index for p in rendered.posts],
            default=-1)
    return range(n + 1)

TOPIC = "/camera/image"
CALIBRATION_TOPIC = "/camera/calibration"
SIM_RENDER = "sim:render"
SIM_DEFAULT_FPS = 15.0
DETECTIONS_TOPIC = "/groundtruth/detections"
CALIBRATION_KEYS = frozenset({"fx", "fy", "cx", "cy", "d", "distortion_model", "width",
                              "height"})


def compressed_image(frame: Frame, quality: int = 90) -> Any:
    """A frame as ``foxglove.CompressedImage``: its own bytes if it came as JPEG/PNG, else
    JPEG at ``quality``."""
    import cv2
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    if frame.data is not None and frame.format in ("jpeg", "png"):
        data, fmt = frame.data, frame.format
    else:
        ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
            raise FrameSourceError(f"JPEG encoding of frame {frame.sequence} failed")
        data, fmt = buf.tobytes(), "jpeg"
    msg = CompressedImage(frame_id=frame.frame_id, data=data, format=fmt)
    msg.timestamp.FromNanoseconds(frame.host_ns)
    return msg


def camera_calibration(info: CameraInfo, stamp_ns: int) -> Any:
    """:class:`CameraInfo` as ``foxglove.CameraCalibration``."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    msg = CameraCalibration(frame_id=info.frame_id, width=info.width, height=info.height,
                            distortion_model=info.distortion_model, D=list(info.d),
                            K=list(info.k), R=list(info.r), P=list(info.p or ()))
    msg.timestamp.FromNanoseconds(stamp_ns)
    return msg


def _rule(table: str, key: str, rule: Any, value: Any) -> Any:
    try:
        return rule.check(value)
    except ValueError as exc:
        raise ConfigFileError(f"[{table}] {key} must be {exc}, got {value!r}") from None


class CameraSpec:
    """A checked camera source: the table's keys, and how to open it (also ``hil camera``)."""

    def __init__(self, cfg: dict[str, Any], table: str = "camera") -> None:
        source = cfg.get("source")
        if isinstance(source, int) and not isinstance(source, bool):
            source = str(source)
        if not isinstance(source, str) or not source.strip():
            raise ConfigFileError(f'[{table}] needs source = "0" | "/dev/video0" | <URL> | '
                                  '<video file> | "pattern:640x480@30" | "replay:<log.mcap>"')
        self.source = source
        self.width = _rule(table, "width", Integer("px", ge=1, optional=True),
                           cfg.get("width"))
        self.height = _rule(table, "height", Integer("px", ge=1, optional=True),
                            cfg.get("height"))
        self.fps = _rule(table, "fps", Real("Hz", gt=0, optional=True), cfg.get("fps"))
        self.rate = _rule(table, "rate", Real("", ge=0), cfg.get("rate", 1.0))
        self.quality = _rule(table, "quality", Integer(ge=1, le=100), cfg.get("quality", 90))
        self.frame_id = _rule(table, "frame_id", Text(), cfg.get("frame_id", "camera"))
        self.stale_check = _rule(table, "stale_check",
                                 Text(choices=("both", "content", "timestamp", "none")),
                                 cfg.get("stale_check", "both"))
        self.table = table
        if source == SIM_RENDER:
            self.kind = "sim"
        elif source.startswith("pattern:"):
            from drivers.camera.pattern import parse_pattern

            self.kind = "pattern"
            self.pattern = parse_pattern(source)
        elif source.startswith("replay:"):
            self.kind = "replay"
            self.replay_path = Path(source[len("replay:"):])
            if not self.replay_path.is_file():
                raise ConfigFileError(f"[{table}] source {source!r}: no such MCAP file")
        else:
            from drivers.camera.opencv import parse_source

            self.kind, _ = parse_source(source)
        self._cal = self._calibration(sub_table(cfg, table, "calibration"), table)
        self.calibration: CameraInfo | None = None  #: complete once the size is known
        if self._cal is not None:
            size = self.pattern[:2] if self.kind == "pattern" else (None, None)
            self.calibration = self._info(*size) if None not in size else None

    def _calibration(self, cal: dict[str, Any], table: str) -> dict[str, Any] | None:
        if not cal:
            return None
        unknown = set(cal) - CALIBRATION_KEYS
        if unknown:
            raise ConfigFileError(f"unknown keys in [{table}.calibration]: {sorted(unknown)}")
        where = f"{table}.calibration"
        values = {k: _rule(where, k, Real("px", gt=0), cal.get(k)) for k in ("fx", "fy")}
        values.update({k: _rule(where, k, Real("px"), cal.get(k)) for k in ("cx", "cy")})
        d = cal.get("d", [])
        if not (isinstance(d, list) and all(isinstance(v, int | float) and not isinstance(
                v, bool) and math.isfinite(v) for v in d)):
            raise ConfigFileError(f"[{where}] d must be a list of finite numbers, got {d!r}")
        values["width"] = _rule(where, "width", Integer("px", ge=1, optional=True),
                                cal.get("width", self.width))
        values["height"] = _rule(where, "height", Integer("px", ge=1, optional=True),
                                 cal.get("height", self.height))
        values["model"] = _rule(where, "distortion_model", Text(),
                                cal.get("distortion_model", "plumb_bob"))
        values["d"] = d
        return values

    def _info(self, width: int | None, height: int | None) -> CameraInfo:
        """The calibration at the size the table gives, else the source's (``width``)."""
        cal = self._cal
        assert cal is not None
        w, h = cal["width"] or width, cal["height"] or height
        if not w or not h:
            raise ConfigFileError(f"[{self.table}.calibration] needs width and height: the "
                                  f"source does not report its frame size")
        try:
            return CameraInfo.pinhole(w, h, cal["fx"], cal["fy"], cal["cx"], cal["cy"],
                                      cal["d"], distortion_model=cal["model"],
                                      frame_id=self.frame_id)
        except ConfigError as exc:
            raise ConfigFileError(f"[{self.table}.calibration] {exc}") from None

    def describe(self) -> str:
        return f"camera {self.source}"

    def open(self, clock: Clock) -> FrameSource:
        """Open the source (FrameSourceError, one line, if it is not there)."""
        source: FrameSource
        if self.kind == "sim":
            raise ConfigFileError(f'[{self.table}] source = "sim:render" is the simulated '
                                  "camera of a simulated robot: use it in hil record or hil "
                                  "simulate")
        if self.kind == "pattern":
            from drivers.camera.pattern import PatternSource

            width, height, fps = self.pattern
            source = PatternSource(clock, width=width, height=height, fps=fps,
                                   frame_id=self.frame_id)
        elif self.kind == "replay":
            from hil_mocks.camera_replay import McapFrameSource

            source = McapFrameSource(self.replay_path, rate=self.rate,
                                     stale_check=self.stale_check)
        else:
            from drivers.camera.opencv import VideoCaptureSource

            source = VideoCaptureSource(self.source, clock, width=self.width,
                                        height=self.height, fps=self.fps,
                                        rate=self.rate if self.kind == "file" else 0.0,
                                        stale_check=self.stale_check, frame_id=self.frame_id)
        if self._cal is not None:
            if self.calibration is None:
                size = getattr(source, "size", (0, 0))
                try:
                    self.calibration = self._info(*size)
                except ConfigFileError:
                    source.close()
                    raise
            source.calibration = self.calibration
        return source


class CameraPublisher:
    """The driver's sinks: frames -> ``/camera/image``, calibration -> ``/camera/calibration``
    (the JPEG encoding runs in the driver's reader thread)."""

    def __init__(self, publish: Publish, quality: int) -> None:
        self.publish = publish
        self.quality = quality

    def frame(self, frame: Frame) -> None:
        self.publish(TOPIC, compressed_image(frame, self.quality), log_time_ns=frame.host_ns)

    def calibration(self, info: CameraInfo, stamp_ns: int) -> None:
        self.publish(CALIBRATION_TOPIC, camera_calibration(info, stamp_ns), log_time_ns=stamp_ns)


@register
class Camera(DeviceKind[FrameSource]):
    table = "camera"
    health_key = "camera"
    keys = frozenset({"source", "width", "height", "fps", "rate", "quality", "frame_id",
                      "stale_check", "calibration", "driver", "faults"})
    topics = {TOPIC: "frames", CALIBRATION_TOPIC: "calibrations", DETECTIONS_TOPIC: "truths"}

    def __init__(self, cfg: dict[str, Any]) -> None:
        super().__init__(cfg)
        self.spec = CameraSpec(self.cfg)
        try:
            self.driver_config = CameraConfig.from_config(sub_table(self.cfg, "camera",
                                                                    "driver"))
        except ConfigError as exc:
            raise ConfigFileError(f"[camera.driver] {exc}") from None

        self._sim: CameraSim | None = None
        self._landmark_ids: tuple[int, ...] | None = None
        faults = sub_table(self.cfg, "camera", "faults")
        if faults and self.spec.kind != "sim":
            raise ConfigFileError("[camera.faults] is for the simulated camera (sim:render)")

    @property
    def simulated(self) -> bool:
        return self.spec.kind == "sim"

    def attach_simulator(self, rig: SimRig) -> None:
        self._sim = rig.add_camera(SIM_RENDER, fps=self.spec.fps or SIM_DEFAULT_FPS,
                                   frame_id=self.spec.frame_id,
                                   faults=sub_table(self.cfg, "camera", "faults"))
        self._landmark_ids = rig.landmark_ids

    def describe(self) -> str:
        return self.spec.describe()

    def _open(self, ctx: DeviceContext) -> FrameSource:
        if self._sim is None:
            return self.spec.open(ctx.clock)
        from hil.pipeline.truth import detections_message

        publish = ctx.publish
        ids = self._landmark_ids

        def truth(frame: Frame, rendered: Any, view: Any) -> None:
            lids = ids if ids is not None else rendered_posts(rendered)
            publish(DETECTIONS_TOPIC, detections_message(frame.host_ns, rendered, list(lids),
                                                         view), log_time_ns=frame.host_ns)

        return self._sim.open(ctx.clock, on_truth=truth)

    def open_transport(self, ctx: DeviceContext) -> FrameSource:
        return self._open(ctx)

    def build(self, ctx: DeviceContext, transport: FrameSource | None) -> CameraDriver:
        sink = CameraPublisher(ctx.publish, self.spec.quality)
        return CameraDriver(transport, ctx.clock, self.driver_config,
                            source_factory=lambda: self._open(ctx),
                            on_event=sink.frame, on_calibration=sink.calibration,
                            label=self.label)
