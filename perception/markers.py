"""Fiducial markers (ArUco and AprilTag families) through ``cv2.aruco.ArucoDetector``.

Per marker: the pose by ``solvePnP`` (``SOLVEPNP_IPPE_SQUARE`` on the undistorted corners, then
weighted Gauss-Newton steps to the maximum-likelihood pose) for a known side length, the
landmark point in the optical frame, and its covariance by first-order propagation of the
corner noise (docs/perception.md):

    Sigma_pose = (J^T W J)^-1,   W = blockdiag((A_i^-1 A_i^-T sigma_px^2)^-1)

with J (8x6) the Jacobian of the normalised corner projections in the pose (rvec, tvec) and
A_i (2x2) the Jacobian of pixels in normalised coordinates at corner i (the lens). The range
variance then grows as range^4 / (f^2 side^2), i.e. it grows with range and shrinks with the
marker's size in pixels. Each detection has a quality (side in px, reprojection RMS,
OpenCV's confidence) and a gate; refused detections are returned, counted, with a reason.

Marker ids are returned in ``Detection.true_id`` (a ground-truth label), never used here.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perception._frames import check_frame, to_gray
from perception.camera import CameraModel, _open_storage
from perception.detection import Detection, Extraction, GatedDetection
from perception.errors import DetectorConfigError
from perception.refine import (
    line_corner_covariances,
    line_corner_covariances_and_sides,
    refine_corners_lines,
)

#: corner refinement names -> OpenCV's enum
REFINEMENTS: dict[str, int] = {
    "lines": cv2.aruco.CORNER_REFINE_NONE,  # then perception.refine (edge-line fit)
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}

#: keys of OpenCV's own sample ``detector_params.yml`` that OpenCV's reader ignores (they are
#: not fields of ``cv2.aruco.DetectorParameters`` in OpenCV >= 4.7); reported, not errors
LEGACY_PARAM_KEYS = frozenset(
    {"adaptiveThreshWinSize", "minMarkerDistance", "cameraMotionSpeed", "useGlobalThreshold"}
)

_NEXT = np.array([1, 2, 3, 0])  # the next corner of a marker (clockwise)

#: Gauss-Newton steps after IPPE (it converges in 1-2 from IPPE's start)
GN_STEPS = 3

_PARAM_FIELDS = frozenset(
    n for n in dir(cv2.aruco.DetectorParameters()) if not n.startswith("_")
    and not callable(getattr(cv2.aruco.DetectorParameters(), n))
)


def dictionary_names() -> tuple[str, ...]:
    """OpenCV's predefined dictionary names (``DICT_6X6_250``, ``DICT_APRILTAG_36h11``, ...)."""
    return tuple(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))


