"""The marker extractor's fast array code equals its plain transcription (reference_perception.py,
the code of 27f46b3) bit for bit: edge-line refinement, the corner structures, the poses and
the landmark points, on rendered scenes of 1-4 markers with corners perturbed from nothing to
beyond the refinement's shift limit, markers on a blank patch (refinement fails), and pinhole
and distorted lenses; and the robot-frame observations."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from perception import refine
from perception.camera import CameraModel
from perception.detection import Detection
from perception.markers import MarkerPose, estimate_marker_poses, landmark_point
from perception.robot_frame import HeadMount, to_robot_frame
from tests.perception import reference_perception as ref

W, H = 320, 240
K = np.array([[300.0, 0.0, 159.5], [0.0, 302.0, 119.5], [0.0, 0.0, 1.0]])
LENSES = {
    "pinhole": CameraModel(K, [], W, H),
    "plumb_bob": CameraModel(K, [0.0995485, -0.206384, 0.00754589, 0.00336531, 0.0], W, H),
}
_MARKER = cv2.aruco.generateImageMarker(
    cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), 7, 80, borderBits=1)


def _same(a: object, b: object) -> bool:
    """Equal bytes, shape and dtype (NaN where the other has NaN, -0.0 where it has -0.0)."""
    x, y = np.asarray(a), np.asarray(b)
    return x.shape == y.shape and x.dtype == y.dtype and x.tobytes() == y.tobytes()


def _same_pose(a: MarkerPose | None, b: MarkerPose | None) -> bool:
    if a is None or b is None:
        return a is b
    return (_same(a.rvec, b.rvec) and _same(a.tvec, b.tvec) and _same(a.cov_pose, b.cov_pose)
            and _same(a.reprojection_error_px, b.reprojection_error_px)
            and _same(a.alt_probability, b.alt_probability)
            and (a.alt_rvec is None) == (b.alt_rvec is None)
            and (a.alt_rvec is None or (_same(a.alt_rvec, b.alt_rvec)
                                        and _same(a.alt_tvec, b.alt_tvec))))


@st.composite
def scenes(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, CameraModel]:
    """A grey frame with 1-4 warped markers (one may be left out: its corners lie on a blank
    patch) and their corners, perturbed as an integer detector or worse would give them."""
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    img = np.full((H, W), 200, np.uint8)
    n = draw(st.integers(1, 4))
    corners = []
    for k in range(n):
        cx, cy = 40 + 80 * (k % 4) + rng.uniform(-8, 8), rng.uniform(50, H - 50)
        side = rng.uniform(10, 60)
        a = rng.uniform(-0.6, 0.6)
        sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * side / 2
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        quad = sq @ rot.T * [1.0, rng.uniform(0.6, 1.0)] + [cx, cy]
        quad += rng.normal(0, side * 0.04, (4, 2))  # perspective-like skew
        src = np.array([[0, 0], [80, 0], [80, 80], [0, 80]], np.float32) - 0.5
        hom = cv2.getPerspectiveTransform(src, quad.astype(np.float32))
        if not draw(st.booleans()) or k:  # the first marker may be left out (blank patch)
            warped = cv2.warpPerspective(_MARKER, hom, (W, H), flags=cv2.INTER_LINEAR,
                                         borderValue=255)
            mask = cv2.warpPerspective(np.full((80, 80), 255, np.uint8), hom, (W, H))
            img = np.where(mask > 0, warped, img)
        corners.append(quad)
    blur = draw(st.sampled_from([0.0, 0.7, 1.2]))
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = np.clip(img + rng.normal(0, draw(st.sampled_from([0.0, 2.0, 6.0])), img.shape),
                  0, 255).astype(np.uint8)
    c = np.array(corners)
    scale = draw(st.sampled_from([0.0, 0.3, 1.0, 3.0, 8.0]))
    c = c + rng.normal(0, scale, c.shape)
    if draw(st.booleans()):
        c = np.round(c)
    return img, c, LENSES[draw(st.sampled_from(sorted(LENSES)))]


@given(scenes(), st.sampled_from([1, 2, 3]))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_refinement_equals_the_reference(scene: tuple, passes: int) -> None:
    gray, corners, cam = scene
    got = refine.refine_corners_lines(gray, corners, cam, 8, passes)
    want = ref.refine_corners_lines(gray, corners, cam, 8, passes)
    assert _same(got[0], want[0]) and _same(got[1], want[1])


@given(scenes(), st.sampled_from([0.0, 0.2]))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_structures_poses_and_points_equal_the_reference(scene: tuple, offset: float) -> None:
    gray, corners, cam = scene
    c, ok = ref.refine_corners_lines(gray, corners, cam, 8)
    s_got = refine.line_corner_covariances(c)
    s_want = ref.line_corner_covariances(c)
    assert _same(s_got, s_want)
    structures = [None, s_want]
    if ok.any() and not ok.all():  # as the extractor mixes them: identity where not refined
        mixed = np.tile(np.eye(8), (len(c), 1, 1))
        mixed[ok] = s_want[ok]
        structures.append(mixed)
    for s in structures:
        got = estimate_marker_poses(c, cam, 0.3, 0.3, s)
        want = ref.estimate_marker_poses(c, cam, 0.3, 0.3, s)
        assert len(got) == len(want)
        for a, b in zip(got, want):
            assert _same_pose(a, b)
            if a is not None and b is not None:
                for amb in (True, False):
                    pa, ca = landmark_point(a, offset, include_ambiguity=amb)
                    pb, cb = ref.landmark_point(b, offset, include_ambiguity=amb)
                    assert _same(pa, pb) and _same(ca, cb)


@given(st.integers(0, 2**31 - 1), st.integers(1, 6), st.sampled_from([0.0, 0.3, 3.0]))
@settings(max_examples=200, deadline=None)
def test_line_fit_equals_the_reference(seed: int, edges: int, outlier_px: float) -> None:
    """_fit_lines with some points left out and outliers (refit or not) on random edges."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 0.1, refine.PROFILES)
    a = rng.uniform(-math.pi, math.pi, edges)
    p = np.stack([np.column_stack([x0 + t * math.cos(ai), y0 + t * math.sin(ai)])
                  for ai, x0, y0 in zip(a, rng.normal(0, 0.3, edges), rng.normal(0, 0.3, edges))])
    p += rng.normal(0, 0.1 / 300, p.shape)
    p[rng.random(p.shape[:2]) < 0.1] += outlier_px / 300
    valid = rng.random(p.shape[:2]) < 0.85
    p = p.reshape(1, edges, refine.PROFILES, 2)
    valid = valid.reshape(1, edges, refine.PROFILES)
    got = refine._fit_lines(p, valid, 300.0)
    want = ref._fit_lines(p, valid, 300.0)
    assert all(_same(x, y) for x, y in zip(got, want))


