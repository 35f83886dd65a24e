"""The camera model: pinhole intrinsics ``K`` plus lens distortion ``D``, as OpenCV uses them.

Frames: the optical frame of OpenCV (x right, y down, z forward), metres. Pixels: OpenCV's
convention (the centre of the top-left pixel is (0, 0)). Distortion models (the names are those
of ``foxglove.CameraCalibration`` / ROS ``sensor_msgs/CameraInfo``):

- ``plumb_bob``: OpenCV's radial-tangential (k1, k2, p1, p2[, k3]); 0, 4 or 5 coefficients.
- ``rational_polynomial``: OpenCV's 8 coefficients (k1, k2, p1, p2, k3, k4, k5, k6).
- ``kannala_brandt``: OpenCV's fisheye model (k1, k2, k3, k4), ``cv2.fisheye``.

Projection is OpenCV's: ``cv2.projectPoints``'s formulas in numpy for ``plumb_bob`` and
``rational_polynomial`` (the same operations in the same order, equal to 1e-12 px, skew
ignored as OpenCV ignores it; analytic pixel Jacobians), ``cv2.fisheye.projectPoints`` for
``kannala_brandt``, on the same ``K`` and ``D`` arrays, so a simulator that calls OpenCV
directly with these arrays agrees with this model. Unprojection is ``cv2.undistortPoints``
iterated to convergence (not OpenCV's default of 5 iterations, which leaves errors of 0.1 px
near the corners of a wide lens), then Newton steps; a pinhole's is ``(px - c) / f``.

A model is loaded from OpenCV's FileStorage YAML/JSON (``camera_matrix``,
``distortion_coefficients``, ``image_width``, ``image_height``, as written by OpenCV's
calibration samples; the ROS ``camera_info`` YAML with ``rows``/``cols``/``data`` maps is read
too), or from the fields of a ``foxglove.CameraCalibration`` (:meth:`CameraModel.from_fields`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perception.errors import (
    CalibrationError,
    CalibrationFileError,
    CalibrationKeyError,
    CalibrationValueError,
    SettingsError,
    UnsupportedDistortionError,
)

#: distortion model name -> the numbers of coefficients accepted
DISTORTION_MODELS: dict[str, tuple[int, ...]] = {
    "plumb_bob": (0, 4, 5),
    "rational_polynomial": (8,),
    "kannala_brandt": (4,),
}

#: the iterative undistortion: stop after this many iterations or this change (normalised units)
UNDISTORT_MAX_ITERATIONS = 100
UNDISTORT_EPS = 1e-12
#: calibration and detector-parameter files larger than this are refused (bytes)
MAX_FILE_BYTES = 1 << 20
#: then Newton steps on the pixel residual until it is below this (px), at most NEWTON_STEPS
NEWTON_TOL_PX = 1e-9
NEWTON_STEPS = 8


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Intrinsics ``K`` (3x3), distortion ``D`` and the image size in pixels.

    ``source`` names where the model came from (a path, or "fields"), for error messages.
    """

    K: np.ndarray
    D: np.ndarray
    width_px: int
    height_px: int
    distortion_model: str = "plumb_bob"
    source: str | None = field(default=None, compare=False)
    _coeffs: np.ndarray | None = field(init=False, repr=False, compare=False)
    _f: np.ndarray = field(init=False, repr=False, compare=False)
    _c: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        src = self.source
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise CalibrationValueError(f"K must be 3x3, got shape {K.shape}", path=src, key="K")
        if not np.all(np.isfinite(K)):
            raise CalibrationValueError("K has a non-finite entry", path=src, key="K")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise CalibrationValueError(
                f"focal lengths must be > 0 px, got fx={K[0, 0]}, fy={K[1, 1]}", path=src, key="K"
            )
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise CalibrationValueError(
                f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}",
                path=src,
                key="K",
            )
        model = self.distortion_model
        if model not in DISTORTION_MODELS:
            raise UnsupportedDistortionError(
                f"distortion model {model!r} is not one of {sorted(DISTORTION_MODELS)}",
                path=src,
                key="distortion_model",
            )
        D = np.asarray(self.D, dtype=np.float64).reshape(-1)
        if D.size not in DISTORTION_MODELS[model]:
            raise UnsupportedDistortionError(
                f"{model} takes {' or '.join(map(str, DISTORTION_MODELS[model]))} coefficients,"
                f" got {D.size}",
                path=src,
                key="D",
            )
        if not np.all(np.isfinite(D)):
            raise CalibrationValueError("D has a non-finite entry", path=src, key="D")
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise CalibrationValueError(
                    f"{name} must be a positive integer, got {v!r}", path=src, key=name
                )
        object.__setattr__(self, "K", _readonly(K))
        object.__setattr__(self, "D", _readonly(D))
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        # OpenCV's 8 coefficients (k1 k2 p1 p2 k3 k4 k5 k6), zero-padded, for the numpy
        # projection of the non-fisheye models; None when there is no distortion at all
        coeffs = np.zeros(8)
        coeffs[: D.size] = D
        object.__setattr__(self, "_coeffs", None if not np.any(D) else coeffs)
        object.__setattr__(self, "_f", np.array([K[0, 0], K[1, 1]]))
        object.__setattr__(self, "_c", np.array([K[0, 2], K[1, 2]]))

    # ------------------------------------------------------------------ accessors
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def is_fisheye(self) -> bool:
        return self.distortion_model == "kannala_brandt"

    @property
    def is_pinhole(self) -> bool:
        """No lens distortion (all coefficients 0): project and normalize are affine."""
        return self._coeffs is None and not self.is_fisheye

    def zoomed(self, zoom_ratio: float) -> CameraModel:
        """The model at an optical zoom ratio: fx and fy scaled, principal point and ``D`` kept.

        An approximation: a real zoom lens also changes its distortion and principal point.
        """
        if not (math.isfinite(zoom_ratio) and zoom_ratio > 0):
            raise CalibrationValueError(f"zoom ratio must be > 0, got {zoom_ratio}", key="zoom")
        K = self.K.copy()
        K[0, 0] *= zoom_ratio
        K[0, 1] *= zoom_ratio
        K[1, 1] *= zoom_ratio
        return CameraModel(K, self.D, self.width_px, self.height_px, self.distortion_model,
                           self.source)

    # ------------------------------------------------------------------ projection
    def project(self, points_cam_m: np.ndarray) -> np.ndarray:
        """(N, 3) points in the optical frame -> (N, 2) pixels; NaN for points with z <= 0."""
        pts = np.asarray(points_cam_m, dtype=np.float64).reshape(-1, 3)
        out = np.full((pts.shape[0], 2), np.nan)
        front = pts[:, 2] > 0
        if np.any(front):
            out[front] = self.project_normalized(pts[front, :2] / pts[front, 2:3])
        return out

    def project_normalized(self, xy_n: np.ndarray) -> np.ndarray:
        """(N, 2) undistorted normalised coordinates (x/z, y/z) -> (N, 2) distorted pixels.

        ``plumb_bob`` and ``rational_polynomial``: OpenCV's ``projectPoints`` formulas in numpy
        (the same operations in the same order: within 1e-12 px of OpenCV, which like this
        ignores the skew K[0, 1]); ``kannala_brandt``: ``cv2.fisheye.projectPoints``."""
        xy = np.asarray(xy_n, dtype=np.float64).reshape(-1, 2)
        if xy.shape[0] == 0:
            return np.zeros((0, 2))
        if self.is_fisheye:
            pts = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1).reshape(-1, 1, 3)
            zero = np.zeros(3)
            px, _ = cv2.fisheye.projectPoints(pts, zero, zero, self.K, self.D)
            return np.asarray(px, dtype=np.float64).reshape(-1, 2)
        k = self._coeffs
        if k is None:
            return self.pinhole_project(xy)
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        a1 = 2 * x * y
        cdist = 1 + k[0] * r2 + k[1] * r4 + k[4] * r6
        icdist2 = 1.0 / (1 + k[5] * r2 + k[6] * r4 + k[7] * r6)
        out = np.empty_like(xy)
        out[:, 0] = x * cdist * icdist2 + k[2] * a1 + k[3] * (r2 + 2 * x * x)
        out[:, 1] = y * cdist * icdist2 + k[2] * (r2 + 2 * y * y) + k[3] * a1
        return out * self._f + self._c

    def pinhole_normalize(self, pixels: np.ndarray, *, coord_axis: int = -1) -> np.ndarray:
        """:meth:`normalize`'s map of a pinhole, ``(px - c) / f``, on points of any shape whose
        axis ``coord_axis`` (-1, or -2 for coordinate-major arrays) holds (x, y); the shape is
        kept. Only meaningful when :attr:`is_pinhole`."""
        c, f = self._affine(coord_axis)
        return (pixels - c) / f

    def pinhole_project(self, xy_n: np.ndarray, *, coord_axis: int = -1) -> np.ndarray:
        """:meth:`project_normalized`'s map of a pinhole, ``xy f + c``, on points of any shape
        (as :meth:`pinhole_normalize`)."""
        c, f = self._affine(coord_axis)
        return xy_n * f + c

    def _affine(self, coord_axis: int) -> tuple[np.ndarray, np.ndarray]:
        if coord_axis == -1:
            return self._c, self._f
        if coord_axis == -2:
            return self._c[:, None], self._f[:, None]
        raise ValueError(f"coord_axis must be -1 or -2, got {coord_axis}")

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels -> (N, 2) undistorted normalised coordinates (x/z, y/z)."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if px.shape[0] == 0:
            return np.zeros((0, 2))
        if self.is_pinhole:
            return self.pinhole_normalize(px.reshape(-1, 2))  # no iteration
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, UNDISTORT_MAX_ITERATIONS,
                UNDISTORT_EPS)
        if self.is_fisheye:
            n = cv2.fisheye.undistortPoints(px, self.K, self.D, criteria=crit)
        else:
            n = cv2.undistortPoints(px, self.K, self.D, criteria=crit)
        xy = np.asarray(n, dtype=np.float64).reshape(-1, 2)
        if self.D.size == 0 or not np.any(self.D):
            return xy
        # OpenCV's fixed-point iteration converges slowly where the distortion is strong (the
        # image corners of a wide lens): finish with Newton steps on project(n) = px.
        target = px.reshape(-1, 2)
        for _ in range(NEWTON_STEPS):
            resid = self.project_normalized(xy) - target
            bad = np.abs(resid).max(axis=1) > NEWTON_TOL_PX
            if not np.any(bad):
                break
            jac = self.pixel_jacobian(xy[bad])
            step = np.linalg.solve(jac, resid[bad][:, :, None])[:, :, 0]
            xy[bad] -= step
        return xy

    def unproject(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) unit rays in the optical frame."""
        n = self.normalize(pixels)
        rays = np.concatenate([n, np.ones((n.shape[0], 1))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def pixel_jacobian(self, xy_n: np.ndarray, step: float = 1e-6) -> np.ndarray:
        """(N, 2, 2) d(pixel)/d(normalised) at undistorted normalised points: analytic for
        ``plumb_bob`` and ``rational_polynomial`` (the derivative of :meth:`project_normalized`'s
        polynomials), central differences of ``step`` for ``kannala_brandt`` (the distortion
        polynomial is smooth, so their error is ~1e-8 relative)."""
        xy = np.asarray(xy_n, dtype=np.float64).reshape(-1, 2)
        n = xy.shape[0]
        k = self._coeffs
        if not self.is_fisheye:
            jac = np.zeros((n, 2, 2))
            if k is None:
                jac[:, 0, 0], jac[:, 1, 1] = self._f[0], self._f[1]
                return jac
            x, y = xy[:, 0], xy[:, 1]
            r2 = x * x + y * y
            r4 = r2 * r2
            num = 1 + k[0] * r2 + k[1] * r4 + k[4] * r2 * r4
            inv_den = 1.0 / (1 + k[5] * r2 + k[6] * r4 + k[7] * r2 * r4)
            radial = num * inv_den
            # d radial / d r2
            d_radial = ((k[0] + 2 * k[1] * r2 + 3 * k[4] * r4)
                        - radial * (k[5] + 2 * k[6] * r2 + 3 * k[7] * r4)) * inv_den
            xy2 = 2 * x * y * d_radial
            jac[:, 0, 0] = radial + 2 * x * x * d_radial + 2 * k[2] * y + 6 * k[3] * x
            jac[:, 0, 1] = xy2 + 2 * k[2] * x + 2 * k[3] * y
            jac[:, 1, 0] = xy2 + 2 * k[2] * x + 2 * k[3] * y
            jac[:, 1, 1] = radial + 2 * y * y * d_radial + 6 * k[2] * y + 2 * k[3] * x
            return jac * self._f[None, :, None]
        probes = np.concatenate(
            [xy + [step, 0], xy - [step, 0], xy + [0, step], xy - [0, step]], axis=0
        )
        p = self.project_normalized(probes)
        jac = np.empty((n, 2, 2))
        jac[:, :, 0] = (p[:n] - p[n : 2 * n]) / (2 * step)
        jac[:, :, 1] = (p[2 * n : 3 * n] - p[3 * n :]) / (2 * step)
        return jac

    def contains(self, pixels: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(N,) bool: the pixels lie inside the image, at least ``margin_px`` from its edges."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return (
                (px[:, 0] >= margin_px - 0.5)
                & (px[:, 0] <= self.width_px - 0.5 - margin_px)
                & (px[:, 1] >= margin_px - 0.5)
                & (px[:, 1] <= self.height_px - 0.5 - margin_px)
            )

    # ------------------------------------------------------------------ fields (foxglove)
    @classmethod
    def from_fields(
        cls,
        *,
        width: int,
        height: int,
        distortion_model: str,
        D: Sequence[float],
        K: Sequence[float],
        R: Sequence[float] | None = None,
        P: Sequence[float] | None = None,
        source: str | None = "fields",
        **_ignored: Any,
    ) -> CameraModel:
        """From the fields of a ``foxglove.CameraCalibration`` (K row-major 9, D, model name,
        width, height). ``R`` must be the identity or empty (a rectified stereo camera is not
        supported); ``P`` is not used (it is derived in :meth:`to_fields`). Other fields
        (``timestamp``, ``frame_id``) are ignored.

        An empty ``distortion_model`` with an empty ``D`` means no distortion (Foxglove writes
        that for a pinhole camera)."""
        k = np.asarray(list(K), dtype=np.float64)
        if k.size != 9:
            raise CalibrationValueError(f"K must have 9 values, got {k.size}", path=source,
                                        key="K")
        d = np.asarray(list(D), dtype=np.float64)
        model = distortion_model
        if model == "" and d.size in (0, 4, 5):
            model = "plumb_bob"
        if R is not None:
            r = np.asarray(list(R), dtype=np.float64)
            if r.size not in (0, 9) or (r.size == 9 and not np.allclose(r, np.eye(3).ravel())):
                raise CalibrationValueError(
                    "R must be the identity (rectified cameras are not supported)",
                    path=source,
                    key="R",
                )
        del P
        return cls(k.reshape(3, 3), d, width, height, model, source)

    def to_fields(self) -> dict[str, Any]:
        """The fields of a ``foxglove.CameraCalibration``: width, height, distortion_model,
        D, K, R (identity), P = [K | 0] (row-major). The composition layer adds ``timestamp``
        and ``frame_id``. ``plumb_bob`` is written with 5 coefficients, as ROS expects."""
        d = [float(v) for v in self.D]
        if self.distortion_model == "plumb_bob":
            d = (d + [0.0] * 5)[:5]
        p = np.zeros((3, 4))
        p[:, :3] = self.K
        return {
            "width": self.width_px,
            "height": self.height_px,
            "distortion_model": self.distortion_model,
            "D": d,
            "K": [float(v) for v in self.K.ravel()],
            "R": [float(v) for v in np.eye(3).ravel()],
            "P": [float(v) for v in p.ravel()],
        }

    # ------------------------------------------------------------------ OpenCV files
    @classmethod
    def from_opencv_yaml(
        cls,
        path: str | Path,
        *,
        width_px: int | None = None,
        height_px: int | None = None,
        distortion_model: str | None = None,
    ) -> CameraModel:
        """From an OpenCV FileStorage file (YAML or JSON) or a ROS ``camera_info`` YAML.

        Keys: ``camera_matrix`` (3x3), ``distortion_coefficients`` (0, 4, 5 or 8 values, or 4
        with ``distortion_model: kannala_brandt``), ``image_width`` and ``image_height``.
        Files without the image size (e.g. OpenCV's ``tutorial_camera_params.yml``) need
        ``width_px`` and ``height_px``; a file size that disagrees with them is an error.
        ``distortion_model`` (argument or key) picks the model; the default follows the
        number of coefficients (4 or 5: ``plumb_bob``, 8: ``rational_polynomial``).
        """
        p = str(path)
        fs = _open_storage(Path(path))
        try:
            return cls._from_storage(fs, p, width_px, height_px, distortion_model)
        except (cv2.error, UnicodeDecodeError, SystemError) as exc:
            raise CalibrationFileError(f"unreadable content: {_cv_message(exc)}", path=p) from exc
        finally:
            fs.release()

    @classmethod
    def _from_storage(
        cls,
        fs: cv2.FileStorage,
        p: str,
        width_px: int | None,
        height_px: int | None,
        distortion_model: str | None,
    ) -> CameraModel:
        root = fs.root()
        keys = set(root.keys()) if root.isMap() else set()
        if "camera_matrix" not in keys:
            raise CalibrationKeyError("missing (the 3x3 intrinsic matrix)", path=p,
                                      key="camera_matrix")
        K = _read_matrix(root.getNode("camera_matrix"), p, "camera_matrix")
        if K.size != 9:
            raise CalibrationValueError(f"expected 3x3 = 9 values, got {K.size}", path=p,
                                        key="camera_matrix")
        if "distortion_coefficients" in keys:
            D = _read_matrix(
                root.getNode("distortion_coefficients"), p, "distortion_coefficients"
            ).ravel()
        else:
            raise CalibrationKeyError("missing (write an empty matrix for no distortion)",
                                      path=p, key="distortion_coefficients")
        size: dict[str, int] = {}
        for key, arg in (("image_width", width_px), ("image_height", height_px)):
            val = _read_int(root.getNode(key), p, key) if key in keys else None
            if val is not None and arg is not None and val != arg:
                raise CalibrationValueError(
                    f"file says {val} px, caller says {arg} px", path=p, key=key
                )
            chosen = val if val is not None else arg
            if chosen is None:
                raise CalibrationKeyError(
                    "missing: pass width_px/height_px for a file without the image size",
                    path=p,
                    key=key,
                )
            size[key] = chosen
        model = distortion_model
        if model is None and "distortion_model" in keys:
            node = root.getNode("distortion_model")
            if not node.isString():
                raise CalibrationValueError("must be a string", path=p,
                                            key="distortion_model")
            model = node.string()
        if model is None:
            model = "rational_polynomial" if D.size == 8 else "plumb_bob"
        if model not in DISTORTION_MODELS or D.size not in DISTORTION_MODELS[model]:
            raise UnsupportedDistortionError(
                f"{D.size} coefficients with model {model!r}; supported: "
                + ", ".join(f"{m} {n}" for m, n in DISTORTION_MODELS.items()),
                path=p,
                key="distortion_coefficients",
            )
        return cls(K.reshape(3, 3), D, size["image_width"], size["image_height"], model, p)

    def to_opencv_yaml(self, path: str | Path) -> None:
        """Write the model in OpenCV's layout (readable by :meth:`from_opencv_yaml` and by
        OpenCV's samples). The ``distortion_model`` key is written only when it is not implied
        by the number of coefficients."""
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        try:
            fs.write("image_width", self.width_px)
            fs.write("image_height", self.height_px)
            fs.write("camera_matrix", np.array(self.K))
            fs.write("distortion_coefficients", np.array(self.D).reshape(-1, 1))
            if self.is_fisheye:
                fs.write("distortion_model", self.distortion_model)
        finally:
            fs.release()


def load_camera(
    source: str | Path | Mapping[str, Any], **kwargs: Any
) -> CameraModel:
    """A path (OpenCV YAML/JSON) or a mapping of ``foxglove.CameraCalibration`` fields."""
    if isinstance(source, Mapping):
        return CameraModel.from_fields(**dict(source))
    return CameraModel.from_opencv_yaml(source, **kwargs)


# ---------------------------------------------------------------------- FileStorage helpers
def _open_storage(
    path: Path, error: type[CalibrationError] | type[SettingsError] = CalibrationFileError
) -> cv2.FileStorage:
    """Open an OpenCV FileStorage file for reading; ``error`` (path named) when impossible."""
    p = str(path)
    if not path.is_file():
        raise error("no such file", path=p)
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise error(f"cannot read: {exc}", path=p) from exc
    if len(raw) > MAX_FILE_BYTES:
        raise error(f"larger than {MAX_FILE_BYTES} bytes: not a calibration file", path=p)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"not UTF-8 text (byte {exc.start}): not an OpenCV YAML/JSON file",
                    path=p) from exc
    if "\x00" in text:
        raise error("binary content, not an OpenCV YAML/JSON file", path=p)
    try:
        fs = cv2.FileStorage(p, cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        cause = exc.__cause__ if isinstance(exc, SystemError) and exc.__cause__ else exc
        raise error(
            f"not a readable OpenCV FileStorage file: {_cv_message(cause)}", path=p
        ) from exc
    if not fs.isOpened():
        raise error("OpenCV cannot open it (not YAML/JSON/XML?)", path=p)
    return fs


def _cv_message(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


def _read_seq(node: cv2.FileNode, path: str, key: str) -> list[float]:
    if not node.isSeq():
        raise CalibrationValueError("expected a list of numbers", path=path, key=key)
    vals: list[float] = []
    for i in range(node.size()):
        item = node.at(i)
        if not (item.isReal() or item.isInt()):
            raise CalibrationValueError(f"element {i} is not a number", path=path, key=key)
        vals.append(float(item.real()))
    return vals


def _read_matrix(node: cv2.FileNode, path: str, key: str) -> np.ndarray:
    """An ``!!opencv-matrix`` / ROS ``{rows, cols, data}`` map, or a plain list; checks the
    element count against rows x cols. Never calls ``FileNode.mat()`` (which asserts)."""
    if node.isSeq():
        return np.asarray(_read_seq(node, path, key), dtype=np.float64)
    if not node.isMap():
        raise CalibrationValueError("expected a matrix (rows, cols, data) or a list", path=path,
                                    key=key)
    sub = set(node.keys())
    if "data" not in sub:
        raise CalibrationKeyError("matrix without 'data'", path=path, key=f"{key}.data")
    data = np.asarray(_read_seq(node.getNode("data"), path, f"{key}.data"), dtype=np.float64)
    if "rows" in sub and "cols" in sub:
        rows = _read_int(node.getNode("rows"), path, f"{key}.rows")
        cols = _read_int(node.getNode("cols"), path, f"{key}.cols")
        if rows * cols != data.size:
            raise CalibrationValueError(
                f"rows x cols = {rows} x {cols} but {data.size} data values", path=path, key=key
            )
        return data.reshape(rows, cols) if data.size else data
    return data


def _read_int(node: cv2.FileNode, path: str, key: str) -> int:
    if not (node.isInt() or node.isReal()):
        raise CalibrationValueError("expected an integer", path=path, key=key)
    v = float(node.real())
    if not v.is_integer() or v < 0:
        raise CalibrationValueError(f"expected a non-negative integer, got {v}", path=path,
                                    key=key)
    return int(v)
