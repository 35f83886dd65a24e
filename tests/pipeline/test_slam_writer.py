"""``hil.slam_mcap.SlamRunWriter``'s map and path: kept messages appended to, written as
messages built afresh would be."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.slam_mcap import SlamRunWriter, nis_bounds
from logs import Recorder, read_messages
from slam.evaluation.consistency import nis_bounds as slam_nis_bounds

T0 = 1_700_000_000_000_000_000


def test_every_map_and_path_message_holds_the_path_so_far(tmp_path: Path) -> None:
    out = tmp_path / "w.mcap"
    poses = [(0.1 * k, 0.02 * k * k, 0.05 * k) for k in range(40)]
    with Recorder(out, mode="offline") as rec:
        w = SlamRunWriter(rec, "lsda", points=True, map_period_ns=300_000_000,
                          path_min_step_m=0.05)
        for k, pose in enumerate(poses):
            w.write_scan(T0 + k * 100_000_000, est_pose=np.array(pose), pose_cov=np.eye(3),
                         landmarks_xy=np.array([[1.0, 2.0 + k]]),
                         landmark_covs=np.eye(2)[None] * (1 + k), true_pose=None,
                         z=np.zeros((0, 2)), noise_cov=np.zeros((0, 2, 2)), true_ids=None,
                         pairs=[], new=[], discarded=[], joint_nis=math.nan, fallbacks=[])
        # a path cut back (by another user of the writer) is built again, not appended to
        w.path_xy, w.path_theta = w.path_xy[:3], w.path_theta[:3]
        w.write_map(T0 + 50 * 100_000_000, np.zeros((0, 2)), np.zeros((0, 2, 2)))
    maps = [(r.log_time_ns, SceneUpdate.FromString(r.data))
            for r in read_messages([out], topics=["/slam/map"])]
    paths = [(r.log_time_ns, PosesInFrame.FromString(r.data))
             for r in read_messages([out], topics=["/slam/path"])]
    assert len(maps) == len(paths) == 15
    kept: list[tuple[float, float, float]] = []
    for k, pose in enumerate(poses):
        if not kept or math.hypot(pose[0] - kept[-1][0], pose[1] - kept[-1][1]) >= 0.05:
            kept.append(pose)
        t = T0 + k * 100_000_000
        for (tm, m), (tp, p) in zip(maps, paths):
            if tm == t:
                e = m.entities[0]
                assert e.timestamp.ToNanoseconds() == t == tp
                assert [(q.x, q.y) for q in e.lines[0].points] == [(x, y) for x, y, _ in kept]
                got = [(q.position.x, q.position.y, 2 * math.atan2(q.orientation.z,
                        q.orientation.w)) for q in p.poses]
                assert np.allclose(got, kept, atol=1e-12, rtol=0)
                assert len(e.spheres) == 1 and e.spheres[0].pose.position.y == 2.0 + k
    last = maps[-1][1].entities[0]
    assert len(last.lines[0].points) == 3 and len(last.spheres) == 0
    assert len(paths[-1][1].poses) == 3


def test_nis_bounds_are_the_slam_modules() -> None:
    for dof in (1, 2, 4, 10):
        for gate in (None, 9.21):
            lo, hi = slam_nis_bounds(dof, gate=gate)
            assert nis_bounds(dof, gate) == (float(lo), float(hi))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 10**9), max_size=12), st.integers(-10**8, 2 * 10**9))
def test_the_true_pose_at_a_decision_is_associate_by_times_pick(
        stamps: list[int], t_ns: int) -> None:
    """SlamStage._true_pose_at (bisection over the truth's stamps) picks the pose that
    slam.evaluation.trajectory.associate_by_time picks, or none when it finds none."""
    from hil.pipeline.slam_stage import SlamStage
    from slam.evaluation.trajectory import DEFAULT_MAX_DIFF_NS, Trajectory, associate_by_time

    ref = np.array(sorted(stamps), dtype=np.int64)
    poses = np.arange(3 * ref.size, dtype=float).reshape(-1, 3)
    stage = object.__new__(SlamStage)  # only the truth and its stamp cache are read
    stage.truth, stage._truth_ns = Trajectory(ref, poses), None
    got = stage._true_pose_at(t_ns)
    i_est, i_ref = associate_by_time(np.array([t_ns]), ref, DEFAULT_MAX_DIFF_NS)
    if i_est.size == 0:
        assert got is None
    else:
        assert got is not None and np.array_equal(got, poses[int(i_ref[0])])


_COORD = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([0.0, -0.0, 1e-300]))


def _spheres_built_apart(xy: np.ndarray, covs: np.ndarray, color: Any) -> list[Any]:
    """The map's spheres as the writer built them before (one batched eigen-decomposition,
    then each SpherePrimitive made apart): the reference of the in-place fill."""
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    if len(xy) == 0:
        return []
    vals, vecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    vals = np.clip(vals, 1e-12, None)
    out = []
    for j in range(len(xy)):
        angle = math.atan2(vecs[j, 1, 1], vecs[j, 0, 1])
        major, minor = 4.0 * math.sqrt(vals[j, 1]), 4.0 * math.sqrt(vals[j, 0])
        pose = Pose(position=Vector3(x=float(xy[j, 0]), y=float(xy[j, 1]), z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=math.sin(angle / 2),
                                           w=math.cos(angle / 2)))
        out.append(SpherePrimitive(pose=pose, size=Vector3(x=major, y=minor, z=0.05),
                                   color=color))
    return out


def _spheres_filled_in_place(spheres: Any, xy: np.ndarray, covs: np.ndarray, color: Any,
                             n_sigma: float = 2.0) -> None:
    """The map's spheres filled field by field into the repeated field ``spheres``, as the
    writer did before (the reference of ellipse_spheres_bytes)."""
    if len(xy) == 0:
        return
    covs = np.asarray(covs, dtype=float)
    vals, vecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    vals = np.clip(vals, 1e-12, None)
    two_n = 2 * n_sigma
    for (x, y), (v_minor, v_major), ((_, e01), (_, e11)) in zip(
            np.asarray(xy, dtype=float).tolist(), vals.tolist(), vecs.tolist()):
        angle = math.atan2(e11, e01)
        s = spheres.add()
        position, orientation, size = s.pose.position, s.pose.orientation, s.size
        position.x, position.y, position.z = x, y, 0.0
        orientation.x, orientation.y = 0.0, 0.0
        orientation.z, orientation.w = math.sin(angle / 2), math.cos(angle / 2)
        size.x, size.y, size.z = two_n * math.sqrt(v_major), two_n * math.sqrt(v_minor), 0.05
        s.color.CopyFrom(color)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(_COORD, _COORD, st.floats(0.0, 10.0), st.floats(-1.0, 1.0),
                          st.floats(0.0, 10.0)), max_size=8))
def test_map_spheres_as_wire_bytes_are_the_spheres_built_apart(
        rows: list[tuple[float, float, float, float, float]]) -> None:
    """ellipse_spheres_bytes (the writer's map spheres) writes the bytes of the spheres
    built apart and copied in, as the writer did at first, zeros and signed zeros
    included."""
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

    from hil.slam_mcap import ESTIMATE_COLOR, ellipse_spheres_bytes

    xy = np.array([(x, y) for x, y, *_ in rows], dtype=float).reshape(-1, 2)
    covs = np.array([[[a, b * math.sqrt(a * d)], [b * math.sqrt(a * d), d]]
                     for _, _, a, b, d in rows], dtype=float).reshape(-1, 2, 2)
    built = SceneEntity(id="estimate", spheres=_spheres_built_apart(xy, covs, ESTIMATE_COLOR))
    merged = SceneEntity(id="estimate")
    merged.MergeFromString(ellipse_spheres_bytes(xy, covs, ESTIMATE_COLOR))
    assert merged.SerializeToString() == built.SerializeToString()


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(_COORD, _COORD, st.floats(0.0, 10.0), st.floats(-1.0, 1.0),
                          st.floats(0.0, 10.0)), max_size=8),
       st.sampled_from(["estimate", "truth"]), st.integers(0, 3))
def test_map_spheres_as_wire_bytes_are_the_spheres_filled_in_place(
        rows: list[tuple[float, float, float, float, float]], colour: str,
        before: int) -> None:
    """ellipse_spheres_bytes merged into the entity (the writer's map) serializes as the
    spheres filled in place field by field: zeros, signed zeros, either colour, after spheres
    already there."""
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

    from hil.slam_mcap import ESTIMATE_COLOR, TRUTH_COLOR, ellipse_spheres_bytes

    color = ESTIMATE_COLOR if colour == "estimate" else TRUTH_COLOR
    xy = np.array([(x, y) for x, y, *_ in rows], dtype=float).reshape(-1, 2)
    covs = np.array([[[a, b * math.sqrt(a * d)], [b * math.sqrt(a * d), d]]
                     for _, _, a, b, d in rows], dtype=float).reshape(-1, 2, 2)
    filled, merged = SceneEntity(id="estimate"), SceneEntity(id="estimate")
    for e in (filled, merged):
        _spheres_filled_in_place(e.spheres, xy[:before], covs[:before], ESTIMATE_COLOR)
    _spheres_filled_in_place(filled.spheres, xy, covs, color)
    merged.MergeFromString(ellipse_spheres_bytes(xy, covs, color))
    assert merged.SerializeToString() == filled.SerializeToString()
    assert len(merged.spheres) == min(before, len(rows)) + len(rows)


def _detections_built_apart(t_ns: int, pixels: list[np.ndarray],
                            outcome: list[tuple[str, int | None]],
                            true_ids: list[int] | None) -> bytes:
    """write_detections' message as it was built (each part apart, then copied in): the
    reference of the in-place version."""
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
    from foxglove_schemas_protobuf.Point2_pb2 import Point2
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
    from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
    from google.protobuf.timestamp_pb2 import Timestamp

    from hil.slam_mcap import DETECTION_COLORS

    ts = Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)
    points, texts = [], []
    for i, (px, (what, lid)) in enumerate(zip(pixels, outcome)):
        colour = DETECTION_COLORS[what]
        pts = [Point2(x=float(u), y=float(v)) for u, v in np.asarray(px).reshape(-1, 2)]
        meta = [KeyValuePair(key="observation", value=str(i)),
                KeyValuePair(key="decision", value=what),
                KeyValuePair(key="landmark_id", value="" if lid is None else str(lid))]
        label = {"paired": f"L{lid}", "new": f"new L{lid}", "discarded": "discarded",
                 "left out": "moving"}[what]
        if true_ids is not None:
            meta.append(KeyValuePair(key="true_id", value=str(true_ids[i])))
            label += f" (true {true_ids[i]})"
        points.append(PointsAnnotation(timestamp=ts, type=PointsAnnotation.LINE_LOOP,
                                       points=pts, outline_color=colour, thickness=3.0,
                                       metadata=meta))
        if pts:
            texts.append(TextAnnotation(timestamp=ts, position=pts[0], text=label,
                                        font_size=14.0, text_color=colour))
    return ImageAnnotations(points=points, texts=texts).SerializeToString()


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.sampled_from(["paired", "new", "discarded",
                                                               "left out"]),
                          st.one_of(st.none(), st.integers(0, 99)), st.integers(-1, 99)),
                max_size=6),
       st.booleans(), st.booleans(), st.integers(0, 2 * 10**9), st.integers(0, 2**32 - 1))
def test_detections_filled_in_place_are_the_message_built_apart(
        rows: list[tuple[int, str, int | None, int]], with_ids: bool, float32: bool,
        t_ns: int, seed: int) -> None:
    from hil.slam_mcap import detection_annotations

    rng = np.random.default_rng(seed)
    pixels = [rng.uniform(-1.0, 640.0, (k, 2)).round(int(rng.integers(0, 3)))
              .astype(np.float32 if float32 else float) for k, *_ in rows]
    if pixels and pixels[0].size:
        pixels[0][0] = 0.0  # a corner at the origin: its point is still written
    outcome = [(what, lid) for _, what, lid, _ in rows]
    ids = [t for *_, t in rows] if with_ids else None
    got = detection_annotations(t_ns, pixels, outcome, ids).SerializeToString()
    assert got == _detections_built_apart(t_ns, pixels, outcome, ids)


_ANY_COORD = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                       st.sampled_from([0.0, -0.0, 1e-300]))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2**63 - 1), _ANY_COORD, _ANY_COORD, _ANY_COORD),
                min_size=1, max_size=4))
def test_pose_and_transform_refilled_in_place_are_the_messages_built_apart(
        scans: list[tuple[int, float, float, float]]) -> None:
    """The per-scan /slam/pose, /groundtruth/pose and /tf messages, refilled in one kept
    message each, serialize as the messages built afresh (zeros, -0.0, huge values; a scan
    after another)."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    from hil.slam_mcap import (
        MAP_FRAME,
        _map_transform,
        _map_transform_at,
        _pose,
        _pose_in_frame,
        _pose_in_frame_at,
        _stamp,
        _yaw,
    )

    pose_msg, tf_msg = _pose_in_frame(), _map_transform()
    for t_ns, x, y, th in scans:
        apart = PoseInFrame(timestamp=_stamp(t_ns), frame_id=MAP_FRAME, pose=_pose(x, y, th))
        assert (_pose_in_frame_at(pose_msg, t_ns, x, y, th).SerializeToString()
                == apart.SerializeToString())
        tf = FrameTransform(timestamp=_stamp(t_ns), parent_frame_id=MAP_FRAME,
                            child_frame_id="base_link", translation=Vector3(x=x, y=y, z=0.0),
                            rotation=_yaw(th))
        assert (_map_transform_at(tf_msg, t_ns, x, y, th).SerializeToString()
                == FrameTransforms(transforms=[tf]).SerializeToString())


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**12), st.one_of(st.none(), st.tuples(
    st.floats(0.0, 1e6), st.integers(1, 4)))), min_size=1, max_size=40))
