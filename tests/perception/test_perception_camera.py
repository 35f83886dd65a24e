"""The camera model against OpenCV: loading (good and bad files), project/unproject, fields."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from perception.camera import CameraModel, load_camera
from perception.errors import (
    CalibrationError,
    CalibrationFileError,
    CalibrationKeyError,
    CalibrationValueError,
    UnsupportedDistortionError,
)

TUTORIAL_K = [[628.158, 0.0, 324.099], [0.0, 628.156, 260.908], [0.0, 0.0, 1.0]]
TUTORIAL_D = [0.0995485, -0.206384, 0.00754589, 0.00336531, 0.0]


@pytest.fixture(scope="module")
def aruco_dir(third_party_data: Path) -> Path:
    return third_party_data / "images" / "aruco"


@pytest.fixture(scope="module")
def tutorial(aruco_dir: Path) -> CameraModel:
    return CameraModel.from_opencv_yaml(
        aruco_dir / "tutorial_camera_params.yml", width_px=640, height_px=480
    )


@pytest.fixture(scope="module")
def charuco(aruco_dir: Path) -> CameraModel:
    return CameraModel.from_opencv_yaml(aruco_dir / "tutorial_camera_charuco.yml")


def test_tutorial_file_values(tutorial: CameraModel) -> None:
    np.testing.assert_array_equal(tutorial.K, TUTORIAL_K)
    np.testing.assert_array_equal(tutorial.D, TUTORIAL_D)
    assert (tutorial.width_px, tutorial.height_px, tutorial.distortion_model) == (
        640, 480, "plumb_bob")
    assert (tutorial.fx, tutorial.fy, tutorial.cx, tutorial.cy) == (
        628.158, 628.156, 324.099, 260.908)


def test_charuco_file_has_its_size(charuco: CameraModel) -> None:
    assert (charuco.width_px, charuco.height_px) == (640, 480)
    assert charuco.fx == pytest.approx(452.51072219637672, abs=1e-12)
    assert charuco.D[4] == pytest.approx(2.9542589406810080, abs=1e-12)


def test_size_missing_names_file_and_key(aruco_dir: Path) -> None:
    path = aruco_dir / "tutorial_camera_params.yml"
    with pytest.raises(CalibrationKeyError) as info:
        CameraModel.from_opencv_yaml(path)
    assert info.value.path == str(path) and info.value.key == "image_width"
    assert str(path) in str(info.value) and "image_width" in str(info.value)


def test_size_disagreeing_with_file(aruco_dir: Path) -> None:
    with pytest.raises(CalibrationValueError) as info:
        CameraModel.from_opencv_yaml(aruco_dir / "tutorial_camera_charuco.yml", width_px=800)
    assert info.value.key == "image_width"


_GOOD = """%YAML:1.0
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0.1, -0.2, 0.001, 0.002, 0.0 ]
"""


def _bad_cases() -> list[tuple[str, bytes, type[CalibrationError], str | None]]:
    g = _GOOD
    return [
        ("binary", b"\x00\x01\x02garbage", CalibrationFileError, None),
        ("not_utf8", b"\x98\x99\xb2t\xff\xf0\xd1{:", CalibrationFileError, None),
        ("malformed", b"%YAML:1.0\ncamera_matrix: [1, 2\n", CalibrationFileError, None),
        ("no_matrix", g.replace("camera_matrix", "camera_matriz").encode(),
         CalibrationKeyError, "camera_matrix"),
        ("no_dist", g.replace("distortion_coefficients", "dist").encode(),
         CalibrationKeyError, "distortion_coefficients"),
        ("string_matrix", b"%YAML:1.0\nimage_width: 640\nimage_height: 480\n"
         b"camera_matrix: \"hello\"\ndistortion_coefficients: []\n",
         CalibrationValueError, "camera_matrix"),
        ("count", g.replace("rows: 3\n   cols: 3", "rows: 3\n   cols: 4").encode(),
         CalibrationValueError, "camera_matrix"),
        ("2x2", g.replace("rows: 3\n   cols: 3", "rows: 2\n   cols: 2").replace(
            "600., 0., 320., 0., 600., 240., 0., 0., 1.", "1., 0., 0., 1.").encode(),
         CalibrationValueError, "camera_matrix"),
        ("neg_fx", g.replace("600., 0., 320.", "-600., 0., 320.").encode(),
         CalibrationValueError, "K"),
        ("bottom_row", g.replace("0., 0., 1. ]", "0., 0., 2. ]").encode(),
         CalibrationValueError, "K"),
        ("six_coeffs", g.replace("rows: 5", "rows: 6").replace("0.002, 0.0 ]",
                                                              "0.002, 0.0, 0.0 ]").encode(),
         UnsupportedDistortionError, "distortion_coefficients"),
        ("text_in_data", g.replace("0.1, -0.2", "0.1, abc").encode(),
         CalibrationValueError, "distortion_coefficients.data"),
        ("neg_width", g.replace("image_width: 640", "image_width: -5").encode(),
         CalibrationValueError, "image_width"),
        ("zero_height", g.replace("image_height: 480", "image_height: 0").encode(),
         CalibrationValueError, "height_px"),
        ("bad_model", (g + "distortion_model: equidistant\n").encode(),
         UnsupportedDistortionError, "distortion_coefficients"),
    ]


@pytest.mark.parametrize(("name", "content", "error", "key"), _bad_cases(),
                         ids=[c[0] for c in _bad_cases()])
def test_bad_files(tmp_path: Path, name: str, content: bytes, error: type, key: str | None
                   ) -> None:
    path = tmp_path / f"{name}.yml"
    path.write_bytes(content)
    before = path.read_bytes()
    with pytest.raises(error) as info:
        CameraModel.from_opencv_yaml(path)
    assert info.value.path == str(path)
    assert info.value.key == key
    assert str(path) in str(info.value)
    assert path.read_bytes() == before  # never a modified input file


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(CalibrationFileError, match="no such file"):
        CameraModel.from_opencv_yaml(tmp_path / "nope.yml")


def test_good_file_and_write_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "cam.yml"
    path.write_text(_GOOD)
    cam = CameraModel.from_opencv_yaml(path)
    assert cam.fx == 600.0 and cam.D.tolist() == [0.1, -0.2, 0.001, 0.002, 0.0]
    out = tmp_path / "out.yml"
    cam.to_opencv_yaml(out)
    back = CameraModel.from_opencv_yaml(out)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.D, cam.D)
    assert (back.width_px, back.height_px) == (640, 480)
    # OpenCV itself reads what we wrote
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), cam.K)
    fs.release()


def test_ros_camera_info_yaml(tmp_path: Path) -> None:
    path = tmp_path / "ros.yaml"
    path.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: cam\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [628.158, 0.0, 324.099, 0.0, 628.156, 260.908, 0.0, 0.0, 1.0]\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n"
        "  data: [0.0995485, -0.206384, 0.00754589, 0.00336531, 0.0]\n"
    )
    cam = CameraModel.from_opencv_yaml(path)
    np.testing.assert_array_equal(cam.K, TUTORIAL_K)
    np.testing.assert_array_equal(cam.D, TUTORIAL_D)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=400) | st.text(max_size=400).map(str.encode))
def test_arbitrary_content_gives_typed_errors(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "fuzz.yml"
    path.write_bytes(data)
    with pytest.raises(CalibrationError):
        CameraModel.from_opencv_yaml(path, width_px=640, height_px=480)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(pos=st.integers(0, len(_GOOD) - 1), char=st.characters(min_codepoint=1, max_codepoint=127))
def test_mutated_file_loads_or_gives_typed_error(tmp_path: Path, pos: int, char: str) -> None:
    path = tmp_path / "mut.yml"
    path.write_text(_GOOD[:pos] + char + _GOOD[pos + 1 :])
    try:
        cam = CameraModel.from_opencv_yaml(path)
    except CalibrationError:
        return
    assert cam.K.shape == (3, 3) and np.all(np.isfinite(cam.K))


# ---------------------------------------------------------------------- projection
def _random_points(rng: np.random.Generator, cam: CameraModel, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(0, cam.width_px - 1, n), rng.uniform(0, cam.height_px - 1, n)]
    )


def test_project_is_opencv(tutorial: CameraModel) -> None:
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-2, 2, 200), rng.uniform(-1.5, 1.5, 200),
                           rng.uniform(0.5, 10, 200)])
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.array(TUTORIAL_K),
                               np.array(TUTORIAL_D))
    np.testing.assert_allclose(tutorial.project(pts), ref.reshape(-1, 2), rtol=0, atol=1e-9)


def test_points_behind_are_nan(tutorial: CameraModel) -> None:
    out = tutorial.project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.1, 0.0, 1.0]]))
    assert np.all(np.isnan(out[:2])) and np.all(np.isfinite(out[2]))


def _models(tutorial: CameraModel, charuco: CameraModel) -> list[CameraModel]:
    K = np.array(TUTORIAL_K)
    return [
        tutorial,
        charuco,  # strong distortion: k3 = 2.95
        CameraModel(K, np.zeros(0), 640, 480),
        CameraModel(K, [0.1, -0.2, 0.001, 0.002, 0.01, 0.05, -0.02, 0.01], 640, 480,
                    "rational_polynomial"),
        CameraModel(np.array([[300.0, 0, 320], [0, 300, 240], [0, 0, 1]]),
                    [0.05, -0.01, 0.002, -0.0005], 640, 480, "kannala_brandt"),
    ]


def test_unproject_round_trip(tutorial: CameraModel, charuco: CameraModel) -> None:
    rng = np.random.default_rng(2)
    for cam in _models(tutorial, charuco):
        px = _random_points(rng, cam, 2000)
        back = cam.project_normalized(cam.normalize(px))
        assert np.max(np.abs(back - px)) < 1e-6, cam.distortion_model
        rays = cam.unproject(px)
        np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
        assert np.max(np.abs(cam.project(rays * 3.7) - px)) < 1e-6


def test_opencv_default_undistort_is_not_enough(charuco: CameraModel) -> None:
    """Why the model iterates: OpenCV's default 5 iterations miss by > 0.1 px in a corner."""
    px = np.array([[2.0, 2.0], [637.0, 477.0]])
    n5 = cv2.undistortPoints(px.reshape(-1, 1, 2), charuco.K, charuco.D).reshape(-1, 2)
    assert np.max(np.abs(charuco.project_normalized(n5) - px)) > 0.1
    assert np.max(np.abs(charuco.project_normalized(charuco.normalize(px)) - px)) < 1e-6


