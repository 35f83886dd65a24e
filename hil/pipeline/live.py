"""``hil run``: the pipeline live on the devices of a config (docs/pipeline.md, "hil run").

:class:`LiveSession` is ``hil record``'s :class:`~hil.runtime.RecordSession` (the same device
kinds, taps and recorder: every raw byte and frame is logged as ``hil record`` logs it) with:

- the head's sweep (:class:`hil.head_sweep.HeadSweep` on the session's PTZ driver, its
  commands on ``/ptz/commands``), ticked by the command's loop;
- a :class:`LivePipeline` fed with every decoded message the devices publish
  (``/odometry/wheels``, ``/ptz/state``, ``/camera/image``, ``/camera/calibration``, and on
  a simulated field ``/groundtruth/detections``): the frame perception of the replay stages
  (:class:`hil.pipeline.frames.FramePerception`: the pan interpolated at the frame's stamp from
  the live ``/ptz/state``, the robot-frame conversion) -> ``/perception/landmarks``, and the
  SLAM runner (:class:`slam.runner.SlamRunner`) -> ``/slam/pose``, ``/slam/pose_covariance``,
  ``/slam/map``, ``/slam/associations``, ``/tf`` (:class:`hil.slam_mcap.SlamRunWriter`), all in
  the same MCAP while it runs;
- on a simulated field (``[field] world = ...``) the simulators run the world's robot in real
  time, and its truth goes to ``/groundtruth/*`` (as ``hil simulate --realtime``);
- :class:`DeviceWatch`: a device whose link fails or that goes silent is counted as lost (and
  as back when it returns), on ``/diagnostics`` and in the summary; the run goes on.

**Order.** The runner needs its steps in stamp order; they come from several threads. Each
step waits in a heap until every source has passed its stamp: the odometry (an odometry
message with a later stamp arrived, or ``odometry_wait_s`` passed on the clock: encoders
silent or gone) and the camera (no earlier frame still waiting for its pointing, and a
later frame arrived, or none for ``frame_transit_s``: the camera gone). A step older than one
already applied is counted (``late_steps``) and left out. A frame waits for the head's
position one poll period after it (as in the replay), at most ``pointing_wait_s``; then it is
perceived or counted (``frames_without_pointing``). Without decisions (no camera frames, no
pointing), the predicted pose is still written every ``pose_period_s`` of odometry.

**Latency** (:class:`LatencyStats`): per decision from a frame, the clock from the frame's
arrival stamp to the moment its ``/slam/pose`` was written, split into the wait for the
pointing, perception, the wait for the step order and the SLAM (association, update, writing).
"""

from __future__ import annotations

import heapq
import json
import logging
import math
import queue
import threading
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from drivers.camera.source import Frame
from drivers.device import Device
from drivers.ptz.driver import PtzDriver
from drivers.ptz.history import PositionHistory, PtzSample
from hil.config import ConfigFileError
from hil.head_sweep import COMMAND_LOG_NAME, COMMAND_TOPIC, HeadSweep, Sweep, command_record
from hil.pipeline import truth
from hil.pipeline.frames import FramePerception, stamp
from hil.pipeline.stages import Settings
from hil.runtime import RecordPlan, RecordSession
from hil_base.checks import Flag, Real, Text
from hil_base.clock import Clock, SystemClock
from hil_mocks.sim.field_world import FieldWorld, resolve_world
from hil_mocks.sim.rig import SimRig
from logs.schemas import LandmarkObservations, PoseCovariance, PtzState

LOG = logging.getLogger(__name__)
NS = 1_000_000_000
ODOMETRY_TOPIC = "/odometry/wheels"
PTZ_TOPIC = "/ptz/state"
IMAGE_TOPIC = "/camera/image"
CALIBRATION_TOPIC = "/camera/calibration"
LANDMARKS_TOPIC = "/perception/landmarks"
#: the decoded topics the pipeline consumes
INPUT_TOPICS = frozenset({ODOMETRY_TOPIC, PTZ_TOPIC, IMAGE_TOPIC, CALIBRATION_TOPIC,
                          truth.DETECTIONS_TOPIC})
#: what the SLAM writer writes that the live pipeline writes itself (or the simulator does)
WRITER_SKIPS = frozenset({LANDMARKS_TOPIC, truth.POSE_TOPIC})
#: the estimated path drawn in /slam/map is thinned (every other point) past this many points,
#: so a long run's map messages stay small
MAX_PATH_POINTS = 2000
METHODS = ("lsda", "jcbb", "nn", "known")
#: latency percentiles are over the last this many decisions (1.9 h at 15 frames/s)
LATENCY_WINDOW = 100_000
WATCH_PERIOD_S = 0.1  #: the device watch looks at the devices' activity this often
RUN_METADATA_KIND = "run"
#: config tables of hil run besides hil record's
RUN_TABLES = ("field", "slam", "sweep", "perception", "live")


