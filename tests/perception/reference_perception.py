"""The perception's numerical core as it was before its array operations were cut
(perception.refine, perception.markers, perception.robot_frame at 27f46b3), kept verbatim as the
reference the fast code must equal bit for bit (tests/perception/test_perception_fastpaths.py)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import cv2
import numpy as np

from perception.camera import CameraModel
from perception.detection import Detection
from perception.errors import SettingsError
from perception.markers import GN_STEPS, MarkerPose, _object_points
from perception.robot_frame import OPTICAL_TO_HEAD, HeadMount, RobotObservation, rot_z

#: refinement passes (the second removes most of the dependence on OpenCV's integer corners:
#: on rendered 18 px markers the corner noise falls from 0.08 to 0.025 px)
PASSES = 2
#: profiles per edge, and samples per profile
PROFILES = 16
SAMPLES = 17
#: fraction of each edge near the corners left out of the fit
EDGE_MARGIN = 0.12
#: minimum dark-to-light step across an edge (grey levels) for a profile to count
MIN_CONTRAST = 20.0
#: a refined corner farther than this from OpenCV's (in modules, plus 0.5 px) is refused
MAX_SHIFT_MODULES = 0.5

_U = np.linspace(-1.0, 1.0, SAMPLES)  # samples along a profile, in half search ranges
_T = np.linspace(EDGE_MARGIN, 1.0 - EDGE_MARGIN, PROFILES)  # profiles along an edge
_SXX_T = float(np.sum((_T - _T.mean()) ** 2))
_NEXT = np.array([1, 2, 3, 0])  # the next corner (clockwise)
_PREV = np.array([3, 0, 1, 2])
_MID = SAMPLES // 2
_DIST = np.abs(np.arange(SAMPLES - 1) + 0.5 - _MID)  # a crossing's distance from the middle
_FLIP = np.array([1.0, -1.0])
_PHASE = np.array([np.pi, np.pi / 2])  # sin(a + pi) = -sin a, sin(a + pi / 2) = cos a
#: (K M, 2): (t_k, u_m) of each sample, profile by profile
_TU = np.column_stack([np.repeat(_T, SAMPLES), np.tile(_U, PROFILES)])


def refine_corners_lines(
    gray: np.ndarray,
    corners_px: np.ndarray,
    camera: CameraModel,
    modules: int,
    passes: int = PASSES,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine (N, 4, 2) marker corners (OpenCV's order, pixels) on a grey uint8 frame.

    ``modules``: modules across a marker including its black border (8 for 6x6), which sets
    the search range across each edge (0.7 module, clipped to 1.5..4 px). ``passes``: the
    profiles of a later pass are placed on the previous pass's corners (a marker whose later
    pass fails keeps the earlier result).
    Returns the corners (N, 4, 2) (refined where that succeeded, else as given) and a bool
    (N,) mask of the refined markers."""
    start = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    result, ok = _refine_once(gray, start, start, camera, modules)
    for _ in range(passes - 1):
        if not ok.any():
            break
        again, ok2 = _refine_once(gray, result[ok], start[ok], camera, modules)
        idx = np.nonzero(ok)[0]
        result[idx[ok2]] = again[ok2]
    return result, ok