def test_nis_window_sum_is_the_sum_of_the_window_list(
        tmp_path_factory: Any, steps: list[tuple[int, tuple[float, int] | None]]) -> None:
    """/slam/nis's windowed NIS per dof: the sum of the kept values is the sum of the list
    of the window's values in order (bit for bit), through every slide of the window."""
    from slam.ekf import UpdateInnovation

    out = tmp_path_factory.mktemp("nis") / "n.mcap"
    t = 0
    kept: list[tuple[int, float, int]] = []
    expected: list[float | None] = []
    with Recorder(out, mode="offline") as rec:
        w = SlamRunWriter(rec, "lsda")
        for gap, upd in steps:
            t += gap
            stats = None
            if upd is not None:
                nis, k = upd
                stats = UpdateInnovation(nu=np.zeros(2 * k), S=np.eye(2 * k), nis=nis)
                kept.append((t, nis, 2 * k))
            kept = [e for e in kept if e[0] > t - round(10.0 * 1e9)]
            dof = sum(d for *_, d in kept)
            expected.append(sum([v for _, v, _ in kept]) / dof if dof else None)
            w.write_nis(t, stats, list(range(upd[1])) if upd is not None else [])
    from logs.schemas import CODEC

    got = [CODEC.decode("hil.SlamNis", r.data).window_nis_per_dof
           for r in read_messages([out], topics=["/slam/nis"])]
    assert got == expected


