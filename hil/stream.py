"""The MCAP form of the SLAM stream: odometry and landmark observations of any log as the
runner's steps (:mod:`slam.runner`), and the true trajectory when the log has one.

The topic contract (docs/slam.md, "Your own data"):

- ``/odometry/wheels`` (``hil.WheelOdometry``): the pose increment ``dx_m, dy_m, dtheta_rad``
  over the interval since the previous message, in the robot frame at the previous pose, with
  its 3x3 covariance (row-major) -> a :class:`~slam.runner.MotionStep` for the
  ``OdometryIncrementModel``;
- ``/perception/landmarks`` (``hil.LandmarkObservations``): one message per measurement time;
  each observation's ``range_m``, ``bearing_rad`` (robot frame), 2x2 ``covariance``, ``true_id``
  (ground truth only), and ``moving`` when the message has it (False otherwise) -> an
  :class:`~slam.runner.ObservationSet`;
- ``/groundtruth/pose`` (``foxglove.PoseInFrame``), optional -> the truth for scoring.

Times are the messages' own stamps (``stamp_ns``, the PoseInFrame timestamp; the log time when
a stamp is 0). Steps are released in stamp order through a reorder buffer of
``reorder_window_ns``: a message older than the last step released by more than that window is
dropped and counted. Nothing is dropped silently: every message or observation left out is
counted by reason in :attr:`StreamCounts.dropped` (a non-finite value, a covariance that is not
positive (semi-)definite, a message that does not decode, a late message), and odometry
increments that span an unbridged outage or carry a zero covariance are counted too.
"""

from __future__ import annotations

import heapq
import math
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from logs import RawFallback, read_messages
from logs.errors import LogError
from logs.reader import McapFile
from slam.errors import SlamError
from slam.evaluation.trajectory import Trajectory
from slam.linalg import semidefinite_problem3
from slam.runner import MotionStep, ObservationSet, Step

ODOMETRY_TOPIC = "/odometry/wheels"
LANDMARKS_TOPIC = "/perception/landmarks"
TRUTH_TOPIC = "/groundtruth/pose"
#: raw device topics: a log with only these needs its decoders (the pipeline) run first
RAW_TOPICS = ("/can/rx", "/ptz/serial/rx", "/ultrasound/serial/rx", "/camera/image")
#: steps are released in stamp order once they are this much older than the newest one
DEFAULT_REORDER_WINDOW_NS = 1_000_000_000
#: larger odometry increments (m, rad) and ranges (m) are no robot's: another tool's log or a
#: broken decoder. They are left out and counted (an increment of 1e20 m ended the SLAM with
#: "a landmark coincides with the sensor"; a range of 1e308 m overflowed the float32 map).
MAX_PLAUSIBLE_M = 1e6


class StreamTopicsError(LogError):
    """The log lacks a topic the SLAM stream needs (one line: which, and what it has)."""


@dataclass
class StreamCounts:
    """What the conversion read and left out, by reason."""

    odometry: int = 0
    observation_sets: int = 0
    observations: int = 0
    truth: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    odometry_gaps: int = 0  # increments after an outage that could not be bridged
    zero_odometry_cov: int = 0  # increments with an all-zero covariance (no process noise)
    stamps_from_log_time: int = 0

    def as_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "dropped"}
        out["dropped"] = dict(sorted(self.dropped.items()))
        return out