def _refine_once(
    gray: np.ndarray, c: np.ndarray, origin: np.ndarray, camera: CameraModel, modules: int
) -> tuple[np.ndarray, np.ndarray]:
    """One pass from corners ``c``; the shift limit is measured from ``origin``. All edges of
    all markers in one array pass (N markers: 4 N edges, 4 N K profiles, one ``cv2.remap``)."""
    n = c.shape[0]
    if n == 0:
        return c.copy(), np.zeros(0, dtype=bool)
    edge = c[:, _NEXT] - c  # (N, 4, 2): from corner i to corner i + 1
    length = np.sqrt((edge * edge).sum(axis=2))  # (N, 4)
    module = length.sum(axis=1) * (0.25 / modules)  # (N,): the mean side / modules
    ok = (module >= 1.2) & (length >= 4.0).all(axis=1)
    d = edge / np.maximum(length, 1e-9)[:, :, None]
    out = d[..., ::-1] * _FLIP  # outward normal (dy, -dx) (clockwise, y down)
    half = np.minimum(np.maximum(0.7 * module, 1.5), 4.0)  # (N,)
    base = c[:, :, None, :] + _T[:, None] * edge[:, :, None, :]  # (N, 4, K, 2)
    # the samples c + t_k edge + u_m half out, (N, 4, K M, 2), as one product
    axes = np.empty((n, 4, 2, 2))
    axes[:, :, 0] = edge
    axes[:, :, 1] = out * half[:, None, None]
    pts = c[:, :, None, :] + _TU @ axes
    # uint8 sampling rounds to a grey level: < 0.01 px on an edge of 50 grey levels per px
    prof = cv2.remap(gray, pts.astype(np.float32).reshape(n * 4 * PROFILES, SAMPLES, 2), None,
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = prof.reshape(n * 4 * PROFILES, SAMPLES).astype(np.float64)
    dark = prof[:, : _MID + 1].min(axis=1)
    light = prof[:, _MID:].max(axis=1)
    level = 0.5 * (dark + light)
    above = prof >= level[:, None]
    # per profile, the dark->light half-way crossing nearest the middle
    trans = above[:, 1:] > above[:, :-1]  # (P, M - 1): below, then above
    j = np.where(trans, _DIST, np.inf).argmin(axis=1)
    valid = trans.any(axis=1) & ((light - dark) > MIN_CONTRAST)
    rows = np.arange(j.size)
    lo = prof[rows, j]
    hi = prof[rows, j + 1]
    step = hi > lo  # always so at a crossing
    frac = np.where(step, (level - lo) / np.where(step, hi - lo, 1.0), 0.5)
    cross = ((_U[j] + frac * (_U[1] - _U[0])).reshape(n, 4, PROFILES)
             * half[:, None, None])  # (N, 4, K) px along the outward normal
    valid = valid.reshape(n, 4, PROFILES)
    ok &= (valid.sum(axis=2) >= 4).all(axis=1)
    edge_px = base + cross[..., None] * out[:, :, None, :]
    use = valid & ok[:, None, None]
    if camera.is_pinhole:  # affine: every point at once (the fit weighs the unused by 0)
        norm_pts = camera.normalize(edge_px.reshape(-1, 2)).reshape(n, 4, PROFILES, 2)
    else:  # only the used points through the lens's iteration
        norm_pts = np.zeros((n, 4, PROFILES, 2))
        if use.any():
            norm_pts[use] = camera.normalize(edge_px[use])
    normal, offset, fit_ok = _fit_lines(norm_pts, use, 0.5 * (camera.fx + camera.fy))
    ok &= fit_ok.all(axis=1)
    # corner i joins edge i-1 (ending there) and edge i (starting there)
    n1, c1 = normal[:, _PREV], offset[:, _PREV]
    det = n1[..., 0] * normal[..., 1] - n1[..., 1] * normal[..., 0]  # (N, 4)
    apart = np.abs(det) > 1e-6
    ok &= apart.all(axis=1)
    safe = np.where(apart, det, 1.0)
    xy = np.empty((n, 4, 2))
    xy[..., 0] = (c1 * normal[..., 1] - offset * n1[..., 1]) / safe
    xy[..., 1] = (n1[..., 0] * offset - normal[..., 0] * c1) / safe
    result = c.copy()
    if ok.any():
        refined = camera.project_normalized(xy[ok].reshape(-1, 2))
        refined = refined.reshape(-1, 4, 2)
        moved = refined - origin[ok]
        shift = np.sqrt((moved * moved).sum(axis=2)).max(axis=1)
        good = np.isfinite(refined).all(axis=(1, 2)) & (
            shift <= MAX_SHIFT_MODULES * module[ok] + 0.5
        )
        idx = np.nonzero(ok)[0]
        if good.all():
            result[idx] = refined
        else:
            ok[idx[~good]] = False
            result[idx[good]] = refined[good]
    return result, ok


def _tls(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines of points ``p`` (..., K, 2) with 0/1 weights ``w`` (..., K):
    unit normals (..., 2) and offsets (...,) of ``normal . x = c``."""
    wf = w.astype(np.float64)[..., None]
    centre = (p * wf).sum(axis=-2) / np.maximum(wf.sum(axis=-2), 1.0)
    dd = (p - centre[..., None, :]) * wf
    sq = dd * dd
    sxx = sq[..., 0].sum(axis=-1)
    syy = sq[..., 1].sum(axis=-1)
    sxy = (dd[..., 0] * dd[..., 1]).sum(axis=-1)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of the major axis
    normal = np.sin(theta[..., None] + _PHASE)  # (-sin, cos)
    return normal, (normal * centre).sum(axis=-1)


def _fit_lines(
    p: np.ndarray, valid: np.ndarray, px_per_unit: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per edge: the line, refitted once without the outliers (residual > max(3 MAD,
    0.3 px)); ``ok`` False when fewer than 4 points remain or the inliers' RMS distance
    exceeds 0.5 px."""
    normal, c = _tls(p, valid)
    r = np.abs((p * normal[..., None, :]).sum(axis=-1) - c[..., None]) * px_per_unit
    r_in = np.where(valid, r, np.inf)
    counts = valid.sum(axis=-1)
    srt = np.sort(r_in, axis=-1).reshape(-1, r.shape[-1])
    med = srt[np.arange(srt.shape[0]), (np.maximum(counts - 1, 0) // 2).reshape(-1)]
    tol = np.maximum(3.0 * 1.4826 * med.reshape(counts.shape), 0.3)
    w = valid & (r_in <= tol[..., None])
    if not np.array_equal(w, valid):  # else the refit is the first fit
        normal, c = _tls(p, w)
        r = np.abs((p * normal[..., None, :]).sum(axis=-1) - c[..., None]) * px_per_unit
    cnt = w.sum(axis=-1)
    rms = np.sqrt((r * r * w).sum(axis=-1) / np.maximum(cnt, 1))
    return normal, c, (cnt >= 4) & (rms <= 0.5)


def line_corner_covariances(corners_px: np.ndarray) -> np.ndarray:
    """:func:`line_corner_covariance` of N markers (N, 4, 2) at once: (N, 8, 8)."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    n = c.shape[0]
    d = c[:, _NEXT] - c
    length = np.sqrt((d * d).sum(axis=2))  # (N, 4)
    d = d / length[:, :, None]
    # corner i joins edge e1 = i - 1 (ending there) and edge e2 = i (starting there); its
    # shift from the edges' normal offsets (u1, u2) is G = [out_e1; out_e2]^-1, with the
    # outward normal out = (dy, -dx): G = [[-dx2, dx1], [-dy2, dy1]] / det
    d1, d2 = d[:, _PREV], d
    det = d1[..., 1] * (-d2[..., 0]) - (-d1[..., 0]) * d2[..., 1]  # (N, 4)
    g0 = np.stack([-d2[..., 0], -d2[..., 1]], axis=-1) / det[..., None]  # G[:, 0]: (N, 4, 2)
    g1 = np.stack([d1[..., 0], d1[..., 1]], axis=-1) / det[..., None]  # G[:, 1]
    # u1 = delta_e1 + alpha_e1 * L_e1 / 2 (edge e1 ends here); u2 = delta_e2 - alpha_e2 L/2
    M = np.zeros((n, 4, 2, 8))
    corner = np.arange(4)
    M[:, corner, :, _PREV] = np.swapaxes(g0, 0, 1)
    M[:, corner, :, 4 + _PREV] = np.swapaxes(g0 * (0.5 * length[:, _PREV])[..., None], 0, 1)
    M[:, corner, :, corner] += np.swapaxes(g1, 0, 1)
    M[:, corner, :, 4 + corner] += np.swapaxes(g1 * (-0.5 * length)[..., None], 0, 1)
    Mf = M.reshape(n, 8, 8)
    var = np.concatenate([np.full((n, 4), 1.0 / PROFILES), 1.0 / (length**2 * _SXX_T)], axis=1)
    cov = (Mf * var[:, None, :]) @ np.swapaxes(Mf, 1, 2)
    return cov / np.trace(cov, axis1=1, axis2=2)[:, None, None] * 8.0


_EYE3 = np.eye(3)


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
    proj = np.empty((m, 8))
    J = np.empty((m, 8, 6))
    for it in range(GN_STEPS + 1):
        for k in range(m):
            p, jac = cv2.projectPoints(obj, poses[k, :3], poses[k, 3:], _EYE3, None)
            proj[k] = p.reshape(8)
            J[k] = jac[:, :6]
        JtW = np.swapaxes(J, 1, 2) @ W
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
    n = camera.normalize(c.reshape(-1, 2)).reshape(N, 4, 2)
    obj = _object_points(side_m)
    owner: list[int] = []
    starts: list[np.ndarray] = []
    for i in range(N):
        try:
            count, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                obj, n[i].reshape(4, 1, 2), _EYE3, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        except cv2.error:
            continue
        for k in range(int(count)):
            owner.append(i)
            starts.append(np.concatenate([np.asarray(rvecs[k]).reshape(3),
                                          np.asarray(tvecs[k]).reshape(3)]))
    if not starts:
        return out
    # weights: the inverse covariance of the normalised corners, per unit sigma^2:
    # cov_n = A^-1 S A^-T with A block-diagonal (A_i = d px / d normalised), so W = A^T S^-1 A
    A = camera.pixel_jacobian(n.reshape(-1, 2)).reshape(N, 4, 2, 2)
    Ab = np.zeros((N, 8, 8))
    Ab[:, _BLOCK_ROW, _BLOCK_COL] = A.reshape(N, 16)
    usable = np.ones(N, dtype=bool)
    if corner_structures is None:
        W = np.swapaxes(Ab, 1, 2) @ Ab
    else:
        S = np.asarray(corner_structures, dtype=np.float64).reshape(N, 8, 8)
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            S_inv = np.zeros_like(S)
            for i in range(N):
                try:
                    S_inv[i] = np.linalg.inv(S[i])
                except np.linalg.LinAlgError:
                    usable[i] = False
        W = np.swapaxes(Ab, 1, 2) @ S_inv @ Ab
    own = np.array(owner)
    keep = usable[own]
    own = own[keep]
    if own.size == 0:
        return out
    poses, info, cost, proj, ok = _gauss_newton(obj, n.reshape(N, 8)[own], W[own],
                                                np.array(starts)[keep])
    ok &= poses[:, 5] > 0
    # per marker its fits, the better (lower cost) first
    fits: list[list[int]] = [[] for _ in range(N)]
    for f in np.nonzero(ok)[0]:
        fits[own[f]].append(int(f))
    best = np.array([sorted(f, key=lambda j: cost[j])[0] for f in fits if f], dtype=np.int64)
    if best.size == 0:
        return out
    info_b = info[best] / corner_sigma_px**2
    eig = np.linalg.eigvalsh(info_b)
    good = np.isfinite(eig).all(axis=1) & (eig[:, 0] > eig[:, -1] * 1e-14)
    cov = np.full_like(info_b, np.nan)
    if good.any():
        inv = np.linalg.inv(info_b[good])
        cov[good] = 0.5 * (inv + np.swapaxes(inv, 1, 2))
    who = own[best]
    reproj = camera.project_normalized(proj[best].reshape(-1, 2)).reshape(-1, 4, 2) - c[who]
    rms = np.sqrt((reproj * reproj).sum(axis=2).sum(axis=1) * 0.25)  # RMS of the 4
    for b, i in enumerate(who):
        if not good[b]:
            continue
        order = sorted(fits[i], key=lambda j: cost[j])
        pose = poses[order[0]]
        alt_r = alt_t = None
        p_alt = 0.0
        if len(order) > 1 and np.linalg.norm(poses[order[1]] - pose) > 1e-6:
            d_chi2 = (cost[order[1]] - cost[order[0]]) / corner_sigma_px**2
            p_alt = 1.0 / (1.0 + math.exp(min(0.5 * d_chi2, 700.0)))
            alt_r, alt_t = poses[order[1], :3].copy(), poses[order[1], 3:].copy()
        out[i] = MarkerPose(pose[:3].copy(), pose[3:].copy(), cov[b], float(rms[b]),
                            alt_r, alt_t, p_alt)
    return out


#: the 2x2 blocks of the 8x8 block-diagonal lens Jacobian: (row, col) of A[i, a, b]
_BLOCK_ROW = np.array([2 * i + a for i in range(4) for a in range(2) for _ in range(2)])
_BLOCK_COL = np.array([2 * i + b for i in range(4) for _ in range(2) for b in range(2)])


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
    G = np.zeros((3, 6))
    G[:, 3:] = _EYE3
    if axis_offset_m:
        for k in range(3):
            G[:, k] = dR[k].reshape(3, 3) @ o
    cov = G @ pose.cov_pose @ G.T
    if include_ambiguity and pose.alt_rvec is not None and pose.alt_tvec is not None:
        R2, _ = cv2.Rodrigues(pose.alt_rvec)
        d = pose.alt_tvec + R2 @ o - point
        cov = cov + pose.alt_probability * np.outer(d, d)
    return point, cov


def to_robot_frame(
    detections: Iterable[Detection],
    pan_rad: float,
    tilt_rad: float,
    mount: HeadMount,
    *,
    pan_std_rad: float = 0.0,
    tilt_std_rad: float = 0.0,
) -> list[RobotObservation]:
    """Detections (optical frame) -> observations in the robot frame (module docstring).

    A detection with a non-finite point, or less than 1 mm from the pan axis horizontally (no
    bearing), is skipped: callers count ``len(detections) - len(result)``."""
    for name, v in (("pan_rad", pan_rad), ("tilt_rad", tilt_rad),
                    ("pan_std_rad", pan_std_rad), ("tilt_std_rad", tilt_std_rad)):
        if not math.isfinite(v):
            raise SettingsError(f"must be finite, got {v}", key=name)
    if pan_std_rad < 0 or tilt_std_rad < 0:
        raise SettingsError("standard deviations must be >= 0", key="pan_std_rad")
    R = mount.head_rotation(pan_rad, tilt_rad)
    yaw = mount.yaw_rad + pan_rad
    # d R / d tilt: Rz * d(Ry(-(t0 + t)))/dt * C
    c, s = math.cos(-(mount.tilt_rad + tilt_rad)), math.sin(-(mount.tilt_rad + tilt_rad))
    dRy = -np.array([[-s, 0.0, c], [0.0, 0.0, 0.0], [-c, 0.0, -s]])
    dR_tilt = rot_z(yaw) @ dRy @ OPTICAL_TO_HEAD
    t = mount.translation_m
    out: list[RobotObservation] = []
    for det in detections:
        pc = np.asarray(det.point_cam_m, dtype=np.float64)
        if not np.all(np.isfinite(pc)):
            continue
        p_head = R @ pc  # relative to the mount point
        p = t + p_head
        rng = math.hypot(p[0], p[1])
        if rng < 1e-3:
            continue
        Jp = np.array([[p[0] / rng, p[1] / rng, 0.0], [-p[1] / rng**2, p[0] / rng**2, 0.0]])
        cov = Jp @ R @ det.cov_cam_m2 @ R.T @ Jp.T
        if pan_std_rad:
            dp = np.array([-p_head[1], p_head[0], 0.0])  # e_z x p_head
            g = Jp @ dp
            cov = cov + np.outer(g, g) * pan_std_rad**2
        if tilt_std_rad:
            g = Jp @ (dR_tilt @ pc)
            cov = cov + np.outer(g, g) * tilt_std_rad**2
        out.append(
            RobotObservation(
                rng, math.atan2(p[1], p[0]), 0.5 * (cov + cov.T), p, det.label, det.true_id,
                det.kind, det,
            )
        )
    return out


def blob_point(
    settings: Any, pts: np.ndarray, w: int, h: int, cam: CameraModel, height_m: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """The point and covariance of ``BlobExtractor._blob`` at a9d3323 (np.linalg.norm of the
    point), from the contour points (k, 2) and box size: None where it is degenerate."""
    from perception.blobs import EDGE_OFFSET_PX

    s = settings
    y_top = float(pts[:, 1].min()) - EDGE_OFFSET_PX
    y_bot = float(pts[:, 1].max()) + EDGE_OFFSET_PX
    m = cv2.moments(pts.astype(np.int32).reshape(-1, 1, 2))
    x0 = int(pts[:, 0].min())
    x_c = m["m10"] / m["m00"] if m["m00"] > 0 else x0 + (w - 1) / 2.0
    px = np.array([[x_c, y_top], [x_c, y_bot], [x_c, 0.5 * (y_top + y_bot)]])
    n = cam.normalize(px)
    yt, yb = n[0, 1], n[1, 1]
    xc = n[2, 0]
    h_n = yb - yt
    if not h_n > 0:
        return None
    Z = height_m / h_n
    ym = 0.5 * (yt + yb)
    point = np.array([xc * Z, ym * Z, Z])
    dZ_dyt, dZ_dyb = Z / h_n, -Z / h_n
    J = np.array(
        [
            [Z, xc * dZ_dyt, xc * dZ_dyb],
            [0.0, 0.5 * Z + ym * dZ_dyt, 0.5 * Z + ym * dZ_dyb],
            [0.0, dZ_dyt, dZ_dyb],
        ]
    )
    inv = np.linalg.inv(cam.pixel_jacobian(n))
    var_xc = (inv[2] @ inv[2].T)[0, 0] * s.edge_sigma_px**2
    var_yt = (inv[0] @ inv[0].T)[1, 1] * s.edge_sigma_px**2
    var_yb = (inv[1] @ inv[1].T)[1, 1] * s.edge_sigma_px**2
    cov = J @ np.diag([var_xc, var_yt, var_yb]) @ J.T
    ray = point / np.linalg.norm(point)
    if s.axis_offset_m:
        point = point + s.axis_offset_m * ray
    if s.range_sigma_frac:
        cov = cov + (s.range_sigma_frac * float(np.linalg.norm(point))) ** 2 * np.outer(
            ray, ray)
    return point, cov
