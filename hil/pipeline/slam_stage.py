"""The SLAM stage: decoded messages -> :class:`slam.runner.SlamRunner` steps -> the SLAM MCAP.

The glue that ``hil replay`` (a log, through :class:`hil.pipeline.stages.FieldReplay` or
straight from its decoded topics) and ``hil run`` (live) share::

    stage = SlamStage(recorder, SlamOptions(da="lsda"), truth=trajectory_or_None)
    for d in decoded_messages:          # hil.pipeline.stages.Decoded, in log-time order
        stage.feed(d)
    run_log = stage.finish()            # slam.runner.RunLog; stage.counts, stage.times_s

``feed`` turns ``/odometry/wheels`` and ``/perception/landmarks`` into motion steps and
observation sets (:func:`hil.stream.odometry_step`, :func:`hil.stream.observation_set`: the
same checks and counts as ``hil replay`` of a decoded log) and releases them in stamp order
through the same reorder buffer as :func:`hil.stream.read_steps` (a step older than the last
one released by more than the window is dropped and counted). The topics of
:attr:`SlamOptions.copy_topics` (camera frames and calibration, ``/diagnostics``, the true
landmarks) go to the output unchanged, released in the same order. Each decision writes, through
:class:`hil.slam_mcap.SlamRunWriter`: ``/slam/pose``, ``/slam/pose_covariance``, ``/tf``,
``/perception/landmarks`` (the observations used), ``/slam/associations``, ``/groundtruth/pose``
(the true pose at the decision, when a truth is given), and at most every
:attr:`SlamOptions.map_period_ns` of stamps ``/slam/map`` (ellipses and path,
``foxglove.SceneUpdate``), ``/slam/landmark_points`` (``foxglove.PointCloud``) and
``/slam/path`` (``foxglove.PosesInFrame``); the final map always. A landmark set that came with
its detections' outlines (``Decoded.pixels``) also writes ``/slam/detections``
(``foxglove.ImageAnnotations`` at the frame's timestamp: each outline coloured by its decision).

Deterministic: the output depends only on the messages fed (no measured time goes in); the
measured times are in :attr:`SlamStage.times_s` (wall) and :attr:`SlamStage.cpu_s` (this
thread's CPU): ``association`` (the associator, as the runner measures it), ``ekf`` (the rest
of the runner's steps: prediction, update, landmark management), ``convert`` (messages to
steps) and ``write`` (the output messages).
"""

from __future__ import annotations

import bisect
import heapq
import math
import time
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.pipeline.stages import Decoded, Encoded
from hil.slam_mcap import SlamRunWriter
from hil.stream import (
    DEFAULT_REORDER_WINDOW_NS,
    LANDMARKS_TOPIC,
    ODOMETRY_TOPIC,
    StreamCounts,
    observation_set,
    odometry_step,
)
from logs import Recorder
from slam import OdometryIncrementModel, RangeBearingModel, SectorFov
from slam.association.prediction import CHI2_2_GATE
from slam.errors import SlamError
from slam.evaluation.trajectory import DEFAULT_MAX_DIFF_NS, Trajectory
from slam.linalg import blocks2
from slam.policy import DEFAULT_JACOBIANS
from slam.runner import (
    Decision,
    LandmarkManagement,
    MotionStep,
    ObservationSet,
    RunLog,
    SlamRunner,
    Step,
    Window,
    WindowSettingsError,
)

#: the window rules ``--window`` accepts: name -> type of its value
WINDOW_RULES: dict[str, type] = {"points": int, "observations": int, "seconds": float}


def parse_window(spec: str, compensation: str = "clone") -> Window:
    """``"points=4"``, ``"observations=6"`` or ``"seconds=2.5"`` (rules joined by ``,`` are
    all used: the window is decided as soon as one holds) -> :class:`slam.runner.Window` with
    ``compensation`` (``clone`` or ``odometry``). :class:`WindowSettingsError` (one line)
    for anything else."""
    kw: dict[str, Any] = {}
    for part in [p.strip() for p in spec.split(",")]:
        name, eq, value = part.partition("=")
        name = name.strip()
        if not eq or name not in WINDOW_RULES:
            raise WindowSettingsError(
                f"window {spec!r}: each rule is NAME=VALUE with NAME one of "
                f"{', '.join(WINDOW_RULES)}")
        if name in kw:
            raise WindowSettingsError(f"window {spec!r}: {name} given twice")
        try:
            kw[name] = WINDOW_RULES[name](value.strip())
        except ValueError:
            kind = "an integer" if WINDOW_RULES[name] is int else "a number"
            raise WindowSettingsError(
                f"window {spec!r}: {name} needs {kind}, got {value.strip()!r}") from None
    if compensation not in ("clone", "odometry"):
        raise WindowSettingsError(
            f"window compensation must be 'clone' or 'odometry', got {compensation!r}")
    try:
        return Window(compensation=compensation, **kw)  # type: ignore[arg-type]
    except WindowSettingsError as exc:
        raise WindowSettingsError(f"window {spec!r}: {exc}") from None


