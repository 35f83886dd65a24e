"""Ground truth of the field simulator on ``/groundtruth/*``, written and read back.

- ``/groundtruth/pose`` (``foxglove.PoseInFrame``, frame ``map``): the robot's true pose,
  every ``TRUTH_POSE_PERIOD_TICKS`` simulation ticks.
- ``/groundtruth/landmarks`` (``foxglove.SceneUpdate``, once at the start): one entity per post,
  ``id = "landmark/<landmark id>"``, a cube the post's size, and ``metadata``
  ``landmark_id``, ``kind`` (``marker`` | ``blob``), ``marker_id``, ``dictionary``,
  ``colour``, ``x_m``, ``y_m`` (:func:`parse_landmarks` reads them back).
- ``/groundtruth/landmark_points`` (``foxglove.PointCloud``, once): the same posts as points
  ``x, y, z`` (float32) and ``id`` (uint32), because Rerun converts PointCloud and not
  SceneUpdate.
- ``/groundtruth/detections`` (``foxglove.ImageAnnotations``, one per camera frame, same stamp
  as the frame): per drawn marker a ``LINE_LOOP`` of its 4 exact corners (OpenCV's order) with
  ``metadata`` ``kind=marker``, ``landmark_id``, ``marker_id``, ``dictionary``, ``inside``,
  ``occluded``, ``side_px``, ``range_m``; per drawn post a ``LINE_LOOP`` of its silhouette box
  with ``kind=post``, ``landmark_id``, ``occluded``; and a text with the landmark id.
  Foxglove draws them over ``/camera/image``; :func:`parse_detections` reads them back.

Composition only (formatting): hil_mocks renders, this module writes what it rendered.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from hil_base.frozen import fast_init

POSE_TOPIC = "/groundtruth/pose"
LANDMARKS_TOPIC = "/groundtruth/landmarks"
LANDMARK_POINTS_TOPIC = "/groundtruth/landmark_points"
DETECTIONS_TOPIC = "/groundtruth/detections"
TRUTH_TOPICS = (POSE_TOPIC, LANDMARKS_TOPIC, LANDMARK_POINTS_TOPIC, DETECTIONS_TOPIC)
MAP_FRAME = "map"
TRUTH_POSE_PERIOD_TICKS = 2  #: 50 Hz at the simulator's 10 ms tick
MARKER_COLOR = Color(r=0.1, g=0.9, b=0.2, a=1.0)
POST_COLOR = Color(r=1.0, g=0.6, b=0.1, a=1.0)


def stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def yaw_quaternion(theta_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta_rad / 2), w=math.cos(theta_rad / 2))


def pose_message(t_ns: int, x_m: float, y_m: float, theta_rad: float,
                 frame_id: str = MAP_FRAME) -> PoseInFrame:
    return PoseInFrame(timestamp=stamp(t_ns), frame_id=frame_id,
                       pose=Pose(position=Vector3(x=x_m, y=y_m, z=0.0),
                                 orientation=yaw_quaternion(theta_rad)))


def _kv(items: Mapping[str, Any]) -> list[KeyValuePair]:
    return [KeyValuePair(key=k, value=str(v)) for k, v in items.items()]


def _meta(pairs: Sequence[Any]) -> dict[str, str]:
    return {p.key: p.value for p in pairs}


@dataclass(frozen=True)
class LandmarkTruth:
    landmark_id: int
    kind: str  #: "marker" (a tagged post) or "blob" (untagged)
    x_m: float
    y_m: float
    marker_id: int | None
    dictionary: str | None
    colour: str


def landmarks_messages(t_ns: int, posts: Sequence[Any]) -> tuple[SceneUpdate, PointCloud]:
    """``/groundtruth/landmarks`` and ``/groundtruth/landmark_points`` for
    :class:`hil_mocks.sim.field_world.FieldPost` s."""
    entities = []
    data = bytearray()
    for fp in posts:
        p = fp.post
        kind = "marker" if p.marker_id is not None else "blob"
        meta = {"landmark_id": fp.landmark_id, "kind": kind, "x_m": repr(float(p.x_m)),
                "y_m": repr(float(p.y_m)), "colour": p.colour if isinstance(p.colour, str)
                else ",".join(map(str, p.colour))}
        if p.marker_id is not None:
            meta.update(marker_id=p.marker_id, dictionary=p.dictionary)
        w, h = p.body_width_m, p.post_height_m
        cube = CubePrimitive(pose=Pose(position=Vector3(x=p.x_m, y=p.y_m, z=h / 2),
                                       orientation=yaw_quaternion(p.yaw_rad)),
                             size=Vector3(x=w, y=w, z=h),
                             color=Color(r=0.2, g=0.8, b=0.2, a=0.8))
        entities.append(SceneEntity(timestamp=stamp(t_ns), frame_id=MAP_FRAME,
                                    id=f"landmark/{fp.landmark_id}", cubes=[cube],
                                    metadata=_kv(meta)))
        data += struct.pack("<fffI", p.x_m, p.y_m, h / 2, fp.landmark_id)
    fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
              for i, n in enumerate("xyz")]
    fields.append(PackedElementField(name="id", offset=12, type=PackedElementField.UINT32))
    cloud = PointCloud(timestamp=stamp(t_ns), frame_id=MAP_FRAME, point_stride=16,
                       fields=fields, data=bytes(data))
    cloud.pose.orientation.w = 1.0
    return SceneUpdate(entities=entities), cloud


def parse_landmarks(scene: Any) -> dict[int, LandmarkTruth]:
    """The landmarks of a ``/groundtruth/landmarks`` SceneUpdate written by
    :func:`landmarks_messages` (entities without the metadata are skipped)."""
    out: dict[int, LandmarkTruth] = {}
    for e in scene.entities:
        m = _meta(e.metadata)
        if "landmark_id" not in m:
            continue
        lid = int(m["landmark_id"])
        out[lid] = LandmarkTruth(lid, m.get("kind", "marker"), float(m["x_m"]), float(m["y_m"]),
                                 int(m["marker_id"]) if "marker_id" in m else None,
                                 m.get("dictionary"), m.get("colour", ""))
    return out


def detections_message(t_ns: int, rendered: Any, landmark_ids: Sequence[int],
                       view: Any | None = None) -> ImageAnnotations:
    """``/groundtruth/detections`` for one :class:`hil_mocks.render.RenderedFrame`;
    ``landmark_ids[i]`` is the landmark id of the world's post ``i``; ``view`` (a
    :class:`hil_mocks.sim.camera.FrameTruth`) puts what the frame was rendered from in the
    message's ``metadata``: ``x_m``, ``y_m``, ``theta_rad`` (the robot), ``pan_rad``,
    ``tilt_rad``, ``zoom`` (the head), exact (``repr``)."""
    ts = stamp(t_ns)
    points, texts = [], []
    for m in rendered.markers:
        lid = landmark_ids[m.post_index]
        corners = [Point2(x=float(x), y=float(y)) for x, y in m.corners_px]
        rng = float(math.sqrt(float((m.centre_cam_m ** 2).sum())))
        points.append(PointsAnnotation(
            timestamp=ts, type=PointsAnnotation.LINE_LOOP, points=corners,
            outline_color=MARKER_COLOR, thickness=2.0,
            metadata=_kv({"kind": "marker", "landmark_id": lid, "marker_id": m.marker_id,
                          "dictionary": m.dictionary, "inside": int(m.inside),
                          "occluded": int(m.occluded), "side_px": f"{m.side_px:.2f}",
                          "range_m": f"{rng:.4f}"})))
        texts.append(TextAnnotation(timestamp=ts, position=corners[0],
                                    text=f"{m.marker_id}", font_size=14.0,
                                    text_color=MARKER_COLOR))
    for p in rendered.posts:
        lid = landmark_ids[p.post_index]
        x0, y0, x1, y1 = (float(v) for v in p.bbox_px)
        box = [Point2(x=x0, y=y0), Point2(x=x1, y=y0), Point2(x=x1, y=y1), Point2(x=x0, y=y1)]
        points.append(PointsAnnotation(
            timestamp=ts, type=PointsAnnotation.LINE_LOOP, points=box, outline_color=POST_COLOR,
            thickness=1.0, metadata=_kv({"kind": "post", "landmark_id": lid,
                                         "occluded": int(p.occluded)})))
        texts.append(TextAnnotation(timestamp=ts, position=Point2(x=x0, y=y1), text=f"L{lid}",
                                    font_size=12.0, text_color=POST_COLOR))
    meta = {}
    if view is not None:
        meta = {"x_m": view.pose.x_m, "y_m": view.pose.y_m, "theta_rad": view.pose.theta_rad,
                "pan_rad": view.pan_rad, "tilt_rad": view.tilt_rad, "zoom": view.zoom_ratio}
    return ImageAnnotations(points=points, texts=texts,
                            metadata=_kv({k: repr(float(v)) for k, v in meta.items()}))


def detections_view(msg: Any) -> dict[str, float]:
    """The ``metadata`` of a ``/groundtruth/detections`` message as numbers (see
    :func:`detections_message`)."""
    return {k: float(v) for k, v in _meta(msg.metadata).items()}


@fast_init
@dataclass(frozen=True, slots=True)
class DrawnMarker:
    landmark_id: int
    marker_id: int
    dictionary: str
    corners_px: tuple[tuple[float, float], ...]
    inside: bool
    occluded: bool


@fast_init
@dataclass(frozen=True, slots=True)
class DrawnPost:
    landmark_id: int
    bbox_px: tuple[float, float, float, float]
    occluded: bool


def parse_detections(msg: Any) -> tuple[list[DrawnMarker], list[DrawnPost]]:
    """What :func:`detections_message` wrote (annotations without its metadata skipped)."""
    markers, posts = [], []
    for a in msg.points:  # (once per frame and drawn object: list comprehensions, one lookup)
        m = {p.key: p.value for p in a.metadata}
        kind = m.get("kind")
        if kind == "marker":
            markers.append(DrawnMarker(int(m["landmark_id"]), int(m["marker_id"]),
                                       m["dictionary"], tuple([(p.x, p.y) for p in a.points]),
                                       m.get("inside") == "1", m.get("occluded") == "1"))
        elif kind == "post":
            points = a.points
            if len(points) == 4:
                xs, ys = [p.x for p in points], [p.y for p in points]
                posts.append(DrawnPost(int(m["landmark_id"]),
                                       (min(xs), min(ys), max(xs), max(ys)),
                                       m.get("occluded") == "1"))
    return markers, posts
