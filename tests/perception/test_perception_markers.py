"""Marker extraction: the real photos, detector parameter files, pose and covariance maths."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from perception.camera import CameraModel
from perception.detection import polar_camera, polar_camera_jacobian
from perception.errors import DetectorConfigError, FrameError
from perception.markers import (
    LEGACY_PARAM_KEYS,
    MarkerExtractor,
    MarkerSettings,
    estimate_marker_pose,
    estimate_marker_poses,
    landmark_point,
    load_detector_params,
    make_detector_parameters,
    marker_object_points,
    normalize_detections,
)
from perception.refine import (
    PROFILES,
    line_corner_covariance,
    line_corner_covariances,
    refine_corners_lines,
)

K = np.array([[628.158, 0.0, 324.099], [0.0, 628.156, 260.908], [0.0, 0.0, 1.0]])
D = np.array([0.0995485, -0.206384, 0.00754589, 0.00336531, 0.0])
CAM = CameraModel(K, D, 640, 480)


@pytest.fixture(scope="module")
def aruco_dir(third_party_data: Path) -> Path:
    return third_party_data / "images" / "aruco"


def _ids(extractor: MarkerExtractor, image: np.ndarray) -> list[int]:
    res = extractor.extract(image)
    return sorted(d.true_id for d in res.detections + tuple(g.detection for g in res.gated)
                  if d.true_id is not None)


# ---------------------------------------------------------------------- the real photos
@pytest.fixture(scope="module", params=["default", "opencv"])
def photo_extractor(request: pytest.FixtureRequest) -> MarkerExtractor:
    """Our defaults, and OpenCV's own (no corner refinement), as DATA.md counted with."""
    s = MarkerSettings(marker_side_m=0.05) if request.param == "default" else MarkerSettings(
        marker_side_m=0.05, refinement="none")
    return MarkerExtractor(CameraModel(K, D, 640, 480), s)


def test_singlemarkers_photo(aruco_dir: Path, photo_extractor: MarkerExtractor) -> None:
    img = cv2.imread(str(aruco_dir / "singlemarkersoriginal.jpg"))
    assert _ids(photo_extractor, img) == [23, 40, 62, 98, 124, 203]


@pytest.mark.parametrize("name", ["img_00.jpg", "img_01.jpg", "img_02.jpg", "img_03.jpg"])
def test_charuco_photos(aruco_dir: Path, photo_extractor: MarkerExtractor, name: str) -> None:
    img = cv2.imread(str(aruco_dir / name))
    assert _ids(photo_extractor, img) == list(range(17))


def test_occluded_board(aruco_dir: Path, photo_extractor: MarkerExtractor) -> None:
    img = cv2.imread(str(aruco_dir / "chocclusion_original.jpg"))
    assert len(_ids(photo_extractor, img)) == 13


@pytest.mark.parametrize("name", ["gboriginal.png", "diamondmarkers.png"])
def test_hard_cases_find_nothing(aruco_dir: Path, photo_extractor: MarkerExtractor,
                                 name: str) -> None:
    img = cv2.imread(str(aruco_dir / name))
    res = photo_extractor.extract(img)
    assert res.detections == () and res.gated == ()
    assert res.n_candidates_rejected > 0  # OpenCV saw quads and refused them: counted