def _landmark_cloud_built_apart(t_ns: int, xy: np.ndarray, ids: list[int],
                                z_m: float = 0.0) -> bytes:
    """The landmark cloud built field by field, as the writer did before."""
    import struct

    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    from hil.slam_mcap import MAP_FRAME, _stamp

    data = b"".join(struct.pack("<fffI", float(x), float(y), z_m, int(i) & 0xFFFFFFFF)
                    for (x, y), i in zip(np.asarray(xy).reshape(-1, 2), ids))
    fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
              for i, n in enumerate("xyz")]
    fields.append(PackedElementField(name="id", offset=12, type=PackedElementField.UINT32))
    cloud = PointCloud(timestamp=_stamp(t_ns), frame_id=MAP_FRAME, point_stride=16,
                       fields=fields, data=data)
    cloud.pose.orientation.w = 1.0
    return cloud.SerializeToString()


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(_COORD, _COORD, st.integers(-2**40, 2**40)), max_size=8),
       st.integers(0, 2**63 - 1), st.integers(0, 2), st.sampled_from([0.0, -0.0, 1.5]))
def test_landmark_cloud_from_its_prototype_is_the_cloud_built_apart(
        rows: list[tuple[float, float, int]], t_ns: int, extra_ids: int, z_m: float) -> None:
    """landmark_cloud (the shared fields copied from one prototype, the points packed by one
    struct) serializes as the cloud built field by field: float32 rounding, signed zeros,
    ids wrapped to 32 bits, more ids than points."""
    from hil.slam_mcap import landmark_cloud

    xy = np.array([(x, y) for x, y, _ in rows], dtype=float).reshape(-1, 2)
    ids = [i for *_, i in rows] + list(range(extra_ids))
    got = landmark_cloud(t_ns, xy, ids, z_m).SerializeToString()
    assert got == _landmark_cloud_built_apart(t_ns, xy, ids, z_m)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.lists(st.tuples(_ANY_COORD, _ANY_COORD), max_size=5),
                          st.sampled_from(["paired", "new", "discarded", "left out"]),
                          st.one_of(st.none(), st.integers(0, 10**6)),
                          st.integers(-10**6, 10**6)), max_size=5),
       st.booleans(), st.integers(0, 2**63 - 1))
