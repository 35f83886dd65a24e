"""Write a SLAM run to MCAP in Foxglove well-known schemas (composition: formatting only).

Per scan: ``/slam/pose`` and ``/groundtruth/pose`` (``foxglove.PoseInFrame``),
``/slam/pose_covariance``, ``/slam/map`` (``foxglove.SceneUpdate``: each landmark a flat
sphere sized and turned as its 2-sigma covariance ellipse, and the estimated path),
``/groundtruth/landmarks`` (once), ``/perception/landmarks``, ``/slam/associations``,
``/slam/nis`` (the update's NIS with its chi-square bounds, each pairing's, and the NIS per dof
over the last :data:`NIS_WINDOW_S` seconds with its bounds: consistency without the truth) and
``/tf`` (map -> base_link). With ``points=True`` also ``/slam/landmark_points``
(``foxglove.PointCloud``: the landmark means x, y, z float32 + id uint32, which Rerun converts
to Points3D) and ``/slam/path`` (``foxglove.PosesInFrame``: Rerun's InstancePoses3D) each time
the map is written; ``map_period_ns`` > 0 writes the map, points and path at most once per that
much stamp time (and always when :meth:`SlamRunWriter.write_scan` is told ``final=True``), as
the full path in every scan grows quadratically (``path_min_step_m`` thins the path too).
:meth:`SlamRunWriter.write_detections` draws a frame's detections and their association
(``/slam/detections``, ``foxglove.ImageAnnotations``).
Times are the scan times in integer ns from the run's start stamp. Only the run's data goes in
(no measured timings), so the same run gives the same file.
"""

from __future__ import annotations

import functools
import math
import struct
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from logs import Recorder
from logs.schemas import (
    AssociationPair,
    LandmarkObservation,
    LandmarkObservations,
    PoseCovariance,
    SlamAssociations,
    SlamNis,
)
from slam.ekf import UpdateInnovation
from slam.evaluation.nis import DEFAULT_WINDOW_S
from slam.evaluation.nis import nis_bounds as _nis_bounds

MAP_FRAME = "map"
#: what :meth:`SlamRunWriter.write_scan` asks for the map when it is due: ``(landmarks_xy
#: (N, 2), landmark_covs (N, 2, 2), landmark_ids or None)``
MapSource = Callable[[], tuple[np.ndarray, np.ndarray, Sequence[int] | None]]
ESTIMATE_COLOR = Color(r=0.1, g=0.5, b=1.0, a=0.8)
TRUTH_COLOR = Color(r=0.2, g=0.8, b=0.2, a=0.9)
#: a detection drawn over its frame: paired with a map landmark, made a new one, discarded,
#: left out (moving)
DETECTION_COLORS = {
    "paired": Color(r=0.1, g=0.9, b=0.2, a=1.0),
    "new": Color(r=0.2, g=0.6, b=1.0, a=1.0),
    "discarded": Color(r=1.0, g=0.2, b=0.2, a=1.0),
    "left out": Color(r=0.6, g=0.6, b=0.6, a=1.0),
}


#: the window of /slam/nis's windowed NIS
NIS_WINDOW_S = DEFAULT_WINDOW_S


@functools.lru_cache(maxsize=4096)
def nis_bounds(dof: int, gate: float | None = None) -> tuple[float, float]:
    """:func:`slam.evaluation.nis.nis_bounds` of an integer ``dof``, remembered (the
    same few values come back at every scan; each costs two gamma quantiles)."""
    lo, hi = _nis_bounds(dof, gate=gate)
    return float(lo), float(hi)


def _opt(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def _yaw(theta_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta_rad / 2), w=math.cos(theta_rad / 2))


def _pose(x: float, y: float, theta: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_yaw(theta))


def _set_stamp(ts: Timestamp, t_ns: int) -> None:
    """:func:`_stamp` written into ``ts`` (a message's present timestamp field)."""
    ts.seconds, ts.nanos = t_ns // 1_000_000_000, t_ns % 1_000_000_000


def _set_pose(pose: Pose, x: float, y: float, theta: float) -> None:
    """:func:`_pose` written into ``pose`` (a message's present pose field, whose position and
    orientation are present)."""
    position, orientation = pose.position, pose.orientation
    position.x, position.y, position.z = x, y, 0.0
    orientation.x, orientation.y = 0.0, 0.0
    orientation.z, orientation.w = math.sin(theta / 2), math.cos(theta / 2)