def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined dictionary ``name``; DetectorConfigError when unknown."""
    code = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        raise DetectorConfigError(
            f"unknown marker dictionary {name!r}; OpenCV has {', '.join(dictionary_names())}",
            key="dictionaries",
        )
    return cv2.aruco.getPredefinedDictionary(code)


@dataclass(frozen=True)
class MarkerSettings:
    """Settings of the marker extractor (units in the names; defaults in docs/perception.md).

    ``dictionaries``: OpenCV dictionary names searched, each with its own detector pass.
    ``marker_side_m``: side of the black square (the marker's outer black border), metres.
    ``corner_sigma_px``: standard deviation of a detected corner coordinate, pixels; the
    noise the covariance is propagated from (measured: docs/perception.md).
    ``axis_offset_m``: the landmark point lies this far behind the marker along its normal
    (half the post's width puts it on the post's axis, the same for every face); 0 = the
    marker centre.
    Gate: ``min_side_px`` (mean side), ``max_reprojection_error_px`` (RMS of the corners),
    ``max_range_m``.
    ``refinement``: corner refinement: "lines" (:mod:`perception.refine`, the default),
    or OpenCV's "none", "subpix", "contour", "apriltag".
    ``confidence``: compute OpenCV's per-marker confidence (``detectMarkersWithConfidence``,
    OpenCV >= 4.12; 3.5 ms more per dictionary on a 640x480 frame); else it is NaN.
    ``detector_params``: any field of ``cv2.aruco.DetectorParameters`` (OpenCV's names) to
    override, e.g. from :func:`load_detector_params`; applied after ``refinement``.
    """

    dictionaries: tuple[str, ...] = ("DICT_6X6_250",)
    marker_side_m: float = 0.20
    corner_sigma_px: float = 0.30
    axis_offset_m: float = 0.0
    min_side_px: float = 12.0
    max_reprojection_error_px: float = 1.0
    max_range_m: float = 30.0
    refinement: str = "lines"
    confidence: bool = False
    detector_params: Mapping[str, float | int | bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.dictionaries, str):
            object.__setattr__(self, "dictionaries", (self.dictionaries,))
        object.__setattr__(self, "dictionaries", tuple(self.dictionaries))
        if not self.dictionaries:
            raise DetectorConfigError("at least one dictionary is needed", key="dictionaries")
        for name in self.dictionaries:
            get_dictionary(name)
        for key in ("marker_side_m", "corner_sigma_px", "max_reprojection_error_px",
                    "max_range_m"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise DetectorConfigError(f"must be a finite number > 0, got {v!r}", key=key)
        for key in ("min_side_px", "axis_offset_m"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise DetectorConfigError(f"must be a finite number >= 0, got {v!r}", key=key)
        if self.refinement not in REFINEMENTS:
            raise DetectorConfigError(
                f"unknown refinement {self.refinement!r}; one of {sorted(REFINEMENTS)}",
                key="refinement",
            )
        object.__setattr__(self, "detector_params", dict(self.detector_params))
        make_detector_parameters(self.detector_params)  # validates names and types

    @classmethod
    def from_mapping(
        cls, cfg: Mapping[str, Any], *, base_dir: Path | None = None
    ) -> MarkerSettings:
        """From a config table with the field names; ``detector_params_file`` (a path to an
        OpenCV ``detector_params.yml``, relative to ``base_dir``) is read first, then
        ``detector_params`` entries override it."""
        known = set(cls.__dataclass_fields__) | {"detector_params_file"}
        unknown = set(cfg) - known
        if unknown:
            raise DetectorConfigError(f"unknown keys {sorted(unknown)}; known {sorted(known)}",
                                      key=sorted(unknown)[0])
        kw = {k: v for k, v in cfg.items() if k in cls.__dataclass_fields__}
        params: dict[str, float | int | bool] = {}
        if "detector_params_file" in cfg:
            p = Path(cfg["detector_params_file"])
            if base_dir is not None and not p.is_absolute():
                p = base_dir / p
            params.update(load_detector_params(p).params)
        params.update(dict(kw.pop("detector_params", {})))
        if "dictionaries" in kw:
            d = kw["dictionaries"]
            kw["dictionaries"] = (d,) if isinstance(d, str) else tuple(d)
        return cls(**kw, detector_params=params)


def make_detector_parameters(
    overrides: Mapping[str, float | int | bool], refinement: str | None = None
) -> cv2.aruco.DetectorParameters:
    """OpenCV's defaults, then ``refinement``, then ``overrides`` (OpenCV field names)."""
    params = cv2.aruco.DetectorParameters()
    if refinement is not None:
        params.cornerRefinementMethod = REFINEMENTS[refinement]
    for key, value in overrides.items():
        if key not in _PARAM_FIELDS:
            raise DetectorConfigError(
                "not a field of cv2.aruco.DetectorParameters", key=key
            )
        current = getattr(params, key)
        if isinstance(value, bool) and not isinstance(current, bool):
            raise DetectorConfigError(f"expected a number, got {value!r}", key=key)
        if isinstance(current, bool):
            if value not in (0, 1):
                raise DetectorConfigError(f"expected 0/1 or a bool, got {value!r}", key=key)
            value = bool(value)
        elif isinstance(current, int) and not (isinstance(value, int) or float(value).is_integer()):
            raise DetectorConfigError(f"expected an integer, got {value!r}", key=key)
        try:
            setattr(params, key, type(current)(value))
        except (TypeError, ValueError, OverflowError, cv2.error) as exc:
            raise DetectorConfigError(f"bad value {value!r}: {exc}", key=key) from exc
    return params


@dataclass(frozen=True)
class DetectorParamsFile:
    """The entries read from an OpenCV ``detector_params.yml``; ``ignored``: the legacy keys
    OpenCV's own reader ignores too (see :data:`LEGACY_PARAM_KEYS`)."""

    params: dict[str, float | int | bool]
    ignored: tuple[str, ...]


def load_detector_params(path: str | Path) -> DetectorParamsFile:
    """Read OpenCV's ``detector_params.yml`` (FileStorage YAML/JSON). Unknown keys other than
    the legacy ones are errors naming the file and key (OpenCV's reader would ignore a typo)."""
    p = Path(path)
    fs = _open_storage(p, DetectorConfigError)
    try:
        root = fs.root()
        if not root.isMap():
            raise DetectorConfigError("expected a map of parameter: value", path=str(p))
        params: dict[str, float | int | bool] = {}
        ignored: list[str] = []
        names: tuple[str, ...] = tuple(root.keys())
        for key in names:
            node = root.getNode(key)
            if key in LEGACY_PARAM_KEYS:
                ignored.append(key)
                continue
            if key not in _PARAM_FIELDS:
                raise DetectorConfigError("not a field of cv2.aruco.DetectorParameters",
                                          path=str(p), key=key)
            if node.isInt():
                params[key] = int(node.real())
            elif node.isReal():
                params[key] = float(node.real())
            else:
                raise DetectorConfigError("expected a number", path=str(p), key=key)
        try:
            make_detector_parameters(params)
        except DetectorConfigError as exc:
            raise DetectorConfigError(exc.message, path=str(p), key=exc.key) from exc
        return DetectorParamsFile(params, tuple(ignored))
    except (cv2.error, UnicodeDecodeError, SystemError) as exc:
        raise DetectorConfigError(f"unreadable content: {exc}", path=str(p)) from exc
    finally:
        fs.release()


def normalize_detections(
    corners: Any, ids: Any
) -> tuple[np.ndarray, np.ndarray]:
    """cv2's ``(corners, ids)`` in whatever form the release returns (``ids`` None or an
    empty array when nothing is found, shape (N, 1) or (N,), corners a tuple of (1, 4, 2))
    -> corners (N, 4, 2) float64 and ids (N,) int64."""
    if ids is None or len(corners) == 0:
        return np.zeros((0, 4, 2)), np.zeros(0, dtype=np.int64)
    ids_arr = np.asarray(ids, dtype=np.int64).reshape(-1)
    try:  # one conversion when every corner set has the same shape (all releases so far)
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    except ValueError:
        c = np.asarray([np.asarray(ci, dtype=np.float64).reshape(4, 2) for ci in corners])
    if c.shape[0] != ids_arr.shape[0]:
        raise DetectorConfigError(
            f"OpenCV returned {c.shape[0]} corner sets for {ids_arr.shape[0]} ids"
        )
    return c, ids_arr


def marker_object_points(side_m: float) -> np.ndarray:
    """The 4 corners in the marker frame (x right, y up, z out of the marker towards the
    viewer), in OpenCV's order (top-left, top-right, bottom-right, bottom-left), as
    ``SOLVEPNP_IPPE_SQUARE`` requires."""
    h = side_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@functools.lru_cache(maxsize=8)
def _object_points(side_m: float) -> np.ndarray:
    """:func:`marker_object_points`, made once per side length (read-only: shared)."""
    obj = marker_object_points(side_m)
    obj.flags.writeable = False
    return obj


@dataclass(frozen=True, eq=False)
class MarkerPose:
    """The fitted pose of one marker (marker -> camera), its 6x6 covariance (rvec, tvec), the
    RMS reprojection error of the 4 corners in pixels, and IPPE's other pose (the planar
    ambiguity: the normal mirrored about the line of sight) with the probability that it,
    not the chosen one, is the true pose: ``exp(-chi2_alt / 2)`` normalised against the chosen
    pose's, chi2 under the corner noise model (0 when there is no other pose)."""

    rvec: np.ndarray
    tvec: np.ndarray
    cov_pose: np.ndarray
    reprojection_error_px: float
    alt_rvec: np.ndarray | None = None
    alt_tvec: np.ndarray | None = None
    alt_probability: float = 0.0


_EYE3 = np.eye(3)


@functools.lru_cache(maxsize=1)
def _jacobian_columns() -> int:
    """The columns of ``cv2.projectPoints``'s Jacobian without distortion coefficients
    (rvec, tvec, f, c, then the distortion's: 15 in OpenCV 4.x and 5.x)."""
    _, jac = cv2.projectPoints(_object_points(1.0), np.zeros(3), np.array([0.0, 0.0, 1.0]),
                               _EYE3, None)
    return int(np.asarray(jac).shape[1])


def _gauss_newton(
    obj: np.ndarray, target: np.ndarray, W: np.ndarray, poses: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted Gauss-Newton of ``GN_STEPS`` steps from poses (M, 6) (rvec, tvec) for
    targets (M, 8) with weights (M, 8, 8): (poses, info = J^T W J (M, 6, 6), cost (M,), the
    projected normalised corners (M, 4, 2), ok (M,): False where the information matrix was
    singular or the pose is not finite). The projections and their Jacobians J (8x6, analytic)
    are OpenCV's ``projectPoints`` (a call per pose: faster than array operations at the few
    poses of a frame); the normal equations of all poses are solved at once."""
    poses = np.array(poses, dtype=np.float64)
    m = poses.shape[0]
    ok = np.ones(m, dtype=bool)
    # OpenCV writes each pose's projections and Jacobian into these (its output arguments of
    # the returned shapes: no copies); J is the Jacobian's first 6 columns (rvec, tvec)
    proj_buf = np.empty((m, 4, 1, 2))
    jac_buf = np.empty((m, 8, _jacobian_columns()))
    proj = proj_buf.reshape(m, 8)
    J = np.empty((m, 8, 6))
    Jt = J.transpose(0, 2, 1)  # (a view: J^T of every pose as J is overwritten)
    jac6 = jac_buf[:, :, :6]
    # per pose: its rvec and tvec (views of poses, updated in place) and its outputs
    views = [(poses[k, :3], poses[k, 3:], proj_buf[k], jac_buf[k]) for k in range(m)]
    for it in range(GN_STEPS + 1):
        for rk, tk, pk, jk in views:
            p, jac = cv2.projectPoints(obj, rk, tk, _EYE3, None, pk, jk)
            if p is not pk:  # (a binding that returns new arrays)
                pk[...] = np.asarray(p).reshape(pk.shape)
            if jac is not jk:
                jk[...] = jac
        J[...] = jac6
        JtW = Jt @ W
        info = JtW @ J
        r = target - proj
        if it == GN_STEPS:
            break
        g = JtW @ r[:, :, None]
        try:
            delta = np.linalg.solve(info, g)[:, :, 0]
        except np.linalg.LinAlgError:
            delta = np.zeros((m, 6))
            for k in range(m):
                try:
                    delta[k] = np.linalg.solve(info[k], g[k, :, 0])
                except np.linalg.LinAlgError:
                    ok[k] = False
        poses += delta
    ok &= np.isfinite(poses).all(axis=1)
    cost = (r[:, None, :] @ W @ r[:, :, None])[:, 0, 0]
    return poses, info, cost, proj.reshape(-1, 4, 2), ok


def estimate_marker_pose(
    corners_px: np.ndarray,
    camera: CameraModel,
    side_m: float,
    corner_sigma_px: float,
    corner_structure: np.ndarray | None = None,
) -> MarkerPose | None:
    """IPPE_SQUARE on the undistorted corners, then weighted Gauss-Newton steps from each of
    its (up to two) poses to the maximum-likelihood pose, and the first-order covariance of
    the better one. The corner noise (pixels) has covariance ``corner_sigma_px**2 *
    corner_structure`` (8x8, order x0, y0, x1, ...; None = identity: iid corners), mapped to
    normalised coordinates through the lens at each corner. None when the geometry is
    degenerate (no solution in front of the camera, or a singular information matrix).
    One marker of :func:`estimate_marker_poses`."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(1, 4, 2)
    structure = None if corner_structure is None else np.asarray(
        corner_structure, dtype=np.float64).reshape(1, 8, 8)
    return estimate_marker_poses(c, camera, side_m, corner_sigma_px, structure)[0]


def estimate_marker_poses(
    corners_px: np.ndarray,
    camera: CameraModel,
    side_m: float,
    corner_sigma_px: float,
    corner_structures: np.ndarray | None = None,
) -> list[MarkerPose | None]:
    """:func:`estimate_marker_pose` of N markers (N, 4, 2) at once (one frame's: the
    undistortion, the Gauss-Newton steps of all their IPPE poses and the covariances are
    array operations over all of them; only IPPE is a call per marker).
    ``corner_structures`` (N, 8, 8) or None (identity for all)."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    N = c.shape[0]
    out: list[MarkerPose | None] = [None] * N
    if N == 0:
        return out
    if camera.is_pinhole:  # (CameraModel.normalize's pinhole map, without reshapes)
        n = camera.pinhole_normalize(c)
    else:
        n = camera.normalize(c.reshape(-1, 2)).reshape(N, 4, 2)
    obj = _object_points(side_m)
    owner: list[int] = []
    starts_rt: list[np.ndarray] = []  # each pose's rvec, then its tvec, (3, 1) each
    for i in range(N):
        try:
            count, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                obj, n[i].reshape(4, 1, 2), _EYE3, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        except cv2.error:
            continue
        count = int(count)
        owner += [i] * count
        for k in range(count):
            starts_rt += (rvecs[k], tvecs[k])
    if not owner:
        return out
    # (3, 2 M) columns rvec, tvec of each pose -> (M, 6) rows (rvec, tvec): the same values
    starts = np.concatenate(starts_rt, axis=1, dtype=np.float64).T.reshape(-1, 6)
    # weights: the inverse covariance of the normalised corners, per unit sigma^2:
    # cov_n = A^-1 S A^-T with A block-diagonal (A_i = d px / d normalised), so W = A^T S^-1 A
    Ab: np.ndarray
    if camera.is_pinhole:  # the same A at every corner: one (8, 8) for all (broadcast)
        Ab = _pinhole_lens_block(camera.fx, camera.fy)
        Abt = Ab.T
    else:
        A = camera.pixel_jacobian(n.reshape(-1, 2)).reshape(N, 4, 2, 2)
        Ab = np.zeros((N, 8, 8))
        Ab[:, _BLOCK_ROW, _BLOCK_COL] = A.reshape(N, 16)
        Abt = Ab.transpose(0, 2, 1)
    usable = None  # all
    if corner_structures is None:
        W = np.broadcast_to(Abt @ Ab, (N, 8, 8))
    else:
        S = np.asarray(corner_structures, dtype=np.float64).reshape(N, 8, 8)
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            S_inv = np.zeros_like(S)
            usable = np.ones(N, dtype=bool)
            for i in range(N):
                try:
                    S_inv[i] = np.linalg.inv(S[i])
                except np.linalg.LinAlgError:
                    usable[i] = False
        W = Abt @ S_inv @ Ab
    own = np.array(owner)
    if usable is not None:  # the poses of markers whose structure is singular are left out
        keep = usable[own]
        own, starts = own[keep], starts[keep]
        if own.size == 0:
            return out
    poses, info, cost, proj, ok = _gauss_newton(obj, n.reshape(N, 8)[own], W[own], starts)
    ok &= poses[:, 5] > 0
    # per marker its fits, the better (lower cost) first
    fits: list[list[int]] = [[] for _ in range(N)]
    for f, i in zip(np.nonzero(ok)[0].tolist(), own[ok].tolist()):
        fits[i].append(f)
    cost_l = cost.tolist()
    orders = [sorted(f, key=cost_l.__getitem__) for f in fits]
    best_l = [o[0] for o in orders if o]
    if not best_l:
        return out
    best = np.array(best_l, dtype=np.int64)
    info_b = info[best] / corner_sigma_px**2
    eig = np.linalg.eigvalsh(info_b)
    good = np.isfinite(eig).all(axis=1) & (eig[:, 0] > eig[:, -1] * 1e-14)
    good_l = good.tolist()
    if all(good_l):  # (the same inverse as of the selection below, without the copies)
        inv = np.linalg.inv(info_b)
        cov = 0.5 * (inv + inv.transpose(0, 2, 1))
    else:
        cov = np.full_like(info_b, np.nan)
        if any(good_l):
            inv = np.linalg.inv(info_b[good])
            cov[good] = 0.5 * (inv + np.swapaxes(inv, 1, 2))
    who = own[best]
    if camera.is_pinhole:  # (CameraModel.project_normalized's pinhole map, without reshapes)
        reproj = camera.pinhole_project(proj[best]) - c[who]
    else:
        reproj = camera.project_normalized(proj[best].reshape(-1, 2)).reshape(-1, 4, 2) - c[who]
    rms = np.sqrt((reproj * reproj).sum(axis=2).sum(axis=1) * 0.25)  # RMS of the 4
    rms_l = rms.tolist()
    for b, (i, g) in enumerate(zip(who.tolist(), good_l)):
        if not g:
            continue
        order = orders[i]
        pose = poses[order[0]]
        alt_r = alt_t = None
        p_alt = 0.0
        if len(order) > 1:
            alt = poses[order[1]]
            d = alt - pose
            # (np.linalg.norm of a vector: the square root of its dot product with itself)
            if math.sqrt(d.dot(d)) > 1e-6:
                d_chi2 = (cost_l[order[1]] - cost_l[order[0]]) / corner_sigma_px**2
                p_alt = 1.0 / (1.0 + math.exp(min(0.5 * d_chi2, 700.0)))
                alt_r, alt_t = alt[:3].copy(), alt[3:].copy()
        out[i] = MarkerPose(pose[:3].copy(), pose[3:].copy(), cov[b], rms_l[b],
                            alt_r, alt_t, p_alt)
    return out


#: the 2x2 blocks of the 8x8 block-diagonal lens Jacobian: (row, col) of A[i, a, b]
_BLOCK_ROW = np.array([2 * i + a for i in range(4) for a in range(2) for _ in range(2)])
_BLOCK_COL = np.array([2 * i + b for i in range(4) for _ in range(2) for b in range(2)])


@functools.lru_cache(maxsize=16)
def _pinhole_lens_block(fx: float, fy: float) -> np.ndarray:
    """The 8x8 block-diagonal lens Jacobian of a pinhole (diag(fx, fy) at each corner, as
    :meth:`CameraModel.pixel_jacobian` gives it; read-only: shared)."""
    Ab = np.zeros((8, 8))
    Ab[_BLOCK_ROW, _BLOCK_COL] = np.tile([fx, 0.0, 0.0, fy], 4)
    Ab.flags.writeable = False
    return Ab


#: G (3, 6) of :func:`landmark_point` before its rotation columns: [0 | I]
_G_TVEC = np.concatenate([np.zeros((3, 3)), np.eye(3)], axis=1)


def landmark_point(
    pose: MarkerPose, axis_offset_m: float, *, include_ambiguity: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """The landmark point ``tvec - axis_offset_m * (marker normal)`` and its 3x3 covariance:
    first order in the pose (the offset along the normal carries the orientation's
    uncertainty), plus ``p * d d^T`` where d is the point of IPPE's other pose minus this one
    and p its probability (``include_ambiguity``)."""
    R, dR = cv2.Rodrigues(pose.rvec)  # dR: (3, 9), d(R row-major) / d(rvec)
    o = np.array([0.0, 0.0, -axis_offset_m])
    point = pose.tvec + R @ o
    G = _G_TVEC.copy()  # d point / d tvec: the identity
    if axis_offset_m:  # column k: d(R o)/d rvec_k, the three at once
        G[:, :3] = (dR.reshape(3, 3, 3) @ o).T
    cov = G @ pose.cov_pose @ G.T
    if include_ambiguity and pose.alt_rvec is not None and pose.alt_tvec is not None:
        R2, _ = cv2.Rodrigues(pose.alt_rvec)
        d = pose.alt_tvec + R2 @ o - point
        cov = cov + pose.alt_probability * (d[:, None] * d)  # (the outer product d d^T)
    return point, cov


def _range(point: np.ndarray) -> float:
    """``Detection.range_m`` of a point (3,) (:func:`polar_camera`'s, without the angles)."""
    x, y, z = point.tolist()
    return math.sqrt(x * x + y * y + z * z)


class MarkerExtractor:
    """``extract(frame) -> Extraction`` of fiducial markers.

    The camera model may change per frame (zoom): pass ``camera=`` to :meth:`extract`.
    """

    def __init__(self, camera: CameraModel, settings: MarkerSettings | None = None) -> None:
        self.camera = camera
        self.settings = settings or MarkerSettings()
        params = make_detector_parameters(self.settings.detector_params,
                                          refinement=self.settings.refinement)
        if "cornerRefinementMethod" in self.settings.detector_params:
            params.cornerRefinementMethod = int(
                self.settings.detector_params["cornerRefinementMethod"]
            )
        self._detectors = [
            (name, cv2.aruco.ArucoDetector(get_dictionary(name), params))
            for name in self.settings.dictionaries
        ]
        self._modules = {
            name: int(get_dictionary(name).markerSize) + 2 * int(params.markerBorderBits)
            for name in self.settings.dictionaries
        }
        self._lines = self.settings.refinement == "lines" and (
            "cornerRefinementMethod" not in self.settings.detector_params
        )
        self._with_confidence = self.settings.confidence and hasattr(
            cv2.aruco.ArucoDetector, "detectMarkersWithConfidence")
        # several dictionaries in one pass (the quads are found once): OpenCV >= 4.11
        self._multi: cv2.aruco.ArucoDetector | None = None
        if (len(self._detectors) > 1 and not self._with_confidence
                and hasattr(cv2.aruco.ArucoDetector, "detectMarkersMultiDict")):
            self._multi = cv2.aruco.ArucoDetector(get_dictionary(self.settings.dictionaries[0]),
                                                  params)
            self._multi.setDictionaries([get_dictionary(n) for n in self.settings.dictionaries])

    def with_settings(self, **changes: Any) -> MarkerExtractor:
        return MarkerExtractor(self.camera, replace(self.settings, **changes))

    def detect_corners(
        self, image: np.ndarray, camera: CameraModel | None = None
    ) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, int]]:
        """Per dictionary: (name, corners (N, 4, 2), ids (N,), confidence (N,), n_rejected);
        corners refined as the settings say."""
        return [r[:5] for r in self._detect(image, camera or self.camera)]

    def _detect(
        self, image: np.ndarray, cam: CameraModel
    ) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]]:
        gray = to_gray(check_frame(image, None))
        raw: list[tuple[str, Any, Any, Any, int]] = []
        if self._multi is not None:
            corners, ids, rejected, dict_idx = self._multi.detectMarkersMultiDict(gray)
            c_all, i_all = normalize_detections(corners, ids)
            which = np.asarray(dict_idx, dtype=np.int64).reshape(-1)[: len(i_all)]
            n_rej = len(rejected) if rejected is not None else 0
            for k, (name, _) in enumerate(self._detectors):
                sel = which == k
                raw.append((name, c_all[sel], i_all[sel], None, n_rej if k == 0 else 0))
        else:
            for name, det in self._detectors:
                if self._with_confidence:
                    corners, ids, conf, rejected = det.detectMarkersWithConfidence(gray)
                else:
                    corners, ids, rejected = det.detectMarkers(gray)
                    conf = None
                c, i = normalize_detections(corners, ids)
                raw.append((name, c, i, conf, len(rejected) if rejected is not None else 0))
        out = []
        for name, c, i, conf, n_rej in raw:
            refined = np.zeros(c.shape[0], dtype=bool)
            if self._lines and c.shape[0]:
                c, refined = refine_corners_lines(gray, c, cam, self._modules[name])
            cf = (
                np.asarray(conf, dtype=np.float64).reshape(-1)
                if conf is not None and len(i)
                else np.full(len(i), np.nan)
            )
            out.append((name, c, i, cf, n_rej, refined))
        return out

    def extract(self, image: np.ndarray, camera: CameraModel | None = None) -> Extraction:
        cam = camera or self.camera
        check_frame(image, cam)
        s = self.settings
        accepted: list[Detection] = []
        gated: list[GatedDetection] = []
        rejected = 0
        for name, corners, ids, conf, n_rej, refined in self._detect(image, cam):
            rejected += n_rej
            if not len(ids):
                continue
            if refined.all():  # (the structures' side lengths are the same numbers)
                structures, lengths = line_corner_covariances_and_sides(corners)
                sides = lengths.mean(axis=1)
            else:
                sides = np.sqrt(((corners - corners[:, _NEXT]) ** 2).sum(axis=2)).mean(axis=1)
                structures = None  # iid corners (identity) where the lines did not refine them
                if refined.any():
                    structures = np.tile(np.eye(8), (len(ids), 1, 1))
                    structures[refined] = line_corner_covariances(corners[refined])
            poses = estimate_marker_poses(corners, cam, s.marker_side_m, s.corner_sigma_px,
                                          structures)
            for c, marker_id, cf, side, pose in zip(corners, ids, conf, sides, poses):
                side_px = float(side)
                if pose is None:
                    det = Detection("marker", name, int(marker_id), np.full(3, np.nan),
                                    np.full((3, 3), np.nan), c, side_px, math.nan, float(cf))
                    gated.append(GatedDetection(det, "degenerate"))
                    continue
                point, cov = landmark_point(pose, s.axis_offset_m)
                det = Detection("marker", name, int(marker_id), point, cov, c, side_px,
                                pose.reprojection_error_px, float(cf), pose.rvec)
                reason = None
                if side_px < s.min_side_px:
                    reason = "small"
                elif pose.reprojection_error_px > s.max_reprojection_error_px:
                    reason = "reprojection"
                elif _range(point) > s.max_range_m:
                    reason = "range"
                if reason is None:
                    accepted.append(det)
                else:
                    gated.append(GatedDetection(det, reason))
        return Extraction(tuple(accepted), tuple(gated), rejected)