@given(scenes())
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_a_later_pass_failing_keeps_the_earlier_result(scene: tuple) -> None:
    """The passes' combination when a later pass refuses some markers that the first refined
    (rare on real frames: forced here by refusing the first marker in every later pass)."""
    gray, corners, cam = scene

    def refusing(once):  # type: ignore[no-untyped-def]
        calls = []

        def wrapped(g, c, origin, camera, modules):  # type: ignore[no-untyped-def]
            out, ok = once(g, c, origin, camera, modules)
            calls.append(1)
            if len(calls) > 1 and len(ok):
                ok = ok.copy()
                ok[0] = False
            return out, ok
        return wrapped

    mp = pytest.MonkeyPatch()
    with mp.context() as m:
        m.setattr(refine, "_refine_once", refusing(refine._refine_once))
        got = refine.refine_corners_lines(gray, corners, cam, 8, 3)
        m.setattr(ref, "_refine_once", refusing(ref._refine_once))
        want = ref.refine_corners_lines(gray, corners, cam, 8, 3)
    assert _same(got[0], want[0]) and _same(got[1], want[1])


def test_no_markers() -> None:
    gray = np.zeros((H, W), np.uint8)
    got = refine.refine_corners_lines(gray, np.zeros((0, 4, 2)), LENSES["pinhole"], 8)
    want = ref.refine_corners_lines(gray, np.zeros((0, 4, 2)), LENSES["pinhole"], 8)
    assert _same(got[0], want[0]) and _same(got[1], want[1])
    assert estimate_marker_poses(np.zeros((0, 4, 2)), LENSES["pinhole"], 0.3, 0.3) == []