def test_marker23_needs_a_white_border(aruco_dir: Path) -> None:
    img = cv2.imread(str(aruco_dir / "marker23.png"), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (200, 200)
    cam = CameraModel(np.array([[400.0, 0, 99.5], [0, 400.0, 99.5], [0, 0, 1]]), [], 200, 200)
    assert _ids(MarkerExtractor(cam), img) == []
    bordered = cv2.copyMakeBorder(img, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
    cam2 = CameraModel(np.array([[400.0, 0, 119.5], [0, 400.0, 119.5], [0, 0, 1]]), [], 240, 240)
    ex = MarkerExtractor(cam2, MarkerSettings(marker_side_m=0.1))
    res = ex.extract(bordered)
    assert [d.true_id for d in res.detections] == [23]
    # the black square spans pixels 20..219: its edges are at 19.5 and 219.5
    expect = np.array([[19.5, 19.5], [219.5, 19.5], [219.5, 219.5], [19.5, 219.5]])
    assert np.max(np.abs(res.detections[0].image_points_px - expect)) < 0.05


def test_photo_poses_are_consistent(aruco_dir: Path) -> None:
    """On the ChArUco photos (calibrated from them) every marker's pose reprojects within
    the gate, and the 17 marker centres of one board lie in one plane within their predicted
    covariance (the translation is what the landmark uses)."""
    cam = CameraModel.from_opencv_yaml(aruco_dir / "tutorial_camera_charuco.yml")
    ex = MarkerExtractor(cam, MarkerSettings(marker_side_m=0.02))
    for i in range(4):
        res = ex.extract(cv2.imread(str(aruco_dir / f"img_0{i}.jpg")))
        assert len(res.detections) == 17 and res.gated == ()
        assert max(d.reprojection_error_px for d in res.detections) < 1.0
        pts = np.array([d.point_cam_m for d in res.detections])
        centred = pts - pts.mean(axis=0)
        normal = np.linalg.svd(centred)[2][2]
        # off-plane residuals in units of the predicted standard deviation along the normal
        # (the default corner_sigma_px = 0.3 was measured on these photos): seen 0.45..1.19
        z = (centred @ normal) / np.sqrt([normal @ d.cov_cam_m2 @ normal
                                          for d in res.detections])
        assert np.abs(z).max() < 4.0
        assert 0.3 < float(np.sqrt(np.mean(z**2))) < 2.0


# ---------------------------------------------------------------------- parameters
def test_detector_params_file(aruco_dir: Path) -> None:
    f = load_detector_params(aruco_dir / "detector_params.yml")
    assert set(f.ignored) == set(LEGACY_PARAM_KEYS)
    assert len(f.params) == 23
    assert f.params["adaptiveThreshWinSizeMax"] == 23 and f.params["minOtsuStdDev"] == 5.0
    p = make_detector_parameters(f.params)
    assert p.adaptiveThreshWinSizeMax == 23 and p.cornerRefinementMethod == 0
    s = MarkerSettings.from_mapping(
        {"detector_params_file": "detector_params.yml", "detector_params": {"minOtsuStdDev": 4},
         "dictionaries": "DICT_6X6_250"}, base_dir=aruco_dir)
    assert s.detector_params["minOtsuStdDev"] == 4 and s.dictionaries == ("DICT_6X6_250",)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("%YAML:1.0\nadaptiveThreshWinSizeMni: 3\n", "adaptiveThreshWinSizeMni"),
        ("%YAML:1.0\nminOtsuStdDev: abc\n", "minOtsuStdDev"),
        ("%YAML:1.0\nadaptiveThreshWinSizeMin: 3.5\n", "adaptiveThreshWinSizeMin"),
        ("%YAML:1.0\n[1, 2]\n", None),
    ],
)
def test_bad_detector_params(tmp_path: Path, text: str, key: str | None) -> None:
    path = tmp_path / "p.yml"
    path.write_text(text)
    with pytest.raises(DetectorConfigError) as info:
        load_detector_params(path)
    assert info.value.path == str(path) and info.value.key == key


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300))
def test_detector_params_arbitrary_bytes(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "p.yml"
    path.write_bytes(data)
    try:
        f = load_detector_params(path)
    except DetectorConfigError:
        return
    make_detector_parameters(f.params)  # what loads is usable


@pytest.mark.parametrize(
    ("kw", "key"),
    [
        ({"dictionaries": ("DICT_9X9_1",)}, "dictionaries"),
        ({"dictionaries": ()}, "dictionaries"),
        ({"marker_side_m": -0.1}, "marker_side_m"),
        ({"corner_sigma_px": 0.0}, "corner_sigma_px"),
        ({"refinement": "magic"}, "refinement"),
        ({"detector_params": {"nope": 1}}, "nope"),
        ({"detector_params": {"detectInvertedMarker": 2.5}}, None),
    ],
)
def test_bad_settings(kw: dict, key: str | None) -> None:
    with pytest.raises(DetectorConfigError) as info:
        MarkerSettings(**kw)
    if key is not None:
        assert info.value.key == key


def test_unknown_config_key() -> None:
    with pytest.raises(DetectorConfigError, match="unknown keys"):
        MarkerSettings.from_mapping({"marker_side": 0.2})


# ---------------------------------------------------------------------- cv2 quirks
def test_normalize_detections_shapes() -> None:
    c, i = normalize_detections((), None)
    assert c.shape == (0, 4, 2) and i.shape == (0,)
    c, i = normalize_detections((), np.zeros((0, 1), np.int32))
    assert c.shape == (0, 4, 2) and i.dtype == np.int64
    corners = (np.arange(8, dtype=np.float32).reshape(1, 4, 2),
               np.arange(8, 16, dtype=np.float32).reshape(1, 4, 2))
    for ids in (np.array([[3], [7]], np.int32), np.array([3, 7]), [3, 7]):
        c, i = normalize_detections(corners, ids)
        assert c.shape == (2, 4, 2) and i.tolist() == [3, 7] and c[1, 0].tolist() == [8, 9]


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 6), shapes=st.lists(st.sampled_from([(1, 4, 2), (4, 2), (4, 1, 2)]),
                                          min_size=1, max_size=6),
       data=st.data())