def log_topics(path: str | os.PathLike[str]) -> dict[str, int]:
    """The topics of one MCAP file and their message counts: from the summary section when the
    file has one (no chunk is read), else by reading every message (a truncated file)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    with McapFile(path) as f:  # the project's checks first: missing, empty, not MCAP
        has_summary = f.report.has_footer and f.report.stop_offset is None
    if has_summary:
        try:
            with open(path, "rb") as fh:
                summary = make_reader(fh).get_summary()
        except (McapError, ValueError, OSError):
            summary = None
        if summary is not None and summary.channels:
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            out: dict[str, int] = {}
            for cid, ch in summary.channels.items():
                out[ch.topic] = out.get(ch.topic, 0) + int(counts.get(cid, 0))
            return out
    out = {}
    with McapFile(path) as f:
        for rec in f.iter_messages():
            out[rec.topic] = out.get(rec.topic, 0) + 1
    return out


def check_stream_topics(path: str | os.PathLike[str]) -> dict[str, int]:
    """The log's topics and message counts; :class:`StreamTopicsError` when odometry or
    landmarks are missing."""
    topics = log_topics(path)
    missing = [t for t in (ODOMETRY_TOPIC, LANDMARKS_TOPIC) if t not in topics]
    if missing:
        raw = sorted(t for t in topics if t in RAW_TOPICS)
        why = (f"; it has raw device topics only ({', '.join(raw)}): decode them first"
               if raw else "")
        raise StreamTopicsError(
            f"{path}: no {' or '.join(missing)} topic (the SLAM stream needs "
            f"{ODOMETRY_TOPIC} and {LANDMARKS_TOPIC}){why}"
        )
    return topics


def _stamp(msg_ns: int, log_ns: int, counts: StreamCounts) -> int:
    if msg_ns > 0:
        return int(msg_ns)
    counts.stamps_from_log_time += 1
    return int(log_ns)


def odometry_step(msg: Any, log_ns: int, counts: StreamCounts) -> MotionStep | None:
    """A ``hil.WheelOdometry`` as a motion step (None: left out, counted)."""
    u = np.array([msg.dx_m, msg.dy_m, msg.dtheta_rad], dtype=float)
    q = np.asarray(msg.covariance, dtype=float).reshape(3, 3)
    dx, dy, dth = u.tolist()
    if not (math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dth)):
        counts.dropped["odometry: non-finite increment"] += 1
        return None
    if max(abs(dx), abs(dy), abs(dth)) > MAX_PLAUSIBLE_M:
        counts.dropped["odometry: increment beyond 1e6 m or rad"] += 1
        return None
    if semidefinite_problem3(q) is not None:
        counts.dropped["odometry: covariance not positive semi-definite"] += 1
        return None
    if not any(q.ravel().tolist()):
        counts.zero_odometry_cov += 1
    if getattr(msg, "unbridged_gap_s", 0.0) > 0.0:
        counts.odometry_gaps += 1
    counts.odometry += 1
    # checked above as the constructor would (the stamp is an int): not again
    return MotionStep.prechecked(_stamp(msg.stamp_ns, log_ns, counts), u, 0.5 * (q + q.T))


def observation_set(msg: Any, log_ns: int, counts: StreamCounts) -> ObservationSet | None:
    """A ``hil.LandmarkObservations`` as an observation set; observations with a non-finite
    value or a covariance that is not positive definite are left out and counted."""
    zs: list[tuple[float, float]] = []
    covs: list[tuple[tuple[float, float], tuple[float, float]]] = []
    ids: list[int] = []
    moving: list[bool] = []
    labelled = False
    kept_ok = True  # every kept covariance, symmetrised, passes the set's own check
    isfinite = math.isfinite
    for o in msg.observations:
        z = (float(o.range_m), float(o.bearing_rad))
        # plain floats (the same IEEE operations as numpy's, a fraction of the cost)
        c00, c01, c10, c11 = np.asarray(o.covariance, dtype=float).reshape(2, 2).ravel().tolist()
        if not (isfinite(z[0]) and isfinite(z[1])):
            counts.dropped["observation: non-finite range or bearing"] += 1
            continue
        if not 0.0 < z[0] <= MAX_PLAUSIBLE_M or abs(z[1]) > MAX_PLAUSIBLE_M:
            counts.dropped["observation: range not in (0, 1e6] m or bearing beyond 1e6 rad"] \
                += 1
            continue
        if not (isfinite(c00) and isfinite(c01) and isfinite(c10) and isfinite(c11)
                and abs(c01 - c10) <= 1e-9 * max(abs(c00), abs(c01), abs(c10), abs(c11))
                and c00 > 0.0 and c00 * c11 - c01 * c10 > 0.0):
            counts.dropped["observation: covariance not positive definite"] += 1
            continue
        s00, s01, s11 = 0.5 * (c00 + c00), 0.5 * (c01 + c10), 0.5 * (c11 + c11)  # (C + C') / 2
        kept_ok = kept_ok and isfinite(s00 + s01 + s11) and s00 > 0.0 and (
            s00 * s11 - s01 * s01 > 0.0)
        zs.append(z)
        covs.append(((s00, s01), (s01, s11)))
        ids.append(-1 if o.true_id is None else int(o.true_id))
        labelled |= o.true_id is not None
        moving.append(bool(getattr(o, "moving", False)))
    counts.observation_sets += 1
    counts.observations += len(zs)
    stamp = _stamp(msg.stamp_ns, log_ns, counts)
    z_arr = np.array(zs, dtype=float).reshape(-1, 2)
    r_arr = np.array(covs, dtype=float).reshape(-1, 2, 2)
    true_ids = tuple(ids) if labelled else None
    flags = tuple(moving) if any(moving) else None
    if not kept_ok:  # the set's checks decide (and raise) as they always did
        return ObservationSet(stamp, z_arr, r_arr, true_ids=true_ids, moving=flags)
    # checked above as the constructor would (finite z, symmetric positive definite
    # covariances, int ids, bool flags, an int stamp): not again
    return ObservationSet.prechecked(stamp, z_arr, r_arr, true_ids=true_ids, moving=flags)


def _pose_of(msg: Any) -> tuple[float, float, float]:
    p, q = msg.pose.position, msg.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return float(p.x), float(p.y), yaw


def read_truth(path: str | os.PathLike[str], counts: StreamCounts | None = None,
               topic: str = TRUTH_TOPIC) -> Trajectory | None:
    """The log's true trajectory (None without one), sorted by stamp."""
    counts = counts if counts is not None else StreamCounts()
    fallback = RawFallback()
    stamps: list[int] = []
    poses: list[tuple[float, float, float]] = []
    with read_messages(path, topics=[topic]) as stream:
        for rec in stream:
            msg = rec.decode(fallback=fallback)
            if isinstance(msg, bytes | bytearray):
                counts.dropped["truth: does not decode"] += 1
                continue
            t = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
            pose = _pose_of(msg)
            if not all(math.isfinite(v) for v in pose):
                counts.dropped["truth: non-finite pose"] += 1
                continue
            stamps.append(_stamp(t, rec.log_time_ns, counts))
            poses.append(pose)
    counts.truth = len(stamps)
    if not stamps:
        return None
    order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
    return Trajectory(np.asarray(stamps, dtype=np.int64)[order], np.asarray(poses)[order])