def _plumb_bob_jacobian(cam: CameraModel, x: float, y: float) -> np.ndarray:
    """Independent analytic d(px)/d(x, y) of OpenCV's 5-term model (no skew)."""
    k1, k2, p1, p2, k3 = cam.D
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    dradial = k1 + 2 * k2 * r2 + 3 * k3 * r2**2  # d radial / d r2
    dxd_dx = radial + x * dradial * 2 * x + 2 * p1 * y + 6 * p2 * x
    dxd_dy = x * dradial * 2 * y + 2 * p1 * x + 2 * p2 * y
    dyd_dx = y * dradial * 2 * x + 2 * p2 * y + 2 * p1 * x
    dyd_dy = radial + y * dradial * 2 * y + 6 * p1 * y + 2 * p2 * x
    return np.array([[cam.fx * dxd_dx, cam.fx * dxd_dy], [cam.fy * dyd_dx, cam.fy * dyd_dy]])


def test_pixel_jacobian_analytic(tutorial: CameraModel, charuco: CameraModel) -> None:
    rng = np.random.default_rng(3)
    for cam in (tutorial, charuco):
        xy = np.column_stack([rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.4, 0.4, 50)])
        jac = cam.pixel_jacobian(xy)
        for (x, y), j in zip(xy, jac):
            np.testing.assert_allclose(j, _plumb_bob_jacobian(cam, x, y), rtol=1e-6, atol=1e-4)