def test_normalize_detections_in_one_conversion_equals_one_per_marker(
        n: int, shapes: list[tuple[int, ...]], data: st.DataObject) -> None:
    """Corner sets of one shape are converted at once, of mixed shapes one by one: the same
    corners, bit for bit, as converting each set on its own."""
    shapes = (shapes * n)[:n]
    coords = st.floats(-1e4, 1e4, width=32, allow_nan=False)
    corners = tuple(np.array(data.draw(st.lists(coords, min_size=8, max_size=8)),
                             dtype=np.float32).reshape(shape) for shape in shapes)
    c, i = normalize_detections(corners, np.arange(n).reshape(n, 1))
    one_by_one = np.asarray([np.asarray(ci, dtype=np.float64).reshape(4, 2) for ci in corners])
    assert c.dtype == np.float64 and c.shape == (n, 4, 2)
    assert np.array_equal(c, one_by_one) and i.tolist() == list(range(n))


@pytest.mark.parametrize(
    "frame",
    [np.zeros((480, 640), np.float32), np.zeros((480, 640, 2), np.uint8),
     np.zeros((0, 0), np.uint8), np.zeros((240, 320), np.uint8), "not an image"],
)
def test_bad_frames(frame: object) -> None:
    with pytest.raises(FrameError):
        MarkerExtractor(CAM).extract(frame)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- pose maths
def _pose_corners(rvec: np.ndarray, tvec: np.ndarray, side: float,
                  cam: CameraModel = CAM) -> np.ndarray:
    R, _ = cv2.Rodrigues(rvec)
    return cam.project((R @ marker_object_points(side).T).T + tvec)


def test_pose_exact_on_exact_corners() -> None:
    rvec = np.array([0.1, math.pi + 0.3, -0.05])
    tvec = np.array([0.4, -0.2, 3.0])
    pose = estimate_marker_pose(_pose_corners(rvec, tvec, 0.2), CAM, 0.2, 0.3)
    assert pose is not None
    np.testing.assert_allclose(pose.tvec, tvec, atol=1e-9)
    assert pose.reprojection_error_px < 1e-7


def _numeric_jacobian(corners: np.ndarray, side: float, offset: float,
                      structure: np.ndarray | None) -> np.ndarray:
    """d(range, bearing) / d(8 corner coordinates) by central differences of the estimator."""
    J = np.zeros((2, 8))
    h = 1e-4
    for k in range(8):
        cp, cm = corners.copy().reshape(8), corners.copy().reshape(8)
        cp[k] += h
        cm[k] -= h
        vals = []
        for c in (cp, cm):
            pose = estimate_marker_pose(c.reshape(4, 2), CAM, side, 1.0, structure)
            assert pose is not None
            vals.append(np.array(polar_camera(landmark_point(pose, offset)[0])[:2]))
        J[:, k] = (vals[0] - vals[1]) / (2 * h)
    return J


@pytest.mark.parametrize("offset", [0.0, 0.1])
@pytest.mark.parametrize(("rv", "tv"), [((0.0, math.pi, 0.0), (0.0, 0.0, 2.0)),
                                        ((0.2, math.pi + 0.5, 0.1), (-0.8, 0.3, 5.0))])
def test_covariance_is_first_order_propagation(rv: tuple, tv: tuple, offset: float) -> None:
    """The analytic covariance equals J Sigma J^T with J from finite differences of the
    whole estimator (undistortion, PnP, refinement), for iid and line-structured noise."""
    corners = _pose_corners(np.array(rv), np.array(tv), 0.2)
    for structure in (None, line_corner_covariance(corners)):
        J = _numeric_jacobian(corners, 0.2, offset, structure)
        S = np.eye(8) if structure is None else structure
        pose = estimate_marker_pose(corners, CAM, 0.2, 0.3, structure)
        assert pose is not None
        point, cov3 = landmark_point(pose, offset, include_ambiguity=False)
        j = polar_camera_jacobian(point)
        analytic = j @ cov3 @ j.T
        numeric = J @ (0.09 * S) @ J.T
        np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-14)


