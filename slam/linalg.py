"""The small linear algebra the filter and every associator share, vectorised, in one place.

Measurements are 2-D (range-bearing or a point in the robot frame) and landmarks are 2-D
points, so most blocks are 2 x 2: a batch of k of them is an array (k, 2, 2). These helpers
build the joint matrices of k observations without Python loops and evaluate batched 2 x 2
quadratic forms in closed form (no factorisation per block).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs
from scipy.linalg.lapack import dtrtrs as _trtrs

from slam.errors import CovarianceError


def block_diag2(blocks: np.ndarray) -> np.ndarray:
    """The block-diagonal (2k, 2k) matrix of k (2, 2) blocks (k, 2, 2)."""
    k = blocks.shape[0]
    out = np.zeros((2 * k, 2 * k))
    out.reshape(k, 2, k, 2)[np.arange(k), :, np.arange(k), :] = blocks
    return out


def stacked_jacobian(h_pose: np.ndarray, h_lm: np.ndarray) -> np.ndarray:
    """The joint Jacobian (2k, 3 + 2k) of k observations (``h_pose`` (k, 2, 3), ``h_lm``
    (k, 2, 2)) over the state columns of the pose followed by the k landmarks in order
    (:meth:`slam.ekf.EkfSlam.state_indices`)."""
    k = h_pose.shape[0]
    hc = np.zeros((2 * k, 3 + 2 * k))
    hc[:, :3] = h_pose.reshape(2 * k, 3)
    hc[:, 3:].reshape(k, 2, k, 2)[np.arange(k), :, np.arange(k), :] = h_lm
    return hc


def pair_indices(first: np.ndarray) -> np.ndarray:
    """``(f, f + 1)`` for each ``f`` in ``first``, flattened (2n,): the state rows of the 2-D
    landmarks whose first rows are ``first``."""
    first = np.asarray(first, dtype=np.intp)
    return (first[:, None] + np.arange(2)).reshape(-1)


def submatrix(a: np.ndarray, rows: Any, cols: Any) -> np.ndarray:
    """``a[np.ix_(rows, cols)]``: the rows ``rows`` and columns ``cols`` of ``a``. For two 1-D
    integer index arrays the same gather through broadcast indices, without ``np.ix_``'s
    conversions (which cost more than the gather of a scan's few rows); anything else (lists,
    masks, empty sequences) through ``np.ix_`` itself."""
    r, c = np.asarray(rows), np.asarray(cols)
    if r.ndim == c.ndim == 1 and r.dtype.kind in "iu" and c.dtype.kind in "iu":
        return a[r[:, None], c]
    return a[np.ix_(rows, cols)]


#: the row and column offsets of a 2 x 2 block, for one gather of many blocks
_BLOCK_ROWS = np.array([[0, 0], [1, 1]], dtype=np.intp)
_BLOCK_COLS = np.array([[0, 1], [0, 1]], dtype=np.intp)


def blocks2(p: np.ndarray, first: np.ndarray) -> np.ndarray:
    """The (n, 2, 2) diagonal blocks ``p[f:f+2, f:f+2]`` of a square matrix, one per ``f``."""
    f = np.asarray(first, dtype=np.intp).reshape(-1, 1, 1)
    return np.asarray(p[f + _BLOCK_ROWS, f + _BLOCK_COLS], dtype=float)  # one gather


def semidefinite_problem(q: np.ndarray, rtol: float = 1e-9) -> str | None:
    """Why the square matrix ``q`` is not a covariance (finite, symmetric and positive
    semi-definite to ``rtol`` of its largest entry: smallest eigenvalue >= -rtol * scale), or
    None when it is one. A Cholesky factorisation of ``q + rtol * scale * I`` that succeeds
    settles the common cases, singular ones included (an odometry covariance has rank 2):
    its smallest eigenvalue is then above ``-rtol * scale`` to rounding (1e-16 of the scale).
    Only a matrix it refuses pays for the eigenvalues, which decide as before (a motion step
    is checked at 100 Hz)."""
    if not np.isfinite(q).all():
        return "not finite"
    scale = max(1e-300, float(abs(q).max(initial=0.0)))
    if float(abs(q - q.T).max(initial=0.0)) > rtol * scale:
        return "not symmetric"
    try:
        np.linalg.cholesky(q + (rtol * scale) * np.eye(q.shape[0]))
        return None
    except np.linalg.LinAlgError:
        w = float(np.linalg.eigvalsh(0.5 * (q + q.T))[0]) if q.size else 0.0
        if w < -rtol * scale:
            return f"not positive semi-definite (smallest eigenvalue {w:.3g})"
    return None


#: below this scale the shift ``rtol * scale`` of the fast 3 x 3 check loses precision
_FAST_MIN_SCALE = 1e-280


def semidefinite_problem3(q: np.ndarray, rtol: float = 1e-9) -> str | None:
    """:func:`semidefinite_problem` of a (3, 3) matrix, the same answer, with the common case
    in plain floats (an odometry covariance at 100 Hz: numpy's per-call cost is most of it).

    The shortcut takes only what it can settle for certain: a finite matrix that is symmetric
    to ``rtol`` of its largest entry and whose Cholesky factorisation of ``q + rtol scale I``
    in floats has every pivot above ``rtol scale / 2``. A positive semi-definite matrix has
    pivots of at least ``rtol scale`` there (they bound the smallest eigenvalue from above),
    so the half margin is far beyond the factorisation's rounding (1e-16 of the scale):
    LAPACK's factorisation of the same matrix succeeds too, and :func:`semidefinite_problem`
    returns None. Everything else (non-finite, asymmetric, a pivot below the margin, a tiny
    scale) goes to :func:`semidefinite_problem` itself."""
    if q.shape != (3, 3):
        return semidefinite_problem(q, rtol)
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = q.ravel().tolist()
    # a NaN or an infinity makes the sum non-finite (so may a huge finite entry): full check
    if not math.isfinite(a00 + a01 + a02 + a10 + a11 + a12 + a20 + a21 + a22):
        return semidefinite_problem(q, rtol)
    scale = max(abs(a00), abs(a01), abs(a02), abs(a10), abs(a11), abs(a12), abs(a20),
                abs(a21), abs(a22))
    if scale < _FAST_MIN_SCALE:
        return semidefinite_problem(q, rtol)
    tol = rtol * scale
    if max(abs(a01 - a10), abs(a02 - a20), abs(a12 - a21)) > tol:
        return "not symmetric"
    half = 0.5 * tol
    d0 = a00 + tol
    if not d0 > half:
        return semidefinite_problem(q, rtol)
    l0 = math.sqrt(d0)
    l10, l20 = a10 / l0, a20 / l0
    d1 = a11 + tol - l10 * l10
    if not d1 > half:
        return semidefinite_problem(q, rtol)
    l21 = (a21 - l20 * l10) / math.sqrt(d1)
    d2 = a22 + tol - l20 * l20 - l21 * l21
    if not d2 > half:
        return semidefinite_problem(q, rtol)
    return None


def symmetrise(a: np.ndarray) -> np.ndarray:
    """``(A + A') / 2`` over the last two axes."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def mahalanobis2(nu: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances ``nu' C^-1 nu`` of 2-D residuals ``nu`` (..., 2) under
    2 x 2 covariances ``cov`` (..., 2, 2) (broadcast against each other), in closed form:
    ``(c11 n0^2 - (c01 + c10) n0 n1 + c00 n1^2) / det C``; ``inf`` where ``det C <= 0`` (a
    covariance that is not positive definite is compatible with nothing).

    Up to :data:`_MAHALANOBIS_FLOATS_MAX` distances of float64 arrays of matching shapes (no
    broadcasting) in plain floats: the same IEEE operations in the same order (``x**2`` is
    numpy's ``x * x``), so the same numbers, without numpy's per-call cost (half of a replay's
    calls are of 1 to 9 distances)."""
    if (type(nu) is np.ndarray and type(cov) is np.ndarray and nu.dtype == np.float64
            and cov.dtype == np.float64 and nu.shape[-1:] == (2,)
            and cov.shape == nu.shape + (2,)
            and nu.size <= 2 * _MAHALANOBIS_FLOATS_MAX):
        return _mahalanobis2_floats(nu, cov)
    a, b, c, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 0], cov[..., 1, 1]
    det = a * d - b * c
    n0, n1 = nu[..., 0], nu[..., 1]
    num = d * n0**2 - (b + c) * n0 * n1 + a * n1**2
    out = np.full(num.shape, np.inf)
    np.divide(num, det, out=out, where=det > 0.0)  # divides only where positive definite
    return out


#: up to this many distances :func:`mahalanobis2` works in plain floats
_MAHALANOBIS_FLOATS_MAX = 12


def _mahalanobis2_floats(nu: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """:func:`mahalanobis2` of float64 ``nu`` (..., 2) and ``cov`` (..., 2, 2) of the same
    leading shape, one distance at a time in plain floats (the same numbers as its arrays)."""
    out = [mahalanobis2_float(n0, n1, a, b, c, d)
           for (n0, n1), (a, b, c, d) in zip(nu.reshape(-1, 2).tolist(),
                                             cov.reshape(-1, 4).tolist())]
    return np.array(out, dtype=float).reshape(nu.shape[:-1])


def mahalanobis2_float(n0: float, n1: float, a: float, b: float, c: float, d: float) -> float:
    """One distance of :func:`mahalanobis2` in plain floats: residual (n0, n1), covariance
    [[a, b], [c, d]]; the same IEEE operations in the same order as its arrays."""
    det = a * d - b * c
    num = d * (n0 * n0) - (b + c) * n0 * n1 + a * (n1 * n1)
    return num / det if det > 0.0 else math.inf


def marginal_innovation_covariances(
    h_pose: np.ndarray,
    h_lm: np.ndarray,
    p_rr: np.ndarray,
    p_rl: np.ndarray,
    p_ll: np.ndarray,
) -> np.ndarray:
    """``H P H'`` (n, 2, 2) of n single observations, each of one landmark, from the pose
    block ``p_rr`` (3, 3), the pose-landmark blocks ``p_rl`` (n, 3, 2) and the landmark blocks
    ``p_ll`` (n, 2, 2): ``Hr Prr Hr' + Hr Prl Hl' + (Hr Prl Hl')' + Hl Pll Hl'``, symmetrised.
    Measurement noise is not included."""
    cross = h_pose @ p_rl @ h_lm.transpose(0, 2, 1)
    s = h_pose @ p_rr @ h_pose.transpose(0, 2, 1) + cross + cross.transpose(0, 2, 1)
    s += h_lm @ p_ll @ h_lm.transpose(0, 2, 1)
    return 0.5 * (s + s.transpose(0, 2, 1))


def whitened_gain(
    s: np.ndarray, pht: np.ndarray, nu: np.ndarray, not_pd: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Cholesky form of a Kalman update with innovation ``nu`` (m,), its covariance ``s``
    (m, m) and ``P H'`` ``pht`` (n, m): ``(L, W1, y)`` with ``s = L L'``, ``W1 = P H' L^-T``
    and ``y = L^-1 nu``, so that the update is ``x += W1 y``, ``P -= W1 W1'`` and the NIS is
    ``y'y``. :class:`CovarianceError` ``not_pd`` if ``s`` is not positive definite."""
    if not (_plain_system(s, nu) and type(pht) is np.ndarray and pht.dtype == np.float64
            and pht.ndim == 2 and pht.shape[1] == s.shape[0] and np.isfinite(pht).all()):
        return _whitened_gain_scipy(s, pht, nu, not_pd)  # scipy's checks and errors
    # the LAPACK calls scipy.linalg.cholesky and solve_triangular make for these arrays (the
    # same numbers), without their wrappers' validation, which costs more than the work on a
    # scan's few pairings: potrf returns a Fortran-ordered factor, so trtrs solves with it as
    # it is (no transposed system)
    chol, info = _potrf(s, lower=1, overwrite_a=0, clean=1)
    if info > 0:
        raise CovarianceError(not_pd)
    if info < 0 or not chol.flags.f_contiguous:
        return _whitened_gain_scipy(s, pht, nu, not_pd)
    w1t, info_w = _trtrs(chol, pht.T, overwrite_b=False, lower=True, trans=0, unitdiag=False)
    y, info_y = _trtrs(chol, nu, overwrite_b=False, lower=True, trans=0, unitdiag=False)
    if info_w or info_y:
        return _whitened_gain_scipy(s, pht, nu, not_pd)
    return chol, w1t.T, y


def _whitened_gain_scipy(
    s: np.ndarray, pht: np.ndarray, nu: np.ndarray, not_pd: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`whitened_gain` through scipy.linalg (its input checks and errors)."""
    try:
        chol = scipy.linalg.cholesky(s, lower=True)
    except np.linalg.LinAlgError as exc:
        raise CovarianceError(not_pd) from exc
    w1 = scipy.linalg.solve_triangular(chol, pht.T, lower=True).T
    y = scipy.linalg.solve_triangular(chol, nu, lower=True)
    return chol, w1, y


def _plain_system(s: Any, nu: Any) -> bool:
    """``s`` a finite float64 (m, m) array and ``nu`` a finite float64 (m,), m >= 1: what
    the direct LAPACK paths take (anything else goes through scipy.linalg's checks)."""
    return (type(s) is type(nu) is np.ndarray and s.dtype == nu.dtype == np.float64
            and s.ndim == 2 and nu.ndim == 1 and 0 < s.shape[0] == s.shape[1] == nu.shape[0]
            and bool(np.isfinite(s).all()) and bool(np.isfinite(nu).all()))


def inverse_quadratic_form(s: np.ndarray, nu: np.ndarray) -> float:
    """``nu' S^-1 nu`` by the Cholesky factorisation of ``s`` (a joint NIS), ``inf`` when
    ``s`` is not positive definite: the numbers of ``scipy.linalg.cho_factor(s,
    lower=True)`` and ``cho_solve`` (the same LAPACK calls, potrf then potrs, without their
    wrappers; scipy's own path, checks and errors for anything but plain finite arrays)."""
    if _plain_system(s, nu):
        chol, info = _potrf(s, lower=1, overwrite_a=0, clean=0)
        if info > 0:
            return math.inf
        if info == 0:
            x, info = _potrs(chol, nu, lower=1, overwrite_b=0)
            if info == 0:
                return float(nu @ x)
    try:
        factor = scipy.linalg.cho_factor(s, lower=True)
    except np.linalg.LinAlgError:
        return math.inf
    return float(nu @ scipy.linalg.cho_solve(factor, nu))