def test_project_normalized_is_opencv_for_every_model(tutorial: CameraModel,
                                                      charuco: CameraModel) -> None:
    """The numpy projection (plumb_bob, rational_polynomial, none) is OpenCV's projectPoints
    to 1e-12 px, skew ignored as OpenCV ignores it; and for a pinhole normalize is exact."""
    rng = np.random.default_rng(4)
    xy = np.column_stack([rng.uniform(-0.7, 0.7, 500), rng.uniform(-0.5, 0.5, 500)])
    skewed = np.array(TUTORIAL_K)
    skewed[0, 1] = 0.7
    for cam in [*_models(tutorial, charuco),
                CameraModel(skewed, TUTORIAL_D, 640, 480),
                CameraModel(np.array(TUTORIAL_K), np.zeros(5), 640, 480)]:
        pts = np.column_stack([xy, np.ones(len(xy))]).reshape(-1, 1, 3)
        if cam.is_fisheye:
            ref, _ = cv2.fisheye.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)
        else:
            ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)
        np.testing.assert_allclose(cam.project_normalized(xy), ref.reshape(-1, 2), rtol=0,
                                   atol=1e-12)
    pinhole = CameraModel(np.array(TUTORIAL_K), [], 640, 480)
    px = _random_points(rng, pinhole, 300)
    ref = cv2.undistortPoints(px.reshape(-1, 1, 2), pinhole.K, None).reshape(-1, 2)
    np.testing.assert_allclose(pinhole.normalize(px), ref, rtol=0, atol=1e-15)


