"""Trajectories against the truth: association by time, SE(2) alignment, absolute trajectory
error (ATE), as evo's ``evo_ape`` computes them.

- :func:`associate_by_time`: each estimate stamp paired with the nearest truth stamp within
  ``max_diff_ns`` (evo's ``associate_trajectories``, default 0.01 s); estimates without one
  are left out and counted.
- :func:`align_se2`: the rotation and translation (no scale) that best map the estimated
  positions onto the true ones in least squares (Umeyama's method in 2-D, as
  ``evo_ape --align``; evo aligns in SE(3), which for planar paths is this).
- :func:`ate`: the RMSE (and mean, median, max) of the position errors, after that alignment
  (``align=True``, evo's ``--align``) or in the estimate's own frame (``align=False``, plain
  ``evo_ape``); :class:`Ate` says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam.errors import ModelError
from slam.geometry import wrap_angle

#: evo's default maximum time difference for associating two trajectories (0.01 s)
DEFAULT_MAX_DIFF_NS = 10_000_000


@dataclass(frozen=True)
class Trajectory:
    """Poses (n, 3) ``(x_m, y_m, heading_rad)`` at increasing ``stamps_ns`` (n,)."""

    stamps_ns: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        p = np.asarray(self.poses, dtype=float).reshape(-1, 3)
        if t.shape[0] != p.shape[0]:
            raise ModelError(f"{t.shape[0]} stamps for {p.shape[0]} poses")
        if t.size > 1 and np.any(np.diff(t) < 0):
            raise ModelError("trajectory stamps must be in non-decreasing order")
        if not np.all(np.isfinite(p)):
            raise ModelError("trajectory poses must be finite")
        object.__setattr__(self, "stamps_ns", t)
        object.__setattr__(self, "poses", p)

    def __len__(self) -> int:
        return int(self.stamps_ns.size)


def associate_by_time(
    est_ns: np.ndarray, ref_ns: np.ndarray, max_diff_ns: int = DEFAULT_MAX_DIFF_NS
) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i_est, i_ref)`` of the estimates with a reference stamp within
    ``max_diff_ns`` (the nearest one; ``ref_ns`` sorted)."""
    est = np.asarray(est_ns, dtype=np.int64)
    ref = np.asarray(ref_ns, dtype=np.int64)
    if ref.size == 0 or est.size == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    right = np.clip(np.searchsorted(ref, est), 0, ref.size - 1)
    left = np.clip(right - 1, 0, ref.size - 1)
    pick = np.where(np.abs(ref[left] - est) <= np.abs(ref[right] - est), left, right)
    ok = np.abs(ref[pick] - est) <= max_diff_ns
    return np.flatnonzero(ok).astype(np.intp), pick[ok].astype(np.intp)


def align_se2(est_xy: np.ndarray, true_xy: np.ndarray) -> tuple[float, np.ndarray]:
    """The rotation ``phi`` (rad) and translation ``t`` (2,) minimising
    ``sum |R(phi) est + t - true|^2`` (Umeyama, no scale)."""
    a = np.asarray(est_xy, dtype=float).reshape(-1, 2)
    b = np.asarray(true_xy, dtype=float).reshape(-1, 2)
    if a.shape != b.shape or a.shape[0] == 0:
        raise ModelError(f"align_se2 needs two (n >= 1, 2) arrays, got {a.shape}, {b.shape}")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    da, db = a - ca, b - cb
    # the optimal rotation of the centred points: atan2(sum cross, sum dot)
    phi = math.atan2(float(np.sum(da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0])),
                     float(np.sum(da[:, 0] * db[:, 0] + da[:, 1] * db[:, 1])))
    c, s = math.cos(phi), math.sin(phi)
    rot = np.array([[c, -s], [s, c]])
    return phi, cb - rot @ ca


@dataclass(frozen=True)
class Ate:
    """Absolute trajectory error over ``n`` associated poses: position RMSE, mean, median and
    max (m), heading RMSE (rad); ``aligned``: after :func:`align_se2` (then ``rotation_rad`` and
    ``translation_m`` are the alignment), else in the estimate's own frame. ``unmatched``:
    estimates with no truth within the time tolerance."""

    rmse_m: float
    mean_m: float
    median_m: float
    max_m: float
    heading_rmse_rad: float
    n: int
    aligned: bool
    rotation_rad: float
    translation_m: tuple[float, float]
    unmatched: int = 0


def ate(
    est: Trajectory,
    truth: Trajectory,
    *,
    align: bool = True,
    max_diff_ns: int = DEFAULT_MAX_DIFF_NS,
) -> Ate:
    """The :class:`Ate` of ``est`` against ``truth`` (poses associated by time)."""
    i_est, i_ref = associate_by_time(est.stamps_ns, truth.stamps_ns, max_diff_ns)
    if i_est.size == 0:
        raise ModelError("no estimate has a true pose within the time tolerance")
    p = est.poses[i_est]
    q = truth.poses[i_ref]
    phi, t = (0.0, np.zeros(2))
    if align:
        phi, t = align_se2(p[:, :2], q[:, :2])
    c, s = math.cos(phi), math.sin(phi)
    xy = p[:, :2] @ np.array([[c, -s], [s, c]]).T + t
    err = np.hypot(*(xy - q[:, :2]).T)
    dth = wrap_angle(p[:, 2] + phi - q[:, 2])
    return Ate(
        rmse_m=float(np.sqrt(np.mean(err**2))), mean_m=float(np.mean(err)),
        median_m=float(np.median(err)), max_m=float(np.max(err)),
        heading_rmse_rad=float(np.sqrt(np.mean(np.asarray(dth) ** 2))), n=int(i_est.size),
        aligned=align, rotation_rad=float(phi), translation_m=(float(t[0]), float(t[1])),
        unmatched=int(len(est) - i_est.size),
    )