def _pose_in_frame() -> PoseInFrame:
    """A ``PoseInFrame`` in :data:`MAP_FRAME` with every field :func:`_pose_in_frame_at` sets
    present (refilled at each scan: the bytes of one built afresh, a fraction of the cost)."""
    return PoseInFrame(timestamp=Timestamp(), frame_id=MAP_FRAME,
                       pose=Pose(position=Vector3(), orientation=Quaternion()))


def _pose_in_frame_at(msg: PoseInFrame, t_ns: int, x: float, y: float,
                      theta: float) -> PoseInFrame:
    """``msg`` (from :func:`_pose_in_frame`) holding ``PoseInFrame(timestamp=_stamp(t_ns),
    frame_id=MAP_FRAME, pose=_pose(x, y, theta))``."""
    _set_stamp(msg.timestamp, t_ns)
    _set_pose(msg.pose, x, y, theta)
    return msg


def _map_transform() -> FrameTransforms:
    """The ``/tf`` message (map -> base_link) with every field :func:`_map_transform_at` sets
    present."""
    tf = FrameTransform(timestamp=Timestamp(), parent_frame_id=MAP_FRAME,
                        child_frame_id="base_link", translation=Vector3(), rotation=Quaternion())
    return FrameTransforms(transforms=[tf])


def _map_transform_at(msg: FrameTransforms, t_ns: int, x: float, y: float,
                      theta: float) -> FrameTransforms:
    """``msg`` (from :func:`_map_transform`) holding the transform of ``/tf`` at ``t_ns``:
    translation (x, y, 0), rotation :func:`_yaw` (theta)."""
    tf = msg.transforms[0]
    _set_stamp(tf.timestamp, t_ns)
    translation, rotation = tf.translation, tf.rotation
    translation.x, translation.y, translation.z = x, y, 0.0
    rotation.x, rotation.y = 0.0, 0.0
    rotation.z, rotation.w = math.sin(theta / 2), math.cos(theta / 2)
    return msg