def window_spec(window: Window | None) -> str:
    """The ``--window`` text of ``window`` (its compensation after ``/``), ``"off"`` for None."""
    if window is None:
        return "off"
    rules = [f"{k}={getattr(window, k)}" for k in WINDOW_RULES if getattr(window, k) is not None]
    if window.sweep:
        rules.append("sweep")
    return f"{','.join(rules) or 'per-set'}/{window.compensation}"

#: topics copied from the input to the output as they are
COPY_TOPICS = ("/camera/image", "/camera/calibration", "/diagnostics",
               "/groundtruth/landmarks", "/groundtruth/landmark_points")
#: the map, its points and the path at most this often (stamp time): 5 Hz
DEFAULT_MAP_PERIOD_NS = 200_000_000


@dataclass(frozen=True)
class SlamOptions:
    """What the SLAM stage runs and writes (``hil replay``'s options)."""

    da: str = "lsda"
    max_range_m: float | None = None  # None: no field of view (every landmark predicted)
    fov_deg: float = 360.0  # centred ahead; used with max_range_m
    management: bool = False  # slam.runner.LandmarkManagement defaults
    reorder_window_ns: int = DEFAULT_REORDER_WINDOW_NS
    map_period_ns: int = DEFAULT_MAP_PERIOD_NS  # 0: the map at every decision
    path_min_step_m: float = 0.05  # the path drawn: a pose every 5 cm (0: every decision)
    copy_topics: tuple[str, ...] = COPY_TOPICS
    draw_detections: bool = True  # /slam/detections when the landmarks come with pixels
    jacobians: str = DEFAULT_JACOBIANS  # the filter's Jacobian policy (slam.policy)
    #: association over windows of poses (slam.runner.Window; None: per scan)
    window: Window | None = None
    #: keyword arguments of the associator (slam.association.make_associator), or None
    associator_options: Mapping[str, Any] | None = None

    def fov(self) -> SectorFov | None:
        if self.max_range_m is None:
            return None
        return SectorFov(self.max_range_m, math.radians(min(self.fov_deg, 360.0)) / 2.0)


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.thread_time()