def _checked(table: str, key: str, rule: Any, value: Any) -> Any:
    try:
        return rule.check(value)
    except ValueError as exc:
        raise ConfigFileError(f"[{table}] {key} must be {exc}, got {value!r}") from None


def _table(cfg: Mapping[str, Any], name: str, known: set[str]) -> dict[str, Any]:
    value = cfg.get(name, {})
    if not isinstance(value, Mapping):
        raise ConfigFileError(f"[{name}] must be a table")
    unknown = set(value) - known
    if unknown:
        raise ConfigFileError(f"unknown keys in [{name}]: {sorted(unknown)} (known: "
                              f"{sorted(known)})")
    return dict(value)


# ---------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class LiveTiming:
    """``[live]``: how long the pipeline waits for its inputs (seconds)."""

    #: a frame waits at most this long after its arrival stamp for the head's position one
    #: poll period after it (as the replay)
    pointing_wait_s: float = 0.5
    #: the head's position must reach this far past a frame before it is perceived (None: one
    #: poll period, as the replay: the pan's rate and curvature need the samples either side)
    pointing_after_s: float | None = None
    #: a step waits at most this long for the odometry to pass its stamp (encoders gone); an
    #: odometry message later than this is left out (its motion lost): the CAN thread too
    #: can wait for the CPU on a loaded machine
    odometry_wait_s: float = 1.0
    #: an odometry step longer than this (the driver's outage: max_gap_s): the pose inside it
    #: is not known, the observation sets there are left out (``sets_in_odometry_gap``)
    odometry_gap_s: float = 0.5
    #: the camera silent (no frame reached the pipeline) this long: the steps after its last
    #: frame go on without it (a frame stamped on arrival took up to 2.1 s to reach the
    #: pipeline on the 2-core machine at a load average of 20: its renderer and JPEG encoder
    #: waiting for the CPU). Costs nothing while frames come: the next one releases the steps
    frame_transit_s: float = 3.0
    #: a device with no activity for this long is counted as lost (a failed link counts at
    #: once). Threads waited up to 2.1 s for the CPU on the loaded 2-core machine: 1 s counted
    #: a healthy rangefinder as lost there
    lost_after_s: float = 3.0
    #: without decisions, the predicted pose is written this often (of odometry time)
    pose_period_s: float = 0.2

    @classmethod
    def from_table(cls, t: Mapping[str, Any]) -> LiveTiming:
        kw = {k: _checked("live", k, Real("s", gt=0), t[k]) for k in cls.__dataclass_fields__
              if k in t and k != "pointing_after_s"}
        if "pointing_after_s" in t:
            kw["pointing_after_s"] = _checked("live", "pointing_after_s", Real("s", ge=0),
                                              t["pointing_after_s"])
        return cls(**kw)


@dataclass(frozen=True)
class SlamSettings:
    """``[slam]``: the runner's association and map settings."""

    da: str = "lsda"
    manage: bool = False
    max_range_m: float | None = None
    fov_deg: float = 360.0
    initial_pose: tuple[float, float, float] | None = None  #: x_m, y_m, heading_rad

    @classmethod
    def from_table(cls, t: Mapping[str, Any]) -> SlamSettings:
        da = _checked("slam", "da", Text(choices=METHODS), t.get("da", "lsda"))
        manage = _checked("slam", "manage", Flag(), t.get("manage", False))
        max_range = _checked("slam", "max_range_m", Real("m", gt=0, optional=True),
                             t.get("max_range_m"))
        fov = _checked("slam", "fov_deg", Real("deg", gt=0, le=360), t.get("fov_deg", 360.0))
        pose = t.get("initial_pose")
        initial = None
        if pose is not None:
            if not (isinstance(pose, list) and len(pose) == 3 and all(
                    isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    for v in pose)):
                raise ConfigFileError("[slam] initial_pose must be [x_m, y_m, heading_deg], "
                                      f"got {pose!r}")
            initial = (float(pose[0]), float(pose[1]), math.radians(float(pose[2])))
        return cls(da, manage, max_range, fov, initial)


def _sweep(t: Mapping[str, Any], world: FieldWorld | None) -> Sweep | None:
    enabled = _checked("sweep", "enabled", Flag(), t.get("enabled", True))
    if not enabled:
        return None
    base = world.head.sweep if world is not None else None

    def deg(key: str, default: float, rule: Any) -> float:
        return math.radians(_checked("sweep", key, rule, t.get(key, default)))

    pan_min = deg("pan_min_deg", math.degrees(base.pan_min_rad) if base else -60.0, Real("deg"))
    pan_max = deg("pan_max_deg", math.degrees(base.pan_max_rad) if base else 60.0, Real("deg"))
    if not pan_min < pan_max:
        raise ConfigFileError(f"[sweep] pan_min_deg must be < pan_max_deg, got "
                              f"{math.degrees(pan_min):g} >= {math.degrees(pan_max):g}")
    speed = deg("speed_deg_s", math.degrees(base.speed_rad_s) if base else 30.0,
                Real("deg/s", gt=0))
    tilt = deg("tilt_deg", math.degrees(base.tilt_rad) if base else 0.0, Real("deg"))
    zoom = _checked("sweep", "zoom", Real("", ge=1), t.get("zoom", base.zoom_ratio if base
                                                          else 1.0))
    dwell = _checked("sweep", "dwell_s", Real("s", ge=0), t.get("dwell_s", base.dwell_s if base
                                                               else 0.5))
    return Sweep(pan_min, pan_max, speed, tilt, zoom, dwell)