finite = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)


@given(st.lists(st.tuples(st.tuples(finite, finite, finite), st.integers(0, 2**31 - 1),
                          st.sampled_from(["ok", "nan", "on_axis"])), max_size=5),
       finite, st.floats(-1.0, 1.0), st.sampled_from([0.0, 0.01, 0.3]),
       st.sampled_from([0.0, 0.02]),
       st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 2), st.floats(-3, 3),
                 st.floats(-0.5, 0.5)))
@settings(max_examples=300, deadline=None)
def test_robot_frame_equals_the_reference(dets: list, pan: float, tilt: float, pan_std: float,
                                          tilt_std: float, mount_xyzyt: tuple) -> None:
    """to_robot_frame: points, covariances (with and without the pan's and tilt's
    uncertainty), skipped non-finite points and points on the pan axis."""
    mount = HeadMount(*mount_xyzyt)
    detections = []
    for (x, y, z), seed, kind in dets:
        a = np.random.default_rng(seed).normal(size=(3, 3))
        point = np.array([x, y, z])
        if kind == "nan":
            point[seed % 3] = np.nan
        elif kind == "on_axis":  # straight above or below the pan axis: skipped
            R = mount.head_rotation(pan, tilt)
            point = R.T @ (np.array([0.0, 0.0, z]) - mount.translation_m)
        detections.append(Detection("marker", "DICT_6X6_250", seed % 50, point, a @ a.T,
                                    np.zeros((4, 2)), 20.0))
    got = to_robot_frame(detections, pan, tilt, mount, pan_std_rad=pan_std,
                         tilt_std_rad=tilt_std)
    want = ref.to_robot_frame(detections, pan, tilt, mount, pan_std_rad=pan_std,
                              tilt_std_rad=tilt_std)
    assert len(got) == len(want)
    for a, b in zip(got, want):
        assert _same(a.range_m, b.range_m) and _same(a.bearing_rad, b.bearing_rad)
        assert _same(a.covariance, b.covariance) and _same(a.point_robot_m, b.point_robot_m)
        assert (a.label, a.true_id, a.kind, a.detection) == (b.label, b.true_id, b.kind,
                                                             b.detection)


@given(st.tuples(finite, finite, finite))
def test_range_is_the_detections(point: tuple) -> None:
    from perception.detection import polar_camera
    from perception.markers import _range

    p = np.array(point)
    assert _same(_range(p), polar_camera(p)[0])


@given(st.integers(0, 2**31 - 1), st.sampled_from(sorted(LENSES)),
       st.sampled_from([0.0, 0.12]), st.sampled_from([0.0, 0.01, 0.05]))
@settings(max_examples=200, deadline=None)
def test_blob_point_equals_the_reference(seed: int, lens: str, offset: float,
                                         range_frac: float) -> None:
    """BlobExtractor._blob's point and covariance (the point's norm as sqrt(p . p)) equal the
    reference's (np.linalg.norm) on random upright boxes, with and without the axis offset
    and the range floor."""
    from perception.blobs import BlobExtractor, BlobSettings

    rng = np.random.default_rng(seed)
    cam = LENSES[lens]
    s = BlobSettings(axis_offset_m=offset, range_sigma_frac=range_frac)
    ex = BlobExtractor(cam, s)
    x0, y0 = int(rng.integers(0, W - 30)), int(rng.integers(0, H - 60))
    w, h = int(rng.integers(1, 30)), int(rng.integers(1, 60))
    cnt = np.array([[x0, y0], [x0 + w - 1, y0], [x0 + w - 1, y0 + h - 1], [x0, y0 + h - 1]],
                   np.int32).reshape(-1, 1, 2)
    height = float(rng.uniform(0.3, 2.0))
    det, reason = ex._blob(cnt, float(cv2.contourArea(cnt)), "yellow", height, cam)
    want = ref.blob_point(s, cnt.reshape(-1, 2).astype(np.float64), w, h, cam, height)
    if want is None:
        assert reason == "degenerate"
        return
    assert reason != "degenerate"
    assert _same(det.point_cam_m, want[0]) and _same(det.cov_cam_m2, want[1])


