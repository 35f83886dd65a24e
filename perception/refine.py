"""Corner refinement by edge-line fitting (``refinement="lines"`` of the marker extractor).

OpenCV's ``cornerSubPix`` places a corner at the saddle of the image intensity, which blur
pulls inwards along the diagonal (0.2-0.3 px at a blur sigma of 0.7 px) and which the white
quiet zone's own corner, one module away, pulls further on small markers. The edges of the
black square are better defined: across an edge, a symmetric blur leaves the half-way level
where the edge is. So per edge of the quad: sample ``PROFILES`` intensity profiles across it
(bilinear, one ``cv2.remap`` for all markers of a frame), locate the dark-to-light half-way
crossing in each to sub-pixel precision, undistort these edge points to normalised coordinates
(where the marker's straight edges are straight lines again, whatever the lens), fit a line
(total least squares, refitted once without outliers), and intersect consecutive lines.

A marker whose refinement fails (an edge with fewer than 4 crossings, an edge whose inliers
are not a line within 0.5 px, a corner moving more than half a module) keeps OpenCV's corners.
Measured in docs/perception.md: corner error on rendered frames and the board residual on the
real ChArUco photos, against OpenCV's refinements.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from perception.camera import CameraModel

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
_DU = float(_U[1] - _U[0])  # the sample spacing, in half search ranges
_SXX_T = float(np.sum((_T - _T.mean()) ** 2))
_NEXT = np.array([1, 2, 3, 0])  # the next corner (clockwise)
_PREV = np.array([3, 0, 1, 2])
_MID = SAMPLES // 2
_DIST = np.abs(np.arange(SAMPLES - 1) + 0.5 - _MID)  # a crossing's distance from the middle
_FLIP = np.array([1.0, -1.0])
_PHASE = np.array([np.pi, np.pi / 2])  # sin(a + pi) = -sin a, sin(a + pi / 2) = cos a
#: (M K, 3): (t_k, u_m, 1), sample by sample
_TU1 = np.column_stack([np.tile(_T, SAMPLES), np.repeat(_U, PROFILES),
                        np.ones(PROFILES * SAMPLES)])
#: the crossings (M - 1) by distance from the middle, the lower first when as near; a
#: crossing's rank in that order (M - 1, 1); the crossing of each rank, and 0 for "none"
_BY_DIST = np.argsort(_DIST, kind="stable")
_RANK_COL = np.argsort(_BY_DIST, kind="stable")[:, None]
_J_OF_RANK = np.append(_BY_DIST, 0)
#: the (lower) median's place among c sorted values: max(c - 1, 0) // 2, for c = 0 .. K
_MEDIAN_AT = np.maximum(np.arange(PROFILES + 1) - 1, 0) // 2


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
        if ok.all():
            again, ok2 = _refine_once(gray, result, start, camera, modules)
            if ok2.all():
                result = again
            else:
                result[ok2] = again[ok2]
            continue
        again, ok2 = _refine_once(gray, result[ok], start[ok], camera, modules)
        idx = np.nonzero(ok)[0]
        result[idx[ok2]] = again[ok2]
    return result, ok


def _refine_once(
    gray: np.ndarray, c: np.ndarray, origin: np.ndarray, camera: CameraModel, modules: int
) -> tuple[np.ndarray, np.ndarray]:
    """One pass from corners ``c``; the shift limit is measured from ``origin``. All edges of
    all markers in one array pass (N markers: 4 N edges, 4 N K profiles, one ``cv2.remap``).
    (Few array operations: each costs ~1-3 us at a frame's few markers; the same floating-point
    operations in the same order as a plain transcription, tests/perception's reference.)"""
    n = c.shape[0]
    if n == 0:
        return c.copy(), np.zeros(0, dtype=bool)
    edge = c[:, _NEXT] - c  # (N, 4, 2): from corner i to corner i + 1
    length = np.sqrt((edge * edge).sum(axis=2))  # (N, 4)
    module = length.sum(axis=1) * (0.25 / modules)  # (N,): the mean side / modules
    # the checks, gathered per edge and reduced once after the fit: a marker is refined when
    # its module is >= 1.2 px and every edge is >= 4 px long, has >= 4 crossings, a fit and
    # an intersection with the next
    module_ok = module >= 1.2
    edge_ok = length >= 4.0
    d = edge / np.maximum(length, 1e-9)[:, :, None]
    out = d[..., ::-1] * _FLIP  # outward normal (dy, -dx) (clockwise, y down)
    half = np.minimum(np.maximum(0.7 * module, 1.5), 4.0)  # (N,)
    # the profiles' centres c + t_k edge, coordinate-major (N, 4, 2, K): the edge points
    # are computed and fitted in this layout (long inner loops, the same operations)
    base = c[..., None] + edge[..., None] * _T  # (N, 4, 2, K)
    # the samples c + t_k edge + u_m half out, (N, 4, M K, 2), as one product with c in it
    # ([t, u, 1] @ [edge; out half; c]: the same sums of products in the same order)
    axes = np.empty((n, 4, 3, 2))
    axes[:, :, 0] = edge
    axes[:, :, 1] = out * half[:, None, None]
    axes[:, :, 2] = c
    pts = _TU1 @ axes
    # uint8 sampling rounds to a grey level: < 0.01 px on an edge of 50 grey levels per px
    # sampled sample-major, (M, P) with P = 4 N K profiles: the per-profile steps below are
    # then operations on rows of P (the profiles' order is edge by edge, as ever)
    p_count = n * 4 * PROFILES
    grid = np.ascontiguousarray(
        pts.reshape(4 * n, SAMPLES, PROFILES, 2).transpose(1, 0, 2, 3), dtype=np.float32)
    prof = cv2.remap(gray, grid.reshape(SAMPLES, p_count, 2), None, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    dark = prof[: _MID + 1].min(axis=0)
    light = prof[_MID:].max(axis=0)
    level = 0.5 * (dark + light)
    above = prof >= level
    # per profile, the dark->light half-way crossing nearest the middle
    trans = above[1:] > above[:-1]  # (M - 1, P): below, then above
    # (the crossing of least rank: nearest the middle, the lower of two as near; none: 0)
    rank = np.where(trans, _RANK_COL, SAMPLES - 1).min(axis=0)
    j = _J_OF_RANK[rank]
    valid = (rank < SAMPLES - 1) & ((light - dark) > MIN_CONTRAST)
    cols = _rows(p_count, 1)
    lo = prof[j, cols]  # sample j of each profile, and the next
    hi = prof[j + 1, cols]
    step = hi > lo  # always so at a crossing
    frac = np.where(step, (level - lo) / np.where(step, hi - lo, 1.0), 0.5)
    cross = ((_U[j] + frac * _DU).reshape(n, 4, PROFILES)
             * half[:, None, None])  # (N, 4, K) px along the outward normal
    valid = valid.reshape(n, 4, PROFILES)
    counts = valid.sum(axis=2)  # (N, 4) (>= 4 for a fit: _fit_lines_t's ok says so too)
    edge_px = base + cross[:, :, None, :] * out[..., None]  # (N, 4, 2, K)
    if camera.is_pinhole:  # affine: every point at once (the fit weighs the unused by 0)
        norm_pts = camera.pinhole_normalize(edge_px, coord_axis=-2)
        # every marker's edges are fitted: each edge's fit is its own (the same numbers as
        # with a failed marker's edges left out), a failed marker's are not used
        use = valid
    else:  # only the used points of the markers not failed yet through the lens's iteration
        pre = module_ok & (edge_ok & (counts >= 4)).all(axis=1)
        use = valid if pre.all() else valid & pre[:, None, None]
        norm_pts = np.zeros((n, 4, 2, PROFILES))
        if use.any():
            np.swapaxes(norm_pts, 2, 3)[use] = camera.normalize(
                np.swapaxes(edge_px, 2, 3)[use])
        if use is not valid:
            counts = use.sum(axis=2)  # (0 for the failed: no fit)
    normal, offset, fit_ok = _fit_lines_t(norm_pts, use, 0.5 * (camera.fx + camera.fy),
                                          counts)
    edge_ok &= fit_ok
    # corner i joins edge i-1 (ending there) and edge i (starting there)
    nx, ny = normal[..., 0], normal[..., 1]
    n1 = normal[:, _PREV]
    n1x, n1y = n1[..., 0], n1[..., 1]
    c1 = offset[:, _PREV]
    det = n1x * ny - n1y * nx  # (N, 4)
    apart = np.abs(det) > 1e-6
    edge_ok &= apart
    ok = module_ok & edge_ok.all(axis=1)
    safe = np.where(apart, det, 1.0)
    xy = np.empty((n, 4, 2))
    xy[..., 0] = (c1 * ny - offset * n1y) / safe
    xy[..., 1] = (n1x * offset - nx * c1) / safe
    if not ok.any():
        return c.copy(), ok
    all_ok = bool(ok.all())
    if all_ok:
        refined = _project_corners(camera, xy)
        moved = refined - origin
        limit = MAX_SHIFT_MODULES * module + 0.5
    else:
        refined = _project_corners(camera, xy[ok])
        moved = refined - origin[ok]
        limit = MAX_SHIFT_MODULES * module[ok] + 0.5
    shift = np.sqrt((moved * moved).sum(axis=2)).max(axis=1)
    good = np.isfinite(refined).all(axis=(1, 2)) & (shift <= limit)
    if all_ok and good.all():
        return refined, ok
    result = c.copy()
    idx = np.nonzero(ok)[0]
    if good.all():
        result[idx] = refined
    else:
        ok[idx[~good]] = False
        result[idx[good]] = refined[good]
    return result, ok


def _project_corners(camera: CameraModel, xy: np.ndarray) -> np.ndarray:
    """(M, 4, 2) normalised corners -> pixels (:meth:`CameraModel.project_normalized`; a
    pinhole's affine map without its reshapes)."""
    if camera.is_pinhole:
        return camera.pinhole_project(xy)
    return camera.project_normalized(xy.reshape(-1, 2)).reshape(-1, 4, 2)


@functools.lru_cache(maxsize=64)
def _rows(count: int, stride: int) -> np.ndarray:
    """(count,) ``arange(count) * stride`` (read-only: shared)."""
    a = np.arange(count) * stride
    a.flags.writeable = False
    return a


def _tls_t(
    p: np.ndarray, w: np.ndarray, counts: np.ndarray, at_least_1: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines of points ``p`` (..., 2, K) (coordinate-major) with 0/1
    weights ``w`` (..., K) of ``counts`` (...,) ones each: unit normals (..., 2) and offsets
    (...,) of ``normal . x = c``. The centre's sums run point after point (as numpy sums a
    point-major (..., K, 2) array over its points), the moments' pairwise (as it sums a row).
    ``at_least_1``: ``np.maximum(counts, 1)`` when the caller has it."""
    wf = w.astype(np.float64)[..., None, :]
    if at_least_1 is None:
        at_least_1 = np.maximum(counts, 1)
    # (np.cumsum is add.accumulate; called directly, without cumsum's Python wrappers)
    centre = np.add.accumulate(p * wf, axis=-1)[..., -1] / at_least_1[..., None]
    dd = (p - centre[..., None]) * wf
    mom = np.empty(dd.shape[:-2] + (3, dd.shape[-1]))
    np.multiply(dd, dd, out=mom[..., :2, :])
    np.multiply(dd[..., 0, :], dd[..., 1, :], out=mom[..., 2, :])
    s = mom.sum(axis=-1)
    sxx, syy, sxy = s[..., 0], s[..., 1], s[..., 2]
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of the major axis
    normal = np.sin(theta[..., None] + _PHASE)  # (-sin, cos)
    return normal, (normal * centre).sum(axis=-1)


def _fit_lines(
    p: np.ndarray, valid: np.ndarray, px_per_unit: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per edge: the line, refitted once without the outliers (residual > max(3 MAD,
    0.3 px)); ``ok`` False when fewer than 4 points remain or the inliers' RMS distance
    exceeds 0.5 px. Points ``p`` (..., K, 2)."""
    return _fit_lines_t(p.swapaxes(-1, -2), valid, px_per_unit, valid.sum(axis=-1))


def _fit_lines_t(
    p: np.ndarray, valid: np.ndarray, px_per_unit: float, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_fit_lines` of coordinate-major points ``p`` (..., 2, K), ``counts`` =
    ``valid.sum(axis=-1)``."""
    px, py = p[..., 0, :], p[..., 1, :]
    at_least_1 = np.maximum(counts, 1)
    normal, c = _tls_t(p, valid, counts, at_least_1)
    r = np.abs(px * normal[..., 0, None] + py * normal[..., 1, None] - c[..., None]) \
        * px_per_unit
    r_in = np.where(valid, r, np.inf)
    k = r.shape[-1]
    srt = np.sort(r_in, axis=-1).reshape(-1)
    at = _MEDIAN_AT[counts] if k <= PROFILES else np.maximum(counts - 1, 0) // 2
    med = srt[_rows(counts.size, k) + at.reshape(-1)]
    tol = np.maximum(3.0 * 1.4826 * med.reshape(counts.shape), 0.3)
    w = valid & (r_in <= tol[..., None])
    cnt = counts
    if (w != valid).any():  # else the refit is the first fit
        cnt = w.sum(axis=-1)
        at_least_1 = np.maximum(cnt, 1)
        normal, c = _tls_t(p, w, cnt, at_least_1)
        r = np.abs(px * normal[..., 0, None] + py * normal[..., 1, None] - c[..., None]) \
            * px_per_unit
    rms = np.sqrt((r * r * w).sum(axis=-1) / at_least_1)
    return normal, c, (cnt >= 4) & (rms <= 0.5)


def line_corner_covariance(corners_px: np.ndarray) -> np.ndarray:
    """The (8, 8) correlation structure of corners from :func:`refine_corners_lines` (x0, y0,
    x1, y1, ...), scaled to a mean per-coordinate variance of 1.

    Each edge is fitted to ``PROFILES`` crossings with iid noise along its normal, so its
    offset (at the centroid) has variance 1/K and its angle 1/Sxx, independent; a corner is
    the intersection of the two lines meeting there, so adjacent corners share an edge's
    offset error (a common shift: correlated) and its angle error (opposite shifts). Under
    this structure the marker's scale, hence its range, is better determined than under iid
    corners of the same per-coordinate variance (about 2.5 times in standard deviation).
    One marker of :func:`line_corner_covariances`."""
    return line_corner_covariances(np.asarray(corners_px, dtype=np.float64).reshape(1, 4, 2))[0]


#: the flat (8 x 8) index of row 2 i + a, column PREV[i] (edge e1 of corner i) and column i
_M_E1 = np.array([16 * i + 8 * a + int(_PREV[i]) for i in range(4) for a in range(2)])
_M_E2 = np.array([16 * i + 8 * a + i for i in range(4) for a in range(2)])
_M_E1_4 = _M_E1 + 4  # (the same rows, the edges' angle columns)
_M_E2_4 = _M_E2 + 4


def line_corner_covariances(corners_px: np.ndarray) -> np.ndarray:
    """:func:`line_corner_covariance` of N markers (N, 4, 2) at once: (N, 8, 8)."""
    return line_corner_covariances_and_sides(corners_px)[0]


def line_corner_covariances_and_sides(corners_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`line_corner_covariances` (N, 8, 8) and the side lengths (N, 4) it computes on the
    way (side i from corner i to corner i + 1, px)."""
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
    g0 = -d2 / det[..., None]  # G[:, 0]: (N, 4, 2)
    g1 = d1 / det[..., None]  # G[:, 1]
    # u1 = delta_e1 + alpha_e1 * L_e1 / 2 (edge e1 ends here); u2 = delta_e2 - alpha_e2 L/2;
    # M (N, 8, 8) flat: row 2 i + a, columns e1, 4 + e1 (from g0) and i, 4 + i (from g1)
    M = np.zeros((n, 64))
    M[:, _M_E1] = g0.reshape(n, 8)
    M[:, _M_E1_4] = (g0 * (0.5 * length[:, _PREV])[..., None]).reshape(n, 8)
    # (the E2 entries are still 0 here: 0 + x, as the reference's +=, where -0.0 becomes 0.0)
    M[:, _M_E2] = g1.reshape(n, 8) + 0.0
    M[:, _M_E2_4] = (g1 * (-0.5 * length)[..., None]).reshape(n, 8) + 0.0
    Mf = M.reshape(n, 8, 8)
    var = np.concatenate([np.full((n, 4), 1.0 / PROFILES), 1.0 / (length**2 * _SXX_T)], axis=1)
    cov = (Mf * var[:, None, :]) @ Mf.transpose(0, 2, 1)
    return cov / cov.trace(axis1=1, axis2=2)[:, None, None] * 8.0, length