def test_detections_as_wire_bytes_hold_any_values(
        rows: list[tuple[list[tuple[float, float]], str, int | None, int]], with_ids: bool,
        t_ns: int) -> None:
    """detection_annotations (every field written as wire bytes, parsed at once) serializes
    as the message built field by field for any pixel values (signed zeros, huge ones, empty
    outlines), ids and stamps (varints of every length)."""
    from hil.slam_mcap import detection_annotations

    pixels = [np.array(pts, dtype=float).reshape(-1, 2) for pts, *_ in rows]
    outcome = [(what, lid) for _, what, lid, _ in rows]
    ids = [t for *_, t in rows] if with_ids else None
    got = detection_annotations(t_ns, pixels, outcome, ids).SerializeToString()
    assert got == _detections_built_apart(t_ns, pixels, outcome, ids)


def _scans(w: SlamRunWriter, lazy: bool, asked: list[int]) -> None:
    """40 scans, 100 ms apart, whose map (one landmark per scan so far) is given as arrays or
    by ``map_of`` (each call recorded in ``asked``)."""
    for k in range(40):
        xy = np.array([[1.0 + j, 2.0 * j - k] for j in range(k + 1)])
        covs = np.eye(2)[None] * (1.0 + np.arange(k + 1.0))[:, None, None]
        ids = [10 + j for j in range(k + 1)]
        scan: dict[str, Any] = dict(
            est_pose=np.array([0.1 * k, 0.01 * k, 0.02 * k]), pose_cov=np.eye(3), true_pose=None,
            z=np.zeros((0, 2)), noise_cov=np.zeros((0, 2, 2)), true_ids=None, pairs=[], new=[],
            discarded=[], joint_nis=math.nan, fallbacks=[])
        if lazy:
            def map_of(xy: np.ndarray = xy, covs: np.ndarray = covs, ids: list[int] = ids,
                       k: int = k) -> tuple[np.ndarray, np.ndarray, list[int]]:
                asked.append(k)
                return xy, covs, ids

            w.write_scan(T0 + k * 100_000_000, map_of=map_of, **scan)
        else:
            w.write_scan(T0 + k * 100_000_000, landmarks_xy=xy, landmark_covs=covs,
                         landmark_ids=ids, **scan)


