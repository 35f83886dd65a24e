"""Consistency and accuracy measures: pose NEES with chi-square bounds, RMSE, map error."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.geometry import wrap_angle
from slam.stats import chi2_ppf, nees


def nees_bounds(n_runs: int, dof: int = 3, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the NEES averaged over ``n_runs`` runs:
    ``chi2.ppf([(1 - c)/2, (1 + c)/2], dof * n_runs) / n_runs``; N = 50 gives
    [2.3597, 3.7160] for a 3-DOF pose."""
    a = (1.0 - confidence) / 2.0
    lo, hi = chi2_ppf([a, 1.0 - a], dof * n_runs) / n_runs
    return float(lo), float(hi)


def pose_errors(true_poses: np.ndarray, est_poses: np.ndarray) -> np.ndarray:
    """true - estimate (K, 3), heading error wrapped."""
    e = np.asarray(true_poses, float) - np.asarray(est_poses, float)
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def pose_nees(true_poses: np.ndarray, est_poses: np.ndarray, pose_covs: np.ndarray) -> np.ndarray:
    """NEES (K,) of each pose estimate, heading error wrapped: ``filterpy.stats.NEES`` of the
    wrapped errors (filterpy's own difference does not wrap angles), as :func:`slam.stats.nees`
    computes it without importing ``scipy.stats``."""
    e = pose_errors(true_poses, est_poses)
    if e.shape[0] == 0:
        return np.zeros(0)
    return nees(e, np.asarray(pose_covs, float))


@dataclass(frozen=True)
class NeesFractions:
    """Fractions of steps with the average NEES inside the bounds, above them (optimistic:
    the filter is over-confident) and below them (conservative). The paper uses these two
    words the other way round; these are the standard meanings."""

    inside: float
    above: float
    below: float
    lower_bound: float
    upper_bound: float


def nees_fractions(mean_nees: np.ndarray, lower: float, upper: float) -> NeesFractions:
    m = np.asarray(mean_nees, float)
    m = m[~np.isnan(m)]
    if m.size == 0:
        return NeesFractions(0.0, 0.0, 0.0, lower, upper)
    above = float(np.mean(m > upper))
    below = float(np.mean(m < lower))
    return NeesFractions(1.0 - above - below, above, below, lower, upper)


def pose_rmse(true_poses: np.ndarray, est_poses: np.ndarray) -> tuple[float, float]:
    """(position RMSE in m, heading RMSE in rad) over the steps."""
    e = pose_errors(true_poses, est_poses)
    if e.shape[0] == 0:
        return 0.0, 0.0
    return (
        float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
        float(np.sqrt(np.mean(e[:, 2] ** 2))),
    )


def map_errors(
    est_landmarks: np.ndarray, slot_owner: np.ndarray, true_landmarks: np.ndarray
) -> np.ndarray:
    """Distance (N,) of each map slot to the true landmark it was created from."""
    est = np.asarray(est_landmarks, float).reshape(-1, 2)
    if est.shape[0] == 0:
        return np.zeros(0)
    truth = np.asarray(true_landmarks, float)[np.asarray(slot_owner, dtype=int)]
    return np.hypot(*(est - truth).T)