def _square_corners(cam: CameraModel, x: float, z: float, side: float) -> np.ndarray:
    h = side / 2
    pts = np.array([[x - h, -h, z], [x + h, -h, z + 0.01], [x + h, h, z], [x - h, h, z - 0.01]])
    return cam.project(pts)


@pytest.mark.parametrize("lens", sorted(LENSES))
def test_poses_with_a_singular_structure_or_a_degenerate_marker(lens: str) -> None:
    """The branches the scenes seldom reach, against the reference: a marker whose corner
    structure is singular (left out of the fit), a marker of corners 1e-9 px apart (its
    information matrix is not well conditioned), both beside a good marker."""
    cam = LENSES[lens]
    good = _square_corners(cam, -0.3, 2.0, 0.3)
    tiny = _square_corners(cam, 0.3, 2.0, 1e-12)
    for corners, structures, posed in (
        (np.stack([good, good + 3.0]), np.stack([np.zeros((8, 8)), np.eye(8)]), [1]),
        (np.stack([good, tiny]), None, [0]),
        (np.stack([tiny, good, good + 2.0]), np.stack([np.eye(8)] * 3), [1, 2]),
    ):
        got = estimate_marker_poses(corners, cam, 0.3, 0.3, structures)
        want = ref.estimate_marker_poses(corners, cam, 0.3, 0.3, structures)
        assert len(got) == len(want)
        assert all(_same_pose(a, b) for a, b in zip(got, want))
        assert [i for i, p in enumerate(got) if p is not None] == posed


@given(st.lists(st.tuples(finite, finite), min_size=4, max_size=4), st.integers(1, 4),
       st.integers(0, 2**31 - 1))
def test_structure_sides_are_the_extractors_sides(quad: list, n: int, seed: int) -> None:
    """The side lengths line_corner_covariances_and_sides returns are the numbers the
    extractor's own side formula gives (its mean is Detection.size_px), bit for bit."""
    from perception.markers import _NEXT

    rng = np.random.default_rng(seed)
    c = np.array(quad, dtype=np.float64)[None] + rng.normal(0, 5, (n, 4, 2))
    cov, sides = refine.line_corner_covariances_and_sides(c)
    want = np.sqrt(((c - c[:, _NEXT]) ** 2).sum(axis=2))
    assert _same(sides, want) and _same(sides.mean(axis=1), want.mean(axis=1))
    assert _same(cov, ref.line_corner_covariances(c))


def test_structures_of_axis_aligned_squares_keep_the_references_zeros() -> None:
    """Squares with edges along the axes, in all four turns and mirrored (exact zeros of both
    signs in the corners' intersection coefficients): the structures equal the reference's
    bytes; the entries written from edge e1 and from edge e2 are disjoint (so writing 0 + x
    is the reference's +=)."""
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    quads = [np.roll(sq, k, axis=0) * [sx, 1.0] + [40.0, 30.0]
             for k in range(4) for sx in (1.0, -1.0)]
    c = np.stack(quads)
    assert _same(refine.line_corner_covariances(c), ref.line_corner_covariances(c))
    e1 = set(refine._M_E1.tolist() + refine._M_E1_4.tolist())
    assert not e1 & set(refine._M_E2.tolist() + refine._M_E2_4.tolist())