@dataclass
class RunPlan:
    """The checked config of ``hil run``: ``hil record``'s plan plus the pipeline's tables."""

    record: RecordPlan
    world: FieldWorld | None
    seed: int
    slam: SlamSettings
    sweep: Sweep | None
    perception: Settings
    timing: LiveTiming
    raw: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> RunPlan:
        rest = {k: v for k, v in cfg.items() if k not in RUN_TABLES}
        f = _table(cfg, "field", {"world", "seed"})
        world: FieldWorld | None = None
        seed = 0
        if f:
            if "world" not in f:
                raise ConfigFileError('[field] needs world = "room" | "yard" | <world file>')
            world = resolve_world(str(f["world"]))
            seed = f.get("seed", world.seed)
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise ConfigFileError(f"[field] seed must be an integer >= 0, got {seed!r}")
        record = RecordPlan.from_config(rest)
        if "camera" not in record.devices:
            raise ConfigFileError("hil run needs a [camera] (the landmarks); to record "
                                  "without one, use hil record")
        if world is not None and "sim" in cfg:
            raise ConfigFileError("[sim] is hil record's simulated room; with [field] the "
                                  "simulators run the field's world")
        slam = SlamSettings.from_table(_table(cfg, "slam", {"da", "manage", "max_range_m",
                                                              "fov_deg", "initial_pose"}))
        sweep_t = _table(cfg, "sweep", {"enabled", "pan_min_deg", "pan_max_deg",
                                        "speed_deg_s", "tilt_deg", "zoom", "dwell_s"})
        sweep = _sweep(sweep_t, world) if "ptz" in record.devices else None
        per = _table(cfg, "perception", {"mount", "markers", "blobs"})
        base: dict[str, Any] = {}
        if world is not None:
            m = world.camera.mount
            base = {"mount": {"x_m": m.x_m, "y_m": m.y_m, "z_m": m.z_m, "yaw_rad": m.yaw_rad,
                              "tilt_rad": m.tilt_rad},
                    "markers": world.perception.get("markers", {}),
                    "blobs": world.perception.get("blobs")}
        for key in ("mount", "markers", "blobs"):  # a table given replaces the world's
            if key in per:
                if not isinstance(per[key], Mapping):
                    raise ConfigFileError(f"[perception.{key}] must be a table")
                base[key] = dict(per[key])
        if "ptz" in record.devices:
            ptz = record.devices["ptz"]
            base["ptz"] = {k: ptz[k] for k in ("protocol", "profile", "poll_rate_hz")
                           if k in ptz}
        if "encoders" in record.devices and "driver" in record.devices["encoders"]:
            base["encoders"] = dict(record.devices["encoders"]["driver"])
        settings = Settings.of_log({}, base)
        _check_perception(settings)
        timing = LiveTiming.from_table(_table(cfg, "live", set(LiveTiming.__dataclass_fields__)))
        return cls(record, world, seed, slam, sweep, settings, timing, dict(cfg))

    def metadata(self) -> dict[str, str]:
        """The log's ``hil.recorder`` metadata (what ``hil perceive`` reads back)."""
        s = self.perception
        out = {"kind": RUN_METADATA_KIND, "realtime": "1",
               "pipeline": json.dumps({"mount": s.mount, "markers": s.markers,
                                       "blobs": s.blobs, "ptz": s.ptz,
                                       "encoders": s.encoders}, sort_keys=True, default=str),
               "slam": json.dumps(vars(self.slam), sort_keys=True, default=str)}
        if self.world is not None:
            out.update({"world_name": self.world.name, "world": self.world.text,
                        "seed": str(self.seed)})
        return out


def _check_perception(s: Settings) -> None:
    """The perception settings' own checks now, before any device opens."""
    from perception import BlobSettings, HeadMount, MarkerSettings
    from perception.errors import PerceptionError

    try:
        MarkerSettings.from_mapping(s.markers)
        if s.blobs:
            BlobSettings.from_mapping(s.blobs)
        HeadMount.from_mapping(s.mount)
    except PerceptionError as exc:
        raise ConfigFileError(f"[perception] {exc}") from None


# ---------------------------------------------------------------------------------- latency
def _window() -> deque[int]:
    return deque(maxlen=LATENCY_WINDOW)


