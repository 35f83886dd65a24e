"""Chi-square and gamma quantiles and the NEES, without importing ``scipy.stats``.

``scipy.stats`` costs about 0.5-0.9 s to import (its distribution tables), and
``filterpy.stats`` imports it; a 90 s replay is meant to take under 9 s. The quantiles here are
the same special functions ``scipy.stats`` evaluates (``chi2.ppf(p, k) = 2 gammaincinv(k/2, p)``
and ``gamma.ppf(q, a, scale=s) = s gammaincinv(a, q)``) and equal them bit for bit; the NEES is
``filterpy.stats.NEES`` vectorised (the inverses of all steps in one batched call), equal to it
to rounding (1e-13 relative: the last sum is not BLAS's dot).
tests/slam/test_stats.py checks all three against the libraries themselves.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import gammaincinv


def chi2_ppf(p: ArrayLike, dof: ArrayLike) -> np.ndarray:
    """The chi-square quantile ``scipy.stats.chi2.ppf(p, dof)`` (NaN where it is NaN)."""
    p_a = np.asarray(p, dtype=float)
    k = np.asarray(dof, dtype=float)
    with np.errstate(invalid="ignore"):
        out = 2.0 * gammaincinv(k / 2.0, p_a)
    return np.where((k > 0) & (p_a >= 0.0) & (p_a <= 1.0), out, np.nan)


def gamma_ppf(q: ArrayLike, shape: ArrayLike, scale: ArrayLike = 1.0) -> np.ndarray:
    """The gamma quantile ``scipy.stats.gamma.ppf(q, shape, scale=scale)`` (NaN where it is
    NaN)."""
    q_a = np.asarray(q, dtype=float)
    a = np.asarray(shape, dtype=float)
    s = np.asarray(scale, dtype=float)
    with np.errstate(invalid="ignore"):
        out = s * gammaincinv(a, q_a)
    return np.where((a > 0) & (s > 0) & (q_a >= 0.0) & (q_a <= 1.0), out, np.nan)


def nees(errors: ArrayLike, covariances: ArrayLike) -> np.ndarray:
    """``e_k^T P_k^-1 e_k`` for each row of ``errors`` (K, n) with ``covariances`` (K, n, n):
    what ``filterpy.stats.NEES(errors, 0, covariances)`` gives, without its loop in Python."""
    e = np.asarray(errors, dtype=float)
    p = np.asarray(covariances, dtype=float)
    if e.shape[0] == 0:
        return np.zeros(0)
    row = np.matmul(e[:, None, :], np.linalg.inv(p))[:, 0, :]
    return np.sum(row * e, axis=1)