def test_a_map_given_by_map_of_is_asked_for_only_when_due(tmp_path: Path) -> None:
    """write_scan's map_of: the same bytes as the arrays given at every scan, called only at
    the scans whose map is written (every 300 ms of stamps here: 14 of 40)."""
    outs, asked = [], []
    for lazy in (False, True):
        out = tmp_path / f"w{lazy}.mcap"
        with Recorder(out, mode="offline") as rec:
            _scans(SlamRunWriter(rec, "lsda", points=True, map_period_ns=300_000_000), lazy,
                   asked)
        outs.append([(r.topic, r.log_time_ns, r.data) for r in read_messages([out])])
    assert outs[0] == outs[1]
    maps = [t for topic, t, _ in outs[1] if topic == "/slam/map"]
    assert asked == [(t - T0) // 100_000_000 for t in maps] == list(range(0, 40, 3))


def test_a_due_map_without_landmarks_is_a_type_error(tmp_path: Path) -> None:
    with Recorder(tmp_path / "w.mcap", mode="offline") as rec:
        w = SlamRunWriter(rec, "lsda")
        with pytest.raises(TypeError, match="map is due"):
            w.write_scan(T0, est_pose=np.zeros(3), pose_cov=np.eye(3), true_pose=None,
                         z=np.zeros((0, 2)), noise_cov=np.zeros((0, 2, 2)), true_ids=None,
                         pairs=[], new=[], discarded=[], joint_nis=math.nan, fallbacks=[])