def ellipse_sphere(
    xy: np.ndarray, cov: np.ndarray, color: Color, n_sigma: float = 2.0
) -> SpherePrimitive:
    """A flat sphere whose x/y sizes are the ``n_sigma`` ellipse axes of ``cov`` (2, 2)."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 1e-12, None)
    angle = math.atan2(vecs[1, 1], vecs[0, 1])  # direction of the major axis
    major, minor = 2 * n_sigma * math.sqrt(vals[1]), 2 * n_sigma * math.sqrt(vals[0])
    return SpherePrimitive(
        pose=_pose(float(xy[0]), float(xy[1]), angle),
        size=Vector3(x=major, y=minor, z=0.05),
        color=color,
    )


def _sphere_record() -> struct.Struct:
    """The wire form of one ``SceneEntity.spheres`` entry (field 9) with every double written:
    ``pose {position {x y z} orientation {x y z w}} size {x y z} color {r g b a}``, each field
    its tag byte and 8 bytes (so every length is fixed). Parsed into a message it holds what
    setting the fields one by one would (the zeros are not written again when the message is
    serialized)."""
    d3, d4 = "B d B d B d", "B d B d B d B d"
    return struct.Struct("<" + " ".join([
        "B H",  # spheres (9, length-delimited), length 136 as a 2-byte varint
        "B B", "B B", d3, "B B", d4,  # pose (1): position (1), orientation (2)
        "B B", d3,  # size (2)
        "B B", d4,  # color (3)
    ]))


_SPHERE = _sphere_record()
_SPHERE_LEN = 2 + (2 + 27 + 2 + 36) + 2 + 27 + 2 + 36  # the sphere message: 136 bytes
assert _SPHERE.size == 3 + _SPHERE_LEN
_SPHERE_HEAD = (9 << 3 | 2, (_SPHERE_LEN & 0x7F | 0x80) | (_SPHERE_LEN >> 7) << 8)


def ellipse_spheres_bytes(xy: np.ndarray, covs: np.ndarray, color: Color,
                          n_sigma: float = 2.0) -> bytes:
    """:func:`ellipse_sphere` of each row of ``xy`` (N, 2) and ``covs`` (N, 2, 2) as the wire
    bytes of ``SceneEntity.spheres`` entries (``entity.MergeFromString`` appends them): one
    batched eigen-decomposition, the spheres' numbers in plain floats, each sphere packed by
    one struct instead of a dozen field assignments (the map holds every landmark at 5 Hz)."""
    if len(xy) == 0:
        return b""
    covs = np.asarray(covs, dtype=float)
    vals, vecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    vals = np.clip(vals, 1e-12, None)
    two_n = 2 * n_sigma
    sin, cos, sqrt, atan2 = math.sin, math.cos, math.sqrt, math.atan2
    pack = _SPHERE.pack
    tag, length = _SPHERE_HEAD
    rgba = (color.r, color.g, color.b, color.a)
    out = []
    for (x, y), (v_minor, v_major), ((_, e01), (_, e11)) in zip(
            np.asarray(xy, dtype=float).tolist(), vals.tolist(), vecs.tolist()):
        angle = atan2(e11, e01)  # direction of the major axis
        out.append(pack(
            tag, length,
            0x0A, 2 + 27 + 2 + 36,  # pose
            0x0A, 27, 0x09, x, 0x11, y, 0x19, 0.0,  # position
            0x12, 36, 0x09, 0.0, 0x11, 0.0, 0x19, sin(angle / 2), 0x21, cos(angle / 2),
            0x12, 27, 0x09, two_n * sqrt(v_major), 0x11, two_n * sqrt(v_minor), 0x19, 0.05,
            0x1A, 36, 0x09, rgba[0], 0x11, rgba[1], 0x19, rgba[2], 0x21, rgba[3],
        ))
    return b"".join(out)


_POINT = struct.Struct("<fffI")


@functools.cache
def _cloud_prototype() -> PointCloud:
    """What every landmark cloud shares: the frame, the stride, the fields, the identity
    pose (copied into each cloud, then its stamp and data set)."""
    fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
              for i, n in enumerate("xyz")]
    fields.append(PackedElementField(name="id", offset=12, type=PackedElementField.UINT32))
    cloud = PointCloud(frame_id=MAP_FRAME, point_stride=16, fields=fields)
    cloud.pose.orientation.w = 1.0
    return cloud


def landmark_cloud(t_ns: int, xy: np.ndarray, ids: Sequence[int], z_m: float = 0.0) -> PointCloud:
    """Landmark means as a ``foxglove.PointCloud`` (x, y, z float32 and id uint32, stride 16)."""
    pack = _POINT.pack
    z = float(z_m)
    data = b"".join([pack(x, y, z, int(i) & 0xFFFFFFFF) for (x, y), i in
                     zip(np.asarray(xy, dtype=float).reshape(-1, 2).tolist(), ids)])
    cloud = PointCloud()
    cloud.CopyFrom(_cloud_prototype())
    _set_stamp(cloud.timestamp, t_ns)
    cloud.data = data
    return cloud


#: a detection's label by its decision
_LABELS = {"paired": "L{}", "new": "new L{}", "discarded": "discarded", "left out": "moving"}


def _varint(n: int) -> bytes:
    """The protobuf varint of ``n`` >= 0."""
    out = bytearray()
    while n > 0x7F:
        out.append(n & 0x7F | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _field(tag: int, payload: bytes) -> bytes:
    """A length-delimited field: its tag byte (field number < 16), the length, the payload."""
    return bytes((tag,)) + _varint(len(payload)) + payload


_POINT2 = struct.Struct("<BBBdBd")  # a Point2 entry: tag, length 18, x (1), y (2)
#: the fixed fields of a detection's PointsAnnotation and TextAnnotation
_LINE_LOOP = bytes((2 << 3, PointsAnnotation.LINE_LOOP))
_THICKNESS = b"\x39" + struct.pack("<d", 3.0)
_FONT_SIZE = b"\x21" + struct.pack("<d", 14.0)


@functools.lru_cache(maxsize=64)
def _colour_fields(colour: bytes) -> tuple[bytes, bytes]:
    """A serialized colour as PointsAnnotation.outline_color (4) and TextAnnotation.text_color
    (5) fields."""
    return _field(4 << 3 | 2, colour), _field(5 << 3 | 2, colour)


@functools.lru_cache(maxsize=4096)
def _metadata_field(key: str, value: str) -> bytes:
    """One PointsAnnotation.metadata (8) entry."""
    return _field(8 << 3 | 2, _field(0x0A, key.encode()) + _field(0x12, value.encode()))


def detection_annotations(t_ns: int, pixels: Sequence[np.ndarray],
                          outcome: Sequence[tuple[str, int | None]],
                          true_ids: Sequence[int] | None = None) -> ImageAnnotations:
    """The ``/slam/detections`` message of :meth:`SlamRunWriter.write_detections`: every
    field of every annotation written as wire bytes, then parsed into the message at once (a
    frame's few outlines: building them field by field was most of the time; the message
    holds the same values, so it serializes to the same bytes)."""
    stamp = _field(0x0A, _stamp(t_ns).SerializeToString())  # field 1 of both annotations
    pack_point = _POINT2.pack
    parts: list[bytes] = []
    for i, (px, (what, lid)) in enumerate(zip(pixels, outcome)):
        outline, text_colour = _colour_fields(DETECTION_COLORS[what].SerializeToString())
        points = [pack_point(3 << 3 | 2, 18, 0x09, u, 0x11, v)
                  for u, v in np.asarray(px, dtype=float).reshape(-1, 2).tolist()]
        meta = [_metadata_field("observation", str(i)), _metadata_field("decision", what),
                _metadata_field("landmark_id", "" if lid is None else str(lid))]
        label = _LABELS[what].format(lid)
        if true_ids is not None:
            meta.append(_metadata_field("true_id", str(true_ids[i])))
            label += f" (true {true_ids[i]})"
        parts.append(_field(2 << 3 | 2, b"".join(
            [stamp, _LINE_LOOP, *points, outline, _THICKNESS, *meta])))
        if points:
            position = b"\x12" + points[0][1:]  # the first point as TextAnnotation.position (2)
            parts.append(_field(3 << 3 | 2, b"".join(
                [stamp, position, _field(3 << 3 | 2, label.encode()), _FONT_SIZE,
                 text_colour])))
    msg = ImageAnnotations()
    msg.ParseFromString(b"".join(parts))
    return msg


@dataclass
class SlamRunWriter:
    """Writes one run, scan by scan, into an open :class:`logs.Recorder` (module docstring)."""

    recorder: Recorder
    method: str
    path_xy: list[tuple[float, float]] = field(default_factory=list)
    points: bool = False
    map_period_ns: int = 0
    path_theta: list[float] = field(default_factory=list)
    #: a pose joins the path when it is this far from the last one kept (0: every pose)
    path_min_step_m: float = 0.0
    _map_ns: int | None = None
    #: the pairings' individual gate (None: not gated, ``known``), for the window's bounds
    nis_gate: float | None = None
    jacobians: str = ""
    _window: deque[tuple[int, float, int]] = field(default_factory=deque)
    _window_dof: int = 0
    #: the map and path messages, kept and appended to: each holds the whole path, and
    #: building (or copying) it every time was most of the writer's time; the bytes written
    #: are those of messages built afresh (protobuf writes fields in number order)
    _map_msg: SceneUpdate | None = None
    _path_msg: PosesInFrame | None = None
    _path_n: int = 0
    #: the NIS of each entry of ``_window`` (the same order: their sum, without a list)
    _window_nis: deque[float] = field(default_factory=deque)
    #: the per-scan pose and transform messages, refilled at each scan (same bytes)
    _pose_msg: PoseInFrame = field(default_factory=_pose_in_frame)
    _true_pose_msg: PoseInFrame = field(default_factory=_pose_in_frame)
    _tf_msg: FrameTransforms = field(default_factory=_map_transform)

    def write_nis(self, t_ns: int, stats: UpdateInnovation | None,
                  landmark_ids: list[int]) -> None:
        """``/slam/nis`` of one scan: ``stats`` of its update (None when nothing was paired)
        and the landmark of each pairing, in the update's order."""
        win, win_nis = self._window, self._window_nis
        if stats is not None:
            win.append((t_ns, stats.nis, stats.dof))
            win_nis.append(stats.nis)
            self._window_dof += stats.dof
        horizon = t_ns - round(NIS_WINDOW_S * 1e9)
        while win and win[0][0] <= horizon:
            self._window_dof -= win.popleft()[2]
            win_nis.popleft()
        dof = self._window_dof  # an exact integer sum, kept as the window moves
        per_dof = wlo = whi = None
        if dof:
            per_dof = sum(win_nis) / dof  # the window's values in order, as a list's sum
            lo, hi = nis_bounds(dof, gate=self.nis_gate)
            wlo, whi = float(lo), float(hi)
        if stats is None:
            msg = SlamNis(stamp_ns=t_ns, window_s=NIS_WINDOW_S, window_nis_per_dof=per_dof,
                          window_lower=wlo, window_upper=whi, gated=self.nis_gate is not None,
                          jacobians=self.jacobians)
        else:
            lo, hi = nis_bounds(stats.dof)
            msg = SlamNis(
                stamp_ns=t_ns, nis=stats.nis, dof=stats.dof,
                lower=_opt(float(lo) * stats.dof), upper=_opt(float(hi) * stats.dof),
                pair_nis=tuple(np.asarray(stats.pair_nis(), dtype=float).tolist()),
                pair_landmark_ids=tuple(int(j) for j in landmark_ids),
                window_s=NIS_WINDOW_S, window_nis_per_dof=per_dof, window_lower=wlo,
                window_upper=whi, gated=self.nis_gate is not None, jacobians=self.jacobians,
            )
        self.recorder.write("/slam/nis", msg, log_time_ns=t_ns)

    def write_truth_map(self, t_ns: int, landmarks_xy: np.ndarray) -> None:
        spheres = [
            SpherePrimitive(pose=_pose(float(x), float(y), 0.0),
                            size=Vector3(x=0.4, y=0.4, z=0.4), color=TRUTH_COLOR)
            for x, y in landmarks_xy
        ]
        entity = SceneEntity(timestamp=_stamp(t_ns), frame_id=MAP_FRAME, id="truth",
                             spheres=spheres)
        self.recorder.write("/groundtruth/landmarks", SceneUpdate(entities=[entity]),
                            log_time_ns=t_ns)

    def write_scan(
        self,
        t_ns: int,
        *,
        est_pose: np.ndarray,
        pose_cov: np.ndarray,
        landmarks_xy: np.ndarray | None = None,
        landmark_covs: np.ndarray | None = None,
        true_pose: np.ndarray | None,
        z: np.ndarray,
        noise_cov: np.ndarray,
        true_ids: tuple[int, ...] | None,
        pairs: list[tuple[int, int]],
        new: list[int],
        discarded: list[int],
        joint_nis: float,
        fallbacks: Sequence[object],
        landmark_ids: Sequence[int] | None = None,
        final: bool = False,
        map_of: MapSource | None = None,
    ) -> None:
        """One decision's messages (module docstring); the map's when it is due. The map is
        ``landmarks_xy``, ``landmark_covs`` and ``landmark_ids``, or what ``map_of()`` returns
        (``(xy, covs, ids)``, asked for only when the map is written: a decision whose map is
        not due pays nothing for it)."""
        rec = self.recorder
        # plain floats (tolist: the values float() gives); the messages are refilled in place
        x, y, th = np.asarray(est_pose, dtype=float).tolist()
        rec.write("/slam/pose", _pose_in_frame_at(self._pose_msg, t_ns, x, y, th),
                  log_time_ns=t_ns)
        rec.write("/slam/pose_covariance",
                  PoseCovariance(stamp_ns=t_ns, frame_id=MAP_FRAME,
                                 covariance=tuple(
                                     np.asarray(pose_cov, dtype=float).ravel().tolist())),
                  log_time_ns=t_ns)
        if true_pose is not None:
            tx, ty, tth = np.asarray(true_pose, dtype=float).tolist()
            rec.write("/groundtruth/pose",
                      _pose_in_frame_at(self._true_pose_msg, t_ns, tx, ty, tth),
                      log_time_ns=t_ns)
        rec.write("/tf", _map_transform_at(self._tf_msg, t_ns, x, y, th), log_time_ns=t_ns)
        if not self.path_xy or self.path_min_step_m <= 0.0 or math.hypot(
                x - self.path_xy[-1][0], y - self.path_xy[-1][1]) >= self.path_min_step_m:
            self.path_xy.append((x, y))
            self.path_theta.append(th)
        if final or self.map_period_ns <= 0 or self._map_ns is None or (
                t_ns - self._map_ns >= self.map_period_ns):
            self._map_ns = t_ns
            if map_of is not None:
                landmarks_xy, landmark_covs, landmark_ids = map_of()
            if landmarks_xy is None or landmark_covs is None:
                raise TypeError("write_scan: the map is due and neither the landmarks nor "
                                 "map_of were given")
            self.write_map(t_ns, landmarks_xy, landmark_covs, landmark_ids)
        self._write_observations(t_ns, z, noise_cov, true_ids, pairs, new, discarded, joint_nis,
                                 fallbacks)

    def write_map(self, t_ns: int, landmarks_xy: np.ndarray, landmark_covs: np.ndarray,
                  landmark_ids: Sequence[int] | None = None) -> None:
        """``/slam/map`` (ellipses and the path so far) and, with ``points``,
        ``/slam/landmark_points`` and ``/slam/path``."""
        rec = self.recorder
        update, poses = self._sync_path()
        entity = update.entities[0]
        entity.timestamp.CopyFrom(_stamp(t_ns))
        del entity.spheres[:]
        xy = np.asarray(landmarks_xy).reshape(-1, 2)
        entity.MergeFromString(ellipse_spheres_bytes(xy, landmark_covs, ESTIMATE_COLOR))
        rec.write("/slam/map", update, log_time_ns=t_ns)
        if not self.points:
            return
        ids = list(landmark_ids) if landmark_ids is not None else list(range(len(xy)))
        rec.write("/slam/landmark_points", landmark_cloud(t_ns, landmarks_xy, ids),
                  log_time_ns=t_ns)
        poses.timestamp.CopyFrom(_stamp(t_ns))
        rec.write("/slam/path", poses, log_time_ns=t_ns)

    def _sync_path(self) -> tuple[SceneUpdate, PosesInFrame]:
        """The kept map and path messages with the points of :attr:`path_xy` added since
        (it is only appended to: anything else builds them again)."""
        n, update, poses = self._path_n, self._map_msg, self._path_msg
        if update is None or poses is None or n > len(self.path_xy) or (
                n and (poses.poses[n - 1].position.x, poses.poses[n - 1].position.y)
                != self.path_xy[n - 1]):
            line = LinePrimitive(type=LinePrimitive.Type.LINE_STRIP, thickness=0.2,
                                 scale_invariant=False, color=ESTIMATE_COLOR)
            update = SceneUpdate(entities=[SceneEntity(frame_id=MAP_FRAME, id="estimate",
                                                       lines=[line])])
            poses = PosesInFrame(frame_id=MAP_FRAME)
            self._map_msg, self._path_msg, n = update, poses, 0
        points = update.entities[0].lines[0].points
        for (px, py), pt in zip(self.path_xy[n:], self.path_theta[n:]):
            points.add(x=px, y=py, z=0.0)
            poses.poses.append(_pose(px, py, pt))
        self._path_n = len(self.path_xy)
        return update, poses

    def write_detections(self, t_ns: int, pixels: Sequence[np.ndarray],
                         outcome: Sequence[tuple[str, int | None]],
                         true_ids: Sequence[int] | None = None) -> None:
        """``/slam/detections`` for one frame at ``t_ns`` (its image's timestamp): each
        observation's outline ``pixels[i]`` (k, 2) coloured by ``outcome[i]`` = (``"paired"``
        | ``"new"`` | ``"discarded"`` | ``"left out"``, the landmark id or None), with a label
        (``L<id>``, and the true id when known)."""
        self.recorder.write("/slam/detections", detection_annotations(t_ns, pixels, outcome,
                                                                      true_ids),
                            log_time_ns=t_ns)

    def _write_observations(self, t_ns: int, z: np.ndarray, noise_cov: np.ndarray,
                            true_ids: tuple[int, ...] | None, pairs: list[tuple[int, int]],
                            new: list[int], discarded: list[int], joint_nis: float,
                            fallbacks: Sequence[object]) -> None:
        rec = self.recorder
        covs = noise_cov if noise_cov.ndim == 3 else np.broadcast_to(noise_cov, (len(z), 2, 2))
        # plain floats of the rows (tolist: the values float() gives each element)
        zs = np.asarray(z, dtype=float)[:, :2].tolist()
        cs = np.asarray(covs[: len(zs)], dtype=float).reshape(len(zs), 4).tolist()
        observations = tuple(
            LandmarkObservation(
                range_m=r, bearing_rad=b, covariance=tuple(c),
                true_id=None if true_ids is None else int(true_ids[i]),
            )
            for i, ((r, b), c) in enumerate(zip(zs, cs))
        )
        rec.write("/perception/landmarks",
                  LandmarkObservations(stamp_ns=t_ns, observations=observations),
                  log_time_ns=t_ns)
        rec.write(
            "/slam/associations",
            SlamAssociations(
                stamp_ns=t_ns, method=self.method,
                pairs=tuple(AssociationPair(observation_index=i, landmark_id=j) for i, j in pairs),
                new=tuple(new), discarded=tuple(discarded),
                joint_nis=joint_nis, fallback="; ".join(str(f) for f in fallbacks),
            ),
            log_time_ns=t_ns,
        )