def test_covariance_grows_with_range_and_shrinks_with_size() -> None:
    rv = np.array([0.0, math.pi, 0.0])
    stds = []
    for z in (1.0, 2.0, 4.0, 8.0):
        pose = estimate_marker_pose(_pose_corners(rv, np.array([0, 0, z]), 0.2), CAM, 0.2, 0.3)
        assert pose is not None
        stds.append(math.sqrt(pose.cov_pose[5, 5]))
    assert all(b > a for a, b in zip(stds, stds[1:]))
    # range std ~ z^2 / (f side) for a frontal marker: x4 per doubling
    assert stds[3] / stds[2] == pytest.approx(4.0, rel=0.05)
    big = estimate_marker_pose(_pose_corners(rv, np.array([0, 0, 4.0]), 0.4), CAM, 0.4, 0.3)
    assert big is not None and math.sqrt(big.cov_pose[5, 5]) < 0.6 * stds[2]


@pytest.mark.parametrize("offset", [0.0, 0.1])
def test_monte_carlo_iid_corners(offset: float) -> None:
    """iid Gaussian corner noise of known sigma: the spread of range and bearing matches the
    predicted standard deviations (RMS over the draws of each draw's own prediction, which
    includes IPPE's ambiguity; 2000 draws: +-5 % sampling error). Seen: range 1.02, bearing
    1.04 (offset 0) and 1.15 (offset 0.1 m: the ambiguity term is conservative there)."""
    rng = np.random.default_rng(4)
    corners = _pose_corners(np.array([0.1, math.pi + 0.4, 0.0]), np.array([0.5, 0.1, 4.0]), 0.2)
    sigma = 0.3
    vals, pred = [], []
    for _ in range(2000):
        p = estimate_marker_pose(corners + rng.normal(0, sigma, (4, 2)), CAM, 0.2, sigma)
        assert p is not None
        point, cov = landmark_point(p, offset)
        j = polar_camera_jacobian(point)
        vals.append(polar_camera(point)[:2])
        pred.append(np.diag(j @ cov @ j.T))
    emp = np.std(np.array(vals), axis=0, ddof=1)
    ratio = np.sqrt(np.mean(pred, axis=0)) / emp
    assert np.all(ratio > 0.9) and np.all(ratio < 1.3), ratio


def test_poses_of_a_frame_equal_one_at_a_time() -> None:
    """estimate_marker_poses over several markers (with and without line structure, one of
    them degenerate) gives what estimate_marker_pose gives for each alone."""
    rng = np.random.default_rng(9)
    corners = [_pose_corners(np.array([0.1, math.pi + 0.3, -0.05]), np.array([0.4, -0.2, 3.0]),
                             0.2),
               _pose_corners(np.array([0.0, math.pi, 0.0]), np.array([-0.5, 0.1, 6.0]), 0.2),
               np.array([[100.0, 100.0], [100.0, 100.0], [100.0, 100.0], [100.0, 100.0]])]
    corners = np.array([c + rng.normal(0, 0.2, (4, 2)) * (i < 2) for i, c in enumerate(corners)])
    for structures in (None, np.array([line_corner_covariance(c) if i < 2 else np.eye(8)
                                       for i, c in enumerate(corners)])):
        batch = estimate_marker_poses(corners, CAM, 0.2, 0.3, structures)
        for i, c in enumerate(corners):
            one = estimate_marker_pose(c, CAM, 0.2, 0.3,
                                       None if structures is None else structures[i])
            if one is None:
                assert batch[i] is None
                continue
            b = batch[i]
            assert b is not None
            np.testing.assert_allclose(b.rvec, one.rvec, rtol=0, atol=1e-12)
            np.testing.assert_allclose(b.tvec, one.tvec, rtol=0, atol=1e-12)
            np.testing.assert_allclose(b.cov_pose, one.cov_pose, rtol=1e-9, atol=0)
            assert b.alt_probability == pytest.approx(one.alt_probability, abs=1e-12)
    assert batch[2] is None and batch[0] is not None and batch[1] is not None