def test_pixel_jacobian_against_finite_differences(tutorial: CameraModel,
                                                   charuco: CameraModel) -> None:
    """The analytic d px / d normalised of every model (the rational one's denominator too)
    against central differences of project_normalized."""
    rng = np.random.default_rng(5)
    xy = np.column_stack([rng.uniform(-0.6, 0.6, 200), rng.uniform(-0.45, 0.45, 200)])
    h = 1e-6
    for cam in _models(tutorial, charuco):
        num = np.stack([
            (cam.project_normalized(xy + [h, 0]) - cam.project_normalized(xy - [h, 0])) / (2 * h),
            (cam.project_normalized(xy + [0, h]) - cam.project_normalized(xy - [0, h])) / (2 * h),
        ], axis=-1)
        jac = cam.pixel_jacobian(xy)
        assert np.max(np.abs(jac - num)) < 1e-6 * np.max(np.abs(jac)), cam.distortion_model


def test_zoom(tutorial: CameraModel) -> None:
    z = tutorial.zoomed(2.5)
    assert z.fx == pytest.approx(2.5 * tutorial.fx) and z.cx == tutorial.cx
    np.testing.assert_array_equal(z.D, tutorial.D)
    p = np.array([[0.01, 0.0, 5.0]])  # near the axis: the image offset scales with zoom
    d0 = tutorial.project(p)[0, 0] - tutorial.cx
    d1 = z.project(p)[0, 0] - z.cx
    assert d1 / d0 == pytest.approx(2.5, rel=1e-4)
    with pytest.raises(CalibrationValueError):
        tutorial.zoomed(0.0)


def test_contains(tutorial: CameraModel) -> None:
    m = tutorial.contains(np.array([[0, 0], [639, 479], [-1, 10], [10, 480], [np.nan, 1]]))
    assert m.tolist() == [True, True, False, False, False]