def read_steps(
    path: str | os.PathLike[str],
    counts: StreamCounts | None = None,
    *,
    reorder_window_ns: int = DEFAULT_REORDER_WINDOW_NS,
    odometry_topic: str = ODOMETRY_TOPIC,
    landmarks_topic: str = LANDMARKS_TOPIC,
) -> Iterator[Step]:
    """The log's motion steps and observation sets in stamp order (at equal stamps motion
    first, then log order), through a reorder buffer of ``reorder_window_ns``."""
    counts = counts if counts is not None else StreamCounts()
    fallback = RawFallback()
    heap: list[tuple[int, int, int, Step]] = []
    last_out: int | None = None
    seq = 0
    with read_messages(path, topics=[odometry_topic, landmarks_topic]) as stream:
        for rec in stream:
            msg = rec.decode(fallback=fallback)
            if isinstance(msg, bytes | bytearray):
                counts.dropped[f"{rec.topic}: does not decode"] += 1
                continue
            try:
                s: Step | None = (
                    odometry_step(msg, rec.log_time_ns, counts) if rec.topic == odometry_topic
                    else observation_set(msg, rec.log_time_ns, counts)
                )
            except (SlamError, ValueError) as exc:  # a value the step's own checks refuse
                counts.dropped[f"{rec.topic}: {type(exc).__name__}"] += 1
                continue
            if s is None:
                continue
            if last_out is not None and s.stamp_ns < last_out:
                counts.dropped[f"{rec.topic}: later than the reorder window"] += 1
                continue
            kind = 0 if isinstance(s, MotionStep) else 1
            heapq.heappush(heap, (s.stamp_ns, kind, seq, s))
            seq += 1
            while heap and heap[0][0] <= s.stamp_ns - reorder_window_ns:
                out = heapq.heappop(heap)
                last_out = out[0]
                yield out[3]
    while heap:
        yield heapq.heappop(heap)[3]