class SlamStage:
    """Decoded messages in, the SLAM MCAP out (module docstring).

    ``truth``: the true trajectory (scoring, the initial pose and ``/groundtruth/pose`` at each
    decision), or None. ``initial_pose``: the filter's start (default: the true pose nearest
    the first step's stamp, else the origin). ``pace(stamp_ns)``: called before each step (a
    real-time pacer); ``progress()``: after each decision."""

    def __init__(self, recorder: Recorder, options: SlamOptions | None = None, *,
                 truth: Trajectory | None = None, initial_pose: Sequence[float] | None = None,
                 pace: Callable[[int], None] | None = None,
                 progress: Callable[[], None] | None = None,
                 counts: StreamCounts | None = None) -> None:
        self.options = options if options is not None else SlamOptions()
        self.recorder = recorder
        self.truth = truth
        self.counts = counts if counts is not None else StreamCounts()
        #: the first and last stamps of the steps released (the stream's span)
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.writer = SlamRunWriter(recorder, self.options.da, points=True,
                                    map_period_ns=self.options.map_period_ns,
                                    path_min_step_m=self.options.path_min_step_m,
                                    nis_gate=None if self.options.da == "known" else CHI2_2_GATE,
                                    jacobians=self.options.jacobians)
        self.fov = self.options.fov()
        self.management = LandmarkManagement() if self.options.management else None
        self._initial = None if initial_pose is None else np.asarray(initial_pose, dtype=float)
        self.initial_pose: np.ndarray | None = None
        self.initial_from = ""
        self._pace, self._progress = pace, progress
        self.runner: SlamRunner | None = None
        self.times_s: dict[str, float] = defaultdict(float)
        self.cpu_s: dict[str, float] = defaultdict(float)
        #: messages copied, per topic; detections drawn / not drawn (outlines that do not
        #: match the observations kept)
        self.copied: dict[str, int] = defaultdict(int)
        self.detections_drawn = 0
        self.detections_not_drawn = 0
        self._heap: list[tuple[int, int, int, Any]] = []
        self._seq = 0
        self._last_out: int | None = None
        self._last_decision: Decision | None = None
        self._end_ns = 0  # the latest log time written
        self._finished: RunLog | None = None
        self._truth_ns: list[int] | None = None  # the truth's stamps, for _true_pose_at
        #: the observation sets given to the runner and not yet decided (windows), by index
        self._sets: dict[int, ObservationSet] = {}
        self._n_sets = 0
        #: per windowed decision (``Decision.windowed``, by index): the true id of each of its
        #: observations, in the order of ``Decision.obs_refs`` (``pairs``/``new`` index them),
        #: None without ids
        self.window_true_ids: dict[int, tuple[int, ...] | None] = {}

    # ------------------------------------------------------------------ input
    def feed(self, d: Decoded) -> None:
        """One decoded message (any topic: those the stage does not use are ignored)."""
        topic = d.topic
        if topic in self.options.copy_topics:
            if isinstance(d.message, bytes | bytearray):
                self.counts.dropped[f"{topic}: does not decode"] += 1
                return
            item = (d.topic, d.message, d.log_time_ns, d.publish_time_ns)
            if self._last_out is not None and d.log_time_ns < self._last_out:
                self._write_copy(item)  # behind what was released: written at once
            else:
                self._push(d.log_time_ns, -1, item)
            return
        if topic not in (ODOMETRY_TOPIC, LANDMARKS_TOPIC):
            return
        if isinstance(d.message, bytes | bytearray):
            self.counts.dropped[f"{topic}: does not decode"] += 1
            return
        t0 = _clock()
        try:
            s: Step | None = (
                odometry_step(d.message, d.log_time_ns, self.counts) if topic == ODOMETRY_TOPIC
                else observation_set(d.message, d.log_time_ns, self.counts)
            )
        except (SlamError, ValueError, AttributeError, TypeError) as exc:
            # a value the step's own checks refuse, or a message of another type (another
            # tool's log with the same topic name): counted, never a crash of the loop
            self.counts.dropped[f"{topic}: {type(exc).__name__}"] += 1
            s = None
        self._add("convert", t0)
        if s is None:
            return
        if self._last_out is not None and s.stamp_ns < self._last_out:
            self.counts.dropped[f"{topic}: later than the reorder window"] += 1
            return
        pixels = None
        if (isinstance(s, ObservationSet) and d.pixels is not None
                and self.options.draw_detections):
            # the outlines match the observations only when none was left out
            if len(d.pixels) == len(d.message.observations) == s.z.shape[0]:
                pixels = d.pixels
            else:
                self.detections_not_drawn += 1
        self._push(s.stamp_ns, 0 if isinstance(s, MotionStep) else 1, (s, pixels))
        self._release(s.stamp_ns - self.options.reorder_window_ns)

    def _push(self, key_ns: int, kind: int, payload: Any) -> None:
        heapq.heappush(self._heap, (key_ns, kind, self._seq, payload))
        self._seq += 1

    def _release(self, watermark_ns: int | None) -> None:
        heap = self._heap
        while heap and (watermark_ns is None or heap[0][0] <= watermark_ns):
            key, kind, _, payload = heapq.heappop(heap)
            if kind < 0:
                self._write_copy(payload)
                continue
            self._last_out = key
            self._apply(*payload)

    def _write_copy(self, item: tuple[str, Any, int, int | None]) -> None:
        t0 = _clock()
        topic, msg, log_ns, pub_ns = item
        if isinstance(msg, Encoded):  # the recorded bytes, through unchanged
            self.recorder.write_encoded(topic, msg.schema_name, msg.schema_data, msg.data,
                                        log_time_ns=log_ns, publish_time_ns=pub_ns)
        else:
            self.recorder.write(topic, msg, log_time_ns=log_ns, publish_time_ns=pub_ns)
        self._end_ns = max(self._end_ns, log_ns)
        self.copied[topic] += 1
        self._add("write", t0)

    # ------------------------------------------------------------------ SLAM
    def _start(self, first: Step) -> SlamRunner:
        initial = self._initial
        self.initial_from = "given" if initial is not None else "origin"
        if initial is None:
            initial = np.zeros(3)
            if self.truth is not None and len(self.truth.stamps_ns):
                tr = self.truth
                i = int(np.argmin(np.abs(tr.stamps_ns - first.stamp_ns)))
                initial = tr.poses[i].copy()
                gap_s = (tr.stamps_ns[i] - first.stamp_ns) / 1e9
                self.initial_from = (f"true pose at {tr.stamps_ns[i]} ns ({gap_s:+.3f} s from "
                                     "the first step)")
        self.initial_pose = initial
        return SlamRunner(
            OdometryIncrementModel(), RangeBearingModel(), self.options.da,
            initial_pose=initial, initial_pose_cov=np.zeros((3, 3)), fov=self.fov,
            management=self.management,
            filter_options={"jacobians": self.options.jacobians}, window=self.options.window,
            associator_options=(None if self.options.associator_options is None
                                else dict(self.options.associator_options)))

    def _true_pose_at(self, stamp_ns: int) -> np.ndarray | None:
        """The true pose nearest ``stamp_ns`` within the scoring's tolerance (the pick of
        :func:`associate_by_time`, for one stamp, by bisection), or None."""
        tr = self.truth
        if tr is None:
            return None
        ref = self._truth_ns
        if ref is None or len(ref) != len(tr.stamps_ns):
            ref = self._truth_ns = [int(v) for v in tr.stamps_ns]
        if not ref:
            return None
        last = len(ref) - 1
        right = min(bisect.bisect_left(ref, stamp_ns), last)  # searchsorted, clipped
        left = max(right - 1, 0)
        pick = left if abs(ref[left] - stamp_ns) <= abs(ref[right] - stamp_ns) else right
        return tr.poses[pick] if abs(ref[pick] - stamp_ns) <= DEFAULT_MAX_DIFF_NS else None

    def _apply(self, s: Step, pixels: tuple[np.ndarray, ...] | None) -> None:
        if self._pace is not None:
            self._pace(s.stamp_ns)
        if self.runner is None:
            self.runner = self._start(s)
            self.first_ns = s.stamp_ns
        self.last_ns = s.stamp_ns
        if isinstance(s, ObservationSet) and self.options.window is not None:
            self._sets[self._n_sets] = s
            self._n_sets += 1
        t0 = _clock()
        d = self.runner.step(s)
        wall, cpu = _clock()
        step_wall, step_cpu = wall - t0[0], cpu - t0[1]
        assoc = d.time_s if d is not None else 0.0
        # the associator's CPU is not measured apart: its share of the step's wall time
        share = min(1.0, assoc / step_wall) if step_wall > 0 else 0.0
        self.times_s["association"] += assoc
        self.times_s["ekf"] += step_wall - assoc
        self.cpu_s["association"] += share * step_cpu
        self.cpu_s["ekf"] += (1.0 - share) * step_cpu
        if d is None:
            return
        t0 = _clock()
        self._write_decision(d, pixels)
        self._last_decision = d
        self._add("write", t0)
        if self._progress is not None:
            self._progress()

    def _write_decision(self, d: Decision, pixels: tuple[np.ndarray, ...] | None) -> None:
        runner = self.runner
        assert runner is not None
        ekf = runner.ekf

        def map_of() -> tuple[np.ndarray, np.ndarray, list[int]]:
            # the map now (asked for only when it is written: every map period, not every
            # decision): each landmark's estimate, 2 x 2 block and id
            slots = runner.book.confirmed_slots()
            return (ekf.landmarks[slots], blocks2(ekf.P, ekf.landmark_rows(slots)),
                    np.asarray(runner.book.ids[slots], dtype=np.int64).tolist())

        if d.windowed:
            z, noise, true_ids = self._window_observations(d)
            pairs, new, discarded = list(d.pairs), list(d.new), list(d.discarded)
        else:
            for i in d.sets:  # a window of one set (no motion since): decided as one scan
                self._sets.pop(i, None)
            # observations as written (moving ones left out): their index in the scan
            at = {i: k for k, (_, i) in enumerate(d.obs_refs)}
            z, noise, true_ids = d.scan.z, d.scan.noise_cov, d.scan.true_ids
            pairs = [(at[i], lid) for i, lid in d.pairs]
            new, discarded = [at[i] for i in d.new], [at[i] for i in d.discarded]
        self.writer.write_scan(
            d.stamp_ns, est_pose=d.pose, pose_cov=d.pose_cov, map_of=map_of,
            true_pose=self._true_pose_at(d.stamp_ns), z=z, noise_cov=noise,
            true_ids=true_ids, pairs=pairs, new=new, discarded=discarded,
            joint_nis=d.joint_nis, fallbacks=d.fallbacks,
        )
        self.writer.write_nis(d.stamp_ns, ekf.last_update if d.joint_dof else None,
                              [lid for _, lid in d.pairs])
        if pixels is not None and not d.windowed:
            self.writer.write_detections(d.stamp_ns, pixels, decision_outcomes(d, len(pixels)),
                                         _set_true_ids(d))
            self.detections_drawn += 1

    def _window_observations(
        self, d: Decision
    ) -> tuple[np.ndarray, np.ndarray, tuple[int, ...] | None]:
        """A window decision's observations (moving ones left out) as the runner names them,
        ``(set position, index in the set)``, each in its own set's frame: ``z`` (k, 2), their
        noise (k, 2, 2) and true ids (None unless every set has them), recorded in
        :attr:`window_true_ids`; the decision's sets are then forgotten."""
        sets = [self._sets.pop(i) for i in d.sets]
        z = np.array([sets[p].z[i] for p, i in d.obs_refs]).reshape(-1, 2)
        noise = np.array([_noise_of(sets[p], i) for p, i in d.obs_refs]).reshape(-1, 2, 2)
        ids: list[int] | None = []
        for p, i in d.obs_refs:
            t = sets[p].true_ids
            if t is None:
                ids = None
                break
            ids.append(int(t[i]))  # type: ignore[union-attr]
        true_ids = None if ids is None else tuple(ids)
        self.window_true_ids[d.index] = true_ids
        return z, noise, true_ids

    # ------------------------------------------------------------------ end
    def finish(self) -> RunLog:
        """Release what is buffered, finish the run, write the final map. Idempotent."""
        if self._finished is not None:
            return self._finished
        self._release(None)
        if self.runner is None:
            raise SlamError("no usable odometry or landmark message")
        t0 = _clock()
        log = self.runner.finish()
        self._add("ekf", t0)
        if self.options.window is not None:  # the windows decided at the end of the stream
            for d in log.decisions:
                if d.windowed and d.index not in self.window_true_ids:
                    self._window_observations(d)
            self._sets.clear()
        last = self._last_decision
        if last is not None:
            t0 = _clock()
            self.writer.write_map(last.stamp_ns, log.landmarks, log.landmark_covs,
                                  [int(v) for v in log.landmark_ids])
            self._write_summary(max(last.stamp_ns, self.last_ns or 0, self._end_ns), log)
            self._add("write", t0)
        self._finished = log
        return log

    def _write_summary(self, t_ns: int, log: RunLog) -> None:
        """The run's counts on ``/diagnostics`` at the end (``hil.slam``; WARNING when
        something was left out): what was read and dropped, decisions, landmarks, fallbacks."""
        import json

        from foxglove_schemas_protobuf.Log_pb2 import Log

        counts = self.counts.as_dict()
        body = {"stream": counts, "decisions": len(log.decisions),
                "motion_steps": log.motion_steps, "landmarks": int(log.landmarks.shape[0]),
                "fallbacks": dict(sorted(log.fallbacks.items())),
                "detections_drawn": self.detections_drawn,
                "detections_not_drawn": self.detections_not_drawn}
        bad = bool(counts["dropped"]) or self.detections_not_drawn > 0
        msg = Log(level=Log.Level.WARNING if bad else Log.Level.INFO, name="hil.slam",
                  message=json.dumps(body, sort_keys=True))
        msg.timestamp.FromNanoseconds(t_ns)
        self.recorder.write("/diagnostics", msg, log_time_ns=t_ns)

    def _add(self, key: str, t0: tuple[float, float]) -> None:
        wall, cpu = _clock()
        self.times_s[key] += wall - t0[0]
        self.cpu_s[key] += cpu - t0[1]