def _corner_structure_reference(c: np.ndarray) -> np.ndarray:
    """line_corner_covariance written corner by corner (the 2x2 inverse of the two edges'
    normals; each edge's offset variance 1/K and angle variance 1/Sxx)."""
    d = np.roll(c, -1, axis=0) - c
    length = np.linalg.norm(d, axis=1)
    d = d / length[:, None]
    out = np.column_stack([d[:, 1], -d[:, 0]])
    t = np.linspace(0.12, 0.88, PROFILES)
    var = np.concatenate([np.full(4, 1.0 / PROFILES), 1.0 / (length**2 * np.sum((t - t.mean())
                                                                                 ** 2))])
    M = np.zeros((8, 8))
    for i in range(4):
        e1, e2 = (i - 1) % 4, i
        U = np.zeros((2, 8))
        U[0, e1], U[0, 4 + e1] = 1.0, 0.5 * length[e1]
        U[1, e2], U[1, 4 + e2] = 1.0, -0.5 * length[e2]
        M[2 * i: 2 * i + 2] = np.linalg.inv(np.array([out[e1], out[e2]])) @ U
    cov = M @ np.diag(var) @ M.T
    return cov / float(np.mean(np.diag(cov)))


def test_line_corner_covariances_against_the_corner_by_corner_form() -> None:
    rng = np.random.default_rng(10)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    quads = np.array([square * rng.uniform(10, 200) + rng.normal(0, 3, (4, 2))
                      + rng.uniform(0, 400, 2) for _ in range(30)])
    batch = line_corner_covariances(quads)
    for q, b in zip(quads, batch):
        np.testing.assert_allclose(b, _corner_structure_reference(q), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(line_corner_covariance(q), b, rtol=0, atol=0)


def test_landmark_offset_moves_along_normal() -> None:
    rv = np.array([0.0, math.pi, 0.0])  # marker facing the camera: normal = -z_cam
    pose = estimate_marker_pose(_pose_corners(rv, np.array([0, 0, 3.0]), 0.2), CAM, 0.2, 0.3)
    assert pose is not None
    p, _ = landmark_point(pose, 0.1, include_ambiguity=False)
    np.testing.assert_allclose(p, [0.0, 0.0, 3.1], atol=1e-9)


# ---------------------------------------------------------------------- refinement
def _synthetic_marker(side_px: int, border_px: int = 30) -> tuple[np.ndarray, CameraModel]:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    m = cv2.aruco.generateImageMarker(d, 40, side_px, borderBits=1)
    img = cv2.copyMakeBorder(m, border_px, border_px, border_px, border_px,
                             cv2.BORDER_CONSTANT, value=255)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    n = img.shape[0]
    cam = CameraModel(np.array([[500.0, 0, (n - 1) / 2], [0, 500.0, (n - 1) / 2], [0, 0, 1]]),
                      [], n, n)
    return img, cam


@pytest.mark.parametrize("side", [32, 48, 96, 200])
def test_line_refinement_on_a_generated_marker(side: int) -> None:
    """generateImageMarker padded gives exact corners; blur leaves the edges where they are
    (the edge-line fit) but pulls OpenCV's cornerSubPix inwards."""
    img, cam = _synthetic_marker(side)
    b = 30
    expect = np.array([[b - 0.5, b - 0.5], [b + side - 0.5, b - 0.5],
                       [b + side - 0.5, b + side - 0.5], [b - 0.5, b + side - 0.5]])
    lines = MarkerExtractor(cam, MarkerSettings()).extract(img).detections[0].image_points_px
    subpix = MarkerExtractor(cam, MarkerSettings(refinement="subpix")).extract(
        img).detections[0].image_points_px
    assert np.max(np.abs(lines - expect)) < 0.05
    assert np.max(np.abs(subpix - expect)) > 0.1


def test_line_fit_drops_an_outlier_and_refits() -> None:
    """_fit_lines: a clean edge is its total-least-squares line (no refit needed); an edge
    with one point 2 px off is refitted without it, to the clean line."""
    from perception.refine import _fit_lines

    rng = np.random.default_rng(11)
    f = 500.0
    t = np.linspace(0.0, 0.1, PROFILES)
    angle = 0.3
    line = np.column_stack([0.05 + t * math.cos(angle), -0.02 + t * math.sin(angle)])
    normal = np.array([-math.sin(angle), math.cos(angle)])
    clean = line + np.outer(rng.normal(0, 0.05 / f, PROFILES), normal)
    bad = clean.copy()
    bad[5] += 2.0 / f * normal
    p = np.stack([clean, bad])
    valid = np.ones((2, PROFILES), dtype=bool)
    n_fit, c_fit, ok = _fit_lines(p, valid, f)
    assert ok.tolist() == [True, True]
    # the clean edge: the principal axis of its points
    centred = clean - clean.mean(axis=0)
    ref_normal = np.linalg.svd(centred)[2][1]
    ref_normal *= np.sign(ref_normal @ n_fit[0])
    np.testing.assert_allclose(n_fit[0], ref_normal, atol=1e-12)
    # the edge with the outlier: the fit of the other 15 points
    keep = np.arange(PROFILES) != 5
    n_ref, c_ref, _ = _fit_lines(bad[keep][None], np.ones((1, PROFILES - 1), bool), f)
    np.testing.assert_allclose(n_fit[1], n_ref[0], atol=1e-12)
    assert c_fit[1] == pytest.approx(float(c_ref[0]), abs=1e-12)


def test_refinement_falls_back_on_a_blank_image() -> None:
    gray = np.full((100, 100), 128, np.uint8)
    c = np.array([[[20.0, 20.0], [60.0, 20.0], [60.0, 60.0], [20.0, 60.0]]])
    out, ok = refine_corners_lines(gray, c, CameraModel(K, [], 100, 100), 8)
    assert ok.tolist() == [False] and np.array_equal(out, c)


def test_gate_reasons() -> None:
    img, cam = _synthetic_marker(48)
    res = MarkerExtractor(cam, MarkerSettings(min_side_px=60.0)).extract(img)
    assert res.detections == () and [g.reason for g in res.gated] == ["small"]
    res = MarkerExtractor(cam, MarkerSettings(max_range_m=0.1)).extract(img)
    assert [g.reason for g in res.gated] == ["range"]
    # a marker drawn 20 % wider than tall cannot be a square: reprojection error
    wide = cv2.resize(img, None, fx=1.2, fy=1.0)
    n = wide.shape
    cam_w = CameraModel(np.array([[500.0, 0, (n[1] - 1) / 2], [0, 500.0, (n[0] - 1) / 2],
                                  [0, 0, 1]]), [], n[1], n[0])
    res = MarkerExtractor(cam_w, MarkerSettings(max_reprojection_error_px=0.5)).extract(wide)
    assert [g.reason for g in res.gated] == ["reprojection"]
    assert res.gated[0].detection.reprojection_error_px > 0.5


def test_detection_fields() -> None:
    img, cam = _synthetic_marker(96)
    d = MarkerExtractor(cam, MarkerSettings(marker_side_m=0.2)).extract(img).detections[0]
    assert d.kind == "marker" and d.label == "DICT_6X6_250" and d.true_id == 40
    # a frontal 96 px marker of 0.2 m at f = 500 px is 500 * 0.2 / 96 m away
    assert d.range_m == pytest.approx(500 * 0.2 / 96, rel=1e-3)
    assert abs(d.bearing_rad) < 1e-3 and d.size_px == pytest.approx(96, abs=0.1)
    assert d.cov_range_bearing.shape == (2, 2) and np.all(np.linalg.eigvalsh(
        d.cov_range_bearing) > 0)
    assert math.isnan(d.confidence)  # not computed unless asked (it costs 3.5 ms a frame)
    c = MarkerExtractor(cam, MarkerSettings(confidence=True)).extract(img).detections[0]
    assert 0.5 < c.confidence <= 1.0


def test_several_dictionaries_in_one_pass() -> None:
    """6x6 and AprilTag markers in one frame: each found with its dictionary as the label,
    the same corners as one dictionary at a time."""
    a = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(
        cv2.aruco.DICT_6X6_250), 40, 96, borderBits=1)
    b = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(
        cv2.aruco.DICT_APRILTAG_36h11), 40, 96, borderBits=1)
    img = np.full((200, 300), 255, np.uint8)
    img[50:146, 20:116] = a
    img[50:146, 180:276] = b
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    cam = CameraModel(np.array([[500.0, 0, 149.5], [0, 500.0, 99.5], [0, 0, 1]]), [], 300, 200)
    both = MarkerExtractor(cam, MarkerSettings(
        dictionaries=("DICT_6X6_250", "DICT_APRILTAG_36h11"))).extract(img)
    got = {(d.label, d.true_id): d.image_points_px for d in both.detections}
    assert set(got) == {("DICT_6X6_250", 40), ("DICT_APRILTAG_36h11", 40)}
    for name in ("DICT_6X6_250", "DICT_APRILTAG_36h11"):
        (one,) = MarkerExtractor(cam, MarkerSettings(dictionaries=(name,))).extract(
            img).detections
        np.testing.assert_allclose(got[(name, 40)], one.image_points_px, atol=1e-9)