# ---------------------------------------------------------------------- fields
def test_fields_round_trip_through_foxglove(tutorial: CameraModel) -> None:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    fields = tutorial.to_fields()
    msg = CameraCalibration(frame_id="camera", **fields)
    wire = CameraCalibration.FromString(msg.SerializeToString())
    back = CameraModel.from_fields(
        width=wire.width, height=wire.height, distortion_model=wire.distortion_model,
        D=list(wire.D), K=list(wire.K), R=list(wire.R), P=list(wire.P),
    )
    np.testing.assert_array_equal(back.K, tutorial.K)
    np.testing.assert_array_equal(back.D, tutorial.D)
    assert (back.width_px, back.height_px, back.distortion_model) == (640, 480, "plumb_bob")
    assert list(wire.P) == [628.158, 0.0, 324.099, 0.0, 0.0, 628.156, 260.908, 0.0,
                            0.0, 0.0, 1.0, 0.0]
    assert list(wire.R) == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def test_fields_pad_plumb_bob_and_accept_pinhole() -> None:
    cam = CameraModel(np.array(TUTORIAL_K), np.zeros(0), 640, 480)
    assert cam.to_fields()["D"] == [0.0] * 5
    pin = CameraModel.from_fields(width=640, height=480, distortion_model="", D=[],
                                  K=np.array(TUTORIAL_K).ravel().tolist())
    assert pin.distortion_model == "plumb_bob" and pin.D.size == 0
    assert load_camera(cam.to_fields()).fx == cam.fx


@pytest.mark.parametrize(
    ("kw", "key"),
    [
        ({"K": [1.0] * 8}, "K"),
        ({"R": [2.0] + [0.0] * 8}, "R"),
        ({"distortion_model": "kannala_brandt"}, "D"),
        ({"distortion_model": "fisheye"}, "distortion_model"),
        ({"width": 0}, "width_px"),
        ({"D": [math.nan, 0, 0, 0, 0]}, "D"),
    ],
)
def test_bad_fields(kw: dict, key: str) -> None:
    fields = {"width": 640, "height": 480, "distortion_model": "plumb_bob",
              "D": TUTORIAL_D, "K": np.array(TUTORIAL_K).ravel().tolist()}
    fields.update(kw)
    with pytest.raises(CalibrationValueError) as info:
        CameraModel.from_fields(**fields)
    assert info.value.key == key and info.value.path == "fields"


def test_arrays_are_read_only(tutorial: CameraModel) -> None:
    with pytest.raises(ValueError):
        tutorial.K[0, 0] = 1.0


def test_pinhole_maps_equal_normalize_and_project_in_either_layout() -> None:
    """``pinhole_normalize`` / ``pinhole_project`` give ``normalize`` / ``project_normalized``'s
    bytes, point-major (..., 2) and coordinate-major (..., 2, K); another axis is refused."""
    cam = CameraModel(np.array([[300.0, 0.0, 159.5], [0.0, 302.0, 119.5], [0.0, 0.0, 1.0]]),
                      [], 320, 240)
    px = np.random.default_rng(3).uniform(-50, 400, (5, 4, 2))
    want = cam.normalize(px.reshape(-1, 2)).reshape(5, 4, 2)
    assert cam.pinhole_normalize(px).tobytes() == want.tobytes()
    cm = np.ascontiguousarray(px.swapaxes(-1, -2))  # (5, 2, 4)
    got = cam.pinhole_normalize(cm, coord_axis=-2).swapaxes(-1, -2)
    assert np.ascontiguousarray(got).tobytes() == want.tobytes()
    back = cam.project_normalized(want.reshape(-1, 2)).reshape(5, 4, 2)
    assert cam.pinhole_project(want).tobytes() == back.tobytes()
    assert np.allclose(back, px, atol=1e-9)
    with pytest.raises(ValueError, match="coord_axis"):
        cam.pinhole_project(want, coord_axis=0)