def _noise_of(s: ObservationSet, i: int) -> np.ndarray:
    """Observation ``i``'s noise covariance (2, 2) in set ``s`` (the stage's sets carry one)."""
    r = s.noise_cov
    if r is None:
        raise SlamError(f"observation set at {s.stamp_ns} ns has no noise covariance")
    return np.asarray(r if r.ndim == 2 else r[i])


def decision_outcomes(d: Decision, n: int) -> list[tuple[str, int | None]]:
    """Per observation of the decision's set (index in the set): ("paired", landmark id),
    ("new", its new id), ("discarded", None) or ("left out", None) (moving, not associated)."""
    out: list[tuple[str, int | None]] = [("left out", None)] * n
    for i, lid in d.pairs:
        out[i] = ("paired", int(lid))
    for i, lid in zip(d.new, d.new_ids):
        out[i] = ("new", int(lid))
    for i in d.discarded:
        out[i] = ("discarded", None)
    return out


def _set_true_ids(d: Decision) -> tuple[int, ...] | None:
    """The true ids of the decision's set, when its scan holds every observation of it."""
    ids = d.scan.true_ids
    if ids is None:
        return None
    if len(d.obs_refs) == len(ids) and all(i == k for k, (_, i) in enumerate(d.obs_refs)):
        return tuple(int(v) for v in ids)
    return None