@dataclass
class LatencyStats:
    """Frame arrival -> pose update, per decision from a frame (ns), over the last
    ``LATENCY_WINDOW`` decisions."""

    total_ns: deque[int] = field(default_factory=_window)
    pointing_ns: deque[int] = field(default_factory=_window)
    perception_ns: deque[int] = field(default_factory=_window)
    order_ns: deque[int] = field(default_factory=_window)
    slam_ns: deque[int] = field(default_factory=_window)

    def add(self, arrival: int, perceive_start: int, perceived: int, decided: int,
            written: int) -> None:
        self.total_ns.append(written - arrival)
        self.pointing_ns.append(perceive_start - arrival)
        self.perception_ns.append(perceived - perceive_start)
        self.order_ns.append(decided - perceived)
        self.slam_ns.append(written - decided)

    def summary(self) -> dict[str, Any]:
        """Per part: n, p50_ms, p99_ms, max_ms."""
        out: dict[str, Any] = {}
        for name in ("total", "pointing", "perception", "order", "slam"):
            values = getattr(self, f"{name}_ns")
            if not values:
                out[name] = {"n": 0}
                continue
            a = np.asarray(list(values), dtype=float) / 1e6
            out[name] = {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
                         "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}
        return out


# ---------------------------------------------------------------------------------- pipeline
class _Writer:
    """The SLAM writer's recorder: through the session's ``publish`` (counted), without the
    topics the pipeline writes itself."""

    def __init__(self, publish: Callable[..., bool]) -> None:
        self.publish = publish

    def write(self, topic: str, message: Any, *, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        if topic not in WRITER_SKIPS:
            self.publish(topic, message, log_time_ns=log_time_ns,
                         publish_time_ns=publish_time_ns)


@dataclass
class _Pending:
    frame: Frame
    give_up_ns: int


class LivePipeline:
    """Decoded messages (from any thread, :meth:`offer`) -> perception -> SLAM -> ``publish``,
    in its own thread (module docstring)."""

    def __init__(self, plan: RunPlan, publish: Callable[..., bool], clock: Clock, *,
                 has_head: bool, has_odometry: bool, labelled: bool,
                 initial_pose: tuple[float, float, float]) -> None:
        from hil.slam_mcap import SlamRunWriter
        from slam import OdometryIncrementModel, RangeBearingModel, SectorFov
        from slam.runner import LandmarkManagement, SlamRunner

        self.plan = plan
        self.publish = publish
        self.clock = clock
        self.timing = plan.timing
        self.has_head = has_head
        self.has_odometry = has_odometry
        rate = float(plan.perception.ptz.get("poll_rate_hz", 10.0)) or 10.0
        self.counters: Counter[str] = Counter()  # perception's, as the replay's
        self.times_s: dict[str, float] = defaultdict(float)
        self.fp = FramePerception(plan.perception, poll_period_ns=round(NS / rate),
                                  has_head=has_head, labelled=labelled,
                                  counters=self.counters, add_time=self._add,
                                  keep_pointing=False)
        if has_head:
            self.fp.history = PositionHistory()
        after = plan.timing.pointing_after_s
        self._after_ns = None if after is None else round(after * NS)
        self.stream = self._new_stream_counts()
        #: pipeline counts: steps applied, late (left out), decisions, dead-reckoned poses,
        #: sets released without the odometry past them (encoders gone), SLAM errors
        self.counts: Counter[str] = Counter()
        self.latency = LatencyStats()
        s = plan.slam
        fov = None if s.max_range_m is None else SectorFov(
            s.max_range_m, math.radians(min(s.fov_deg, 360.0)) / 2.0)
        self.writer = SlamRunWriter(_Writer(publish), s.da)  # type: ignore[arg-type]
        self.runner = SlamRunner(
            OdometryIncrementModel(), RangeBearingModel(), s.da,
            initial_pose=np.asarray(initial_pose, dtype=float),
            initial_pose_cov=np.zeros((3, 3)), fov=fov,
            management=LandmarkManagement() if s.manage else None,
            keep_decisions=False, on_decision=self._on_decision)
        self._queue: queue.SimpleQueue[tuple[str, Any, int] | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._calibration: Any = None
        self._pending: deque[_Pending] = deque()
        self._heap: list[tuple[int, int, int, Any, tuple[int, int, int] | None]] = []
        self._seq = 0
        self._last_applied: int | None = None
        start = clock.now_ns()
        self._odo_stamp = -1  # newest odometry stamp received
        self._odo_arrival = start
        self._cam_stamp = -1
        self._cam_arrival = start
        self._last_pose_ns: int | None = None
        self._last_motion_ns: int | None = None  # the last motion step applied
        self._deciding: tuple[int, int, int] | None = None  # the set being decided: timings
        self.error: str | None = None

    @staticmethod
    def _new_stream_counts() -> Any:
        from hil.stream import StreamCounts

        return StreamCounts()

    def _add(self, stage: str, t0: tuple[float, float]) -> None:
        self.times_s[stage] += time.perf_counter() - t0[0]

    # ------------------------------------------------------------------ input
    def offer(self, topic: str, message: Any, log_time_ns: int) -> None:
        """A decoded message the session wrote (any thread)."""
        if topic in INPUT_TOPICS:
            self._queue.put((topic, message, log_time_ns))

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="hil-run-pipeline", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 10.0) -> None:
        """Everything offered so far is processed, the frames still waiting are perceived with
        what there is, every step is applied; then the thread ends."""
        if self._thread is None:
            return
        self._queue.put(None)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            LOG.warning("the live pipeline did not finish within %.0f s", timeout_s)
        self._thread = None

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        final = False
        while not final:
            wait = 0.02
            if self._pending:
                wait = max(0.0, min(wait, (self._pending[0].give_up_ns - self.clock.now_ns())
                                    / NS))
            try:
                item = self._queue.get(timeout=wait)
            except queue.Empty:
                item = ()  # type: ignore[assignment]
            try:
                while True:  # everything that is there now, then the work it allows
                    if item is None:
                        final = True
                        break
                    if item:
                        self._handle(*item)
                    try:
                        item = self._queue.get_nowait()
                    except queue.Empty:
                        break
                self._frames_ready(final)
                self._release(final)
            except Exception as exc:  # never a crash in the loop: counted, logged once
                self.counts["pipeline_errors"] += 1
                if self.error is None:
                    self.error = f"{type(exc).__name__}: {exc}"
                    LOG.exception("live pipeline")

    def _handle(self, topic: str, msg: Any, log_time_ns: int) -> None:
        from hil.stream import odometry_step

        if topic == PTZ_TOPIC:
            if isinstance(msg, PtzState) and self.fp.history is not None:
                self.fp.history.add(PtzSample(msg.stamp_ns, msg.pan_rad, msg.tilt_rad, msg.zoom))
        elif topic == IMAGE_TOPIC:
            frame = Frame(log_time_ns, data=bytes(msg.data), format=msg.format or "jpeg",
                          frame_id=msg.frame_id or "camera")
            self._cam_stamp = max(self._cam_stamp, log_time_ns)
            self._cam_arrival = self.clock.now_ns()
            self.counts["frames"] += 1
            transit_ms = (self.clock.now_ns() - log_time_ns) // 1_000_000
            self.counts["frame_transit_max_ms"] = max(self.counts["frame_transit_max_ms"],
                                                      transit_ms)
            self._pending.append(_Pending(frame, log_time_ns + round(
                self.timing.pointing_wait_s * NS)))
        elif topic == CALIBRATION_TOPIC:
            self._calibration = msg
            if self.fp.calibration is not None and self.fp.calibration != msg:
                self.fp.set_calibration(msg)
        elif topic == ODOMETRY_TOPIC:
            self._odo_arrival = self.clock.now_ns()
            step = odometry_step(msg, log_time_ns, self.stream)
            if step is not None:
                self._odo_stamp = max(self._odo_stamp, step.stamp_ns)
                self._push(step, None)
        elif topic == truth.DETECTIONS_TOPIC:
            self.fp.add_drawn(log_time_ns, msg)

    def set_truth_landmarks(self, posts_message: Any) -> None:
        self.fp.truth_landmarks.update(truth.parse_landmarks(posts_message))

    def _push(self, step: Any, timing: tuple[int, int, int] | None) -> None:
        if self._last_applied is not None and step.stamp_ns < self._last_applied:
            self.counts["late_steps"] += 1
            if timing is not None:
                self.counts["late_sets"] += 1  # (of the late steps) observation sets
                LOG.debug("set at %d late by %.1f ms", step.stamp_ns,
                          (self._last_applied - step.stamp_ns) / 1e6)
            return
        kind = 0 if timing is None else 1
        heapq.heappush(self._heap, (step.stamp_ns, kind, self._seq, step, timing))
        self._seq += 1

    def _frames_ready(self, final: bool) -> None:
        from hil.stream import observation_set

        now = self.clock.now_ns()
        while self._pending:
            p = self._pending[0]
            covered = self.fp.covered(p.frame.host_ns, self._after_ns)
            if not (final or covered or now >= p.give_up_ns):
                return
            self._pending.popleft()
            if not covered:  # perceived with what there is (the head's samples late or gone)
                self.counts["frames_not_covered"] += 1
            t0 = self.clock.now_ns()
            msg: LandmarkObservations | None = self.fp.perceive(p.frame, self._calibration)
            t1 = self.clock.now_ns()
            if msg is None:
                continue
            self.publish(LANDMARKS_TOPIC, msg, log_time_ns=p.frame.host_ns)
            obs = observation_set(msg, p.frame.host_ns, self.stream)
            if obs is not None:
                self._push(obs, (p.frame.host_ns, t0, t1))
                self._release(final)  # its decision now, before the next frame's perception
            now = self.clock.now_ns()

    def _watermark(self, final: bool) -> int:
        if final:  # the end: every step, but none past a frame still to be perceived
            return self._pending[0].frame.host_ns - 1 if self._pending else 2 ** 62
        now = self.clock.now_ns()
        t = self.timing
        odo = 2 ** 62
        if self.has_odometry:
            odo = self._odo_stamp
            if now - self._odo_arrival > round(t.odometry_wait_s * NS):
                odo = max(odo, now - round(t.odometry_wait_s * NS))
        if self._pending:
            cam = self._pending[0].frame.host_ns - 1
        else:  # the next frame brings the camera past a step; a camera silent for
            cam = self._cam_stamp  # frame_transit_s (gone, or no frame in flight) does not
            if now - self._cam_arrival > round(t.frame_transit_s * NS):
                cam = max(cam, now - round(t.frame_transit_s * NS))
        return min(odo, cam)

    def _release(self, final: bool) -> None:
        from slam.errors import SlamError

        mark = self._watermark(final)
        while self._heap and self._heap[0][0] <= mark:
            stamp_ns, kind, _, step, timing = heapq.heappop(self._heap)
            if kind == 1 and self._in_odometry_gap(stamp_ns):
                self._last_applied = stamp_ns
                continue
            if kind == 0:
                self._last_motion_ns = stamp_ns
            self._deciding = timing
            self._decide_t = self.clock.now_ns()
            t0 = stamp()
            try:
                self.runner.step(step)
            except (SlamError, ValueError) as exc:
                self.counts["slam_errors"] += 1
                self.stream.dropped[f"slam: {type(exc).__name__}"] += 1
                LOG.debug("step at %d left out: %s", stamp_ns, exc)
            self._add("slam", t0)
            self._last_applied = stamp_ns
            self.counts["steps"] += 1
            if kind == 0:
                self._dead_reckoning(stamp_ns)

    def _in_odometry_gap(self, stamp_ns: int) -> bool:
        """True (counted) when the robot's pose at ``stamp_ns`` is not known: the odometry
        step that covers it spans more than ``odometry_gap_s`` (an outage the driver bridged
        afterwards, a thread that waited for the CPU), or none came after it and the last one
        is older than that (the encoders gone). Its observations would be applied from a pose
        that is wrong by the motion in the gap and corrupt the map: left out instead."""
        last = self._last_motion_ns
        if not self.has_odometry or last is None:
            return False
        gap_ns = round(self.timing.odometry_gap_s * NS)
        nxt = min((e[0] for e in self._heap if e[1] == 0), default=None)
        if nxt is None:
            if stamp_ns - last > gap_ns:
                self.counts["sets_without_odometry"] += 1
                return True
            return False
        if nxt - last > gap_ns:
            self.counts["sets_in_odometry_gap"] += 1
            return True
        return False

    # ------------------------------------------------------------------ output
    def _on_decision(self, d: Any, ekf: Any) -> None:
        slots = self.runner.book.confirmed_slots()
        covs = np.array([ekf.landmark_cov(int(j)) for j in slots]).reshape(-1, 2, 2)
        at = {i: k for k, (_, i) in enumerate(d.obs_refs)}
        self.writer.write_scan(
            d.stamp_ns, est_pose=d.pose, pose_cov=d.pose_cov,
            landmarks_xy=ekf.landmarks[slots], landmark_covs=covs, true_pose=None,
            z=d.scan.z, noise_cov=d.scan.noise_cov, true_ids=d.scan.true_ids,
            pairs=[(at[i], lid) for i, lid in d.pairs], new=[at[i] for i in d.new],
            discarded=[at[i] for i in d.discarded], joint_nis=d.joint_nis,
            fallbacks=d.fallbacks)
        w = self.writer
        if len(w.path_xy) > MAX_PATH_POINTS:  # thinned together with its headings, if kept
            theta = getattr(w, "path_theta", None)
            if theta is not None and len(theta) == len(w.path_xy):
                theta[:] = theta[::2]
            w.path_xy[:] = w.path_xy[::2]
        written = self.clock.now_ns()
        self.counts["decisions"] += 1
        self.counts["landmarks"] = int(slots.size)
        self._last_pose_ns = d.stamp_ns
        timing = self._deciding
        if timing is not None:
            arrival, t0, t1 = timing
            self.latency.add(arrival, t0, t1, self._decide_t, written)

    def _dead_reckoning(self, stamp_ns: int) -> None:
        """The predicted pose, when no decision wrote one for ``pose_period_s``."""
        period = round(self.timing.pose_period_s * NS)
        if self._last_pose_ns is not None and stamp_ns - self._last_pose_ns < period:
            return
        if self._last_pose_ns is None:
            self._last_pose_ns = stamp_ns
            return
        ekf = self.runner.ekf
        x, y, th = (float(v) for v in ekf.pose)
        self.publish("/slam/pose", truth.pose_message(stamp_ns, x, y, th),
                     log_time_ns=stamp_ns)
        self.publish("/slam/pose_covariance", PoseCovariance(
            stamp_ns=stamp_ns, frame_id=truth.MAP_FRAME,
            covariance=tuple(float(v) for v in np.asarray(ekf.pose_cov).ravel())),
            log_time_ns=stamp_ns)
        tf = FrameTransform(timestamp=truth.stamp(stamp_ns), parent_frame_id=truth.MAP_FRAME,
                            child_frame_id="base_link", translation=Vector3(x=x, y=y, z=0.0),
                            rotation=truth.yaw_quaternion(th))
        self.publish("/tf", FrameTransforms(transforms=[tf]), log_time_ns=stamp_ns)
        self.counts["dead_reckoned_poses"] += 1
        self._last_pose_ns = stamp_ns

    # ------------------------------------------------------------------ reporting
    def report(self) -> dict[str, Any]:
        """For /diagnostics (any thread: the counters are copied first)."""
        counts, per = dict(self.counts), dict(self.counters)
        return {
            "pipeline": dict(sorted(counts.items())),
            "perception": dict(sorted(per.items())),
            "stream": self.stream.as_dict(),
            "frames_waiting": len(self._pending),
            "steps_waiting": len(self._heap),
            "latency": self.latency.summary(),
            **({"error": self.error} if self.error else {}),
        }


# ---------------------------------------------------------------------------------- devices
@dataclass
class _Watched:
    activity: int = -1
    changed_ns: int = 0
    link_failures: int = 0
    present: bool = True
    lost: int = 0
    back: int = 0
    lost_s: float = 0.0
    lost_since_ns: int | None = None


class DeviceWatch:
    """Counts devices that disappear during the run: a transport that failed (the driver's
    link counter: an unplugged pty, a closed CAN bus) or no activity for ``lost_after_s``."""

    def __init__(self, devices: Mapping[str, Device], clock: Clock, lost_after_s: float) -> None:
        self.devices = devices
        self.clock = clock
        self.lost_after_ns = round(lost_after_s * NS)
        now = clock.now_ns()
        self.state = {key: _Watched(changed_ns=now) for key in devices}

    def update(self) -> None:
        now = self.clock.now_ns()
        for key, drv in self.devices.items():
            w = self.state[key]
            activity = drv.health().activity()
            link = getattr(drv, "link", None)
            failures = int(getattr(link, "failures", 0))
            link_up = bool(getattr(drv, "link_up", True))
            if activity != w.activity:
                w.activity, w.changed_ns = activity, now
            gone = (failures > w.link_failures or not link_up
                    or now - w.changed_ns > self.lost_after_ns)
            w.link_failures = failures
            if gone and w.present:
                w.present, w.lost, w.lost_since_ns = False, w.lost + 1, now
                LOG.warning("%s lost (no activity for %.1f s, link %s); the run goes on",
                            key, (now - w.changed_ns) / NS, "up" if link_up else "down")
            elif not gone and not w.present and now - w.changed_ns < self.lost_after_ns:
                w.present, w.back = True, w.back + 1
                if w.lost_since_ns is not None:
                    w.lost_s += (now - w.lost_since_ns) / NS
                w.lost_since_ns = None
                LOG.warning("%s back", key)

    def report(self) -> dict[str, Any]:
        now = self.clock.now_ns()
        out = {}
        for key, w in self.state.items():
            lost_s = w.lost_s + ((now - w.lost_since_ns) / NS if w.lost_since_ns else 0.0)
            out[key] = {"present": w.present, "lost": w.lost, "back": w.back,
                        "lost_s": round(lost_s, 3)}
        return out

    def lost_count(self) -> int:
        return sum(w.lost for w in self.state.values())


# ---------------------------------------------------------------------------------- session
class LiveSession(RecordSession):
    """``hil record``'s session with the head's sweep, the live pipeline and the device watch
    (module docstring). Context manager."""

    diagnostics_name = "hil.run"

    def __init__(self, plan: RunPlan, out_path: str | Path, *,
                 clock: Clock | None = None) -> None:
        self.run_plan = plan
        factory = self._field_rig if plan.world is not None else None
        super().__init__(plan.record, out_path, clock=clock or SystemClock(),
                         metadata=plan.metadata(), rig_factory=factory)
        self.pipeline: LivePipeline | None = None
        self.sweep: HeadSweep | None = None
        self.watch: DeviceWatch | None = None
        self.sweep_errors = 0
        self._next_watch = 0.0
        self._truth_scene: Any = None

    def _field_rig(self, start_ns: int) -> SimRig:
        """The field world's robot and devices, run on the wall clock (hil simulate
        --realtime)."""
        from hil.pipeline.field import TruthPose
        from hil_mocks.render import Renderer
        from hil_mocks.sim.route import RouteMotion
        from hil_mocks.sim.simulation import Simulation
        from hil_mocks.timebase import RealTimebase

        w = self.run_plan.world
        assert w is not None
        motion = RouteMotion(w.robot, w.route, start=w.start, loop=w.loop)
        sim = Simulation(w.sim_world(), motion, start_ns=start_ns)
        cam = w.camera
        renderer = Renderer(w.render_world(), cam.render_camera(), cam.mount,
                            cam.image_effects(), seed=self.run_plan.seed)
        rig = SimRig({}, start_ns=start_ns, encoder_backend=None, simulation=sim,
                     timebase=RealTimebase(), renderer=renderer)
        rig.landmark_ids = tuple(p.landmark_id for p in w.posts)
        sim.add(TruthPose(self.publish, truth.TRUTH_POSE_PERIOD_TICKS))
        self._truth_scene = truth.landmarks_messages(start_ns, w.posts)
        return rig

    def _start_rig(self) -> None:
        """The simulation's time starts now, on the session's clock: its truth is stamped on
        the clock the devices' data is (the rig was made before the drivers opened)."""
        assert self.rig is not None
        sim = self.rig.sim
        if self.run_plan.world is not None and sim.t_ns == sim.start_ns:
            sim.start_ns = sim.t_ns = self.clock.now_ns()
        super()._start_rig()

    def _initial_pose(self) -> tuple[float, float, float]:
        s = self.run_plan.slam
        if s.initial_pose is not None:
            return s.initial_pose
        w = self.run_plan.world
        if w is not None:
            return (w.start.x_m, w.start.y_m, w.start.theta_rad)
        return (0.0, 0.0, 0.0)

    def _open(self) -> None:
        plan = self.run_plan
        devices = plan.record.devices
        # the pipeline first: the devices publish into it as soon as they start
        self.pipeline = LivePipeline(
            plan, self.publish, self.clock, has_head="ptz" in devices,
            has_odometry="encoders" in devices, labelled=plan.world is not None,
            initial_pose=self._initial_pose())
        self.pipeline.start()
        super()._open()
        if self._truth_scene is not None:
            scene, cloud = self._truth_scene
            t = self.clock.now_ns()
            self.publish(truth.LANDMARKS_TOPIC, scene, log_time_ns=t)
            self.publish(truth.LANDMARK_POINTS_TOPIC, cloud, log_time_ns=t)
            self.pipeline.set_truth_landmarks(scene)
        ptz = self.devices.get("ptz")
        if plan.sweep is not None and isinstance(ptz, PtzDriver):
            self.sweep = HeadSweep(ptz, plan.sweep, on_command=self._log_command)
        self.watch = DeviceWatch(self.devices, self.clock, plan.timing.lost_after_s)

    def __enter__(self) -> LiveSession:
        self.open()
        return self

    def publish(self, topic: str, message: Any, *, log_time_ns: int,
                publish_time_ns: int | None = None) -> bool:
        ok = super().publish(topic, message, log_time_ns=log_time_ns,
                             publish_time_ns=publish_time_ns)
        pipeline = self.pipeline
        if ok and pipeline is not None:
            pipeline.offer(topic, message, log_time_ns)
        return ok

    def _log_command(self, now_ns: int, name: str, kwargs: dict[str, Any]) -> None:
        msg = Log(level=Log.Level.INFO, message=command_record(name, kwargs),
                  name=COMMAND_LOG_NAME)
        msg.timestamp.FromNanoseconds(now_ns)
        self.publish(COMMAND_TOPIC, msg, log_time_ns=now_ns)

    def tick(self) -> None:
        """The loop's work (every ~10 ms): the sweep's next move; the device watch every
        ``WATCH_PERIOD_S``."""
        if self.sweep is not None:
            try:
                self.sweep.tick(self.clock.now_ns())
            except Exception as exc:  # the driver stopping under it: counted, the run goes on
                self.sweep_errors += 1
                LOG.debug("head sweep: %s", exc)
        now = time.monotonic()
        if self.watch is not None and now >= self._next_watch:
            self._next_watch = now + WATCH_PERIOD_S
            self.watch.update()

    def health(self, snapshots: Any = None) -> dict[str, Any]:
        out = super().health(snapshots)
        if self.pipeline is not None:
            out["pipeline"] = self.pipeline.report()
        if self.watch is not None:
            out["devices_lost"] = self.watch.report()
        if self.sweep is not None:
            out["head_sweep"] = {"moves": self.sweep.moves, "completed": self.sweep.completed,
                                 "failures": self.sweep.failures, "errors": self.sweep_errors}
        return out

    def close(self) -> None:
        if self._closed:
            return
        # no new data, the drivers read what is in flight; then the pipeline finishes
        # (every frame perceived, every step applied) before the final diagnostics
        if self.rig is not None:
            self.rig.runner.stop()
            camera = self.devices.get("camera")
            if camera is not None:  # the simulated camera renders on its own: no frames of a
                camera.stop()       # world that stopped (the other devices drain)
            self._drain()
        for drv in self.devices.values():
            drv.stop()
        if self.pipeline is not None:
            self.pipeline.close()
        super().close()
