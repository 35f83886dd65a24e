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
- :func:`rpe`: the relative pose error per ``delta_m`` of travelled path, as
  ``evo_rpe --delta 1 --delta_unit m --pairs_from_reference`` computes it (module
  ``evo.core.metrics.RPE``): over the time-associated poses, the pairs ``(i, j)`` are
  consecutive pose indices where the true path travelled since the previous index first
  reaches ``delta_m`` (starting at the first pose); per pair the error pose
  ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` (Q true, P estimated), its translation norm (m) and its
  rotation angle (rad); the RMSE, mean, median and max of each over the pairs. No alignment
  (a relative error does not depend on the frame).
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
        if not np.isfinite(p).all():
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


#: the path travelled between the two poses of an RPE pair (m): evo_rpe --delta 1 --delta_unit m
DEFAULT_RPE_DELTA_M = 1.0


@dataclass(frozen=True)
class Rpe:
    """Relative pose error over ``n`` pairs of poses ``delta_m`` of true path apart
    (:func:`rpe`): translation RMSE, mean, median, max (m) and rotation RMSE, mean, max (rad).
    ``unmatched``: estimates with no truth within the time tolerance."""

    delta_m: float
    trans_rmse_m: float
    trans_mean_m: float
    trans_median_m: float
    trans_max_m: float
    rot_rmse_rad: float
    rot_mean_rad: float
    rot_max_rad: float
    n: int
    unmatched: int = 0


def path_pairs(xy: np.ndarray, delta_m: float) -> list[tuple[int, int]]:
    """Consecutive pairs of indices of the positions ``xy`` (n, 2): a new index each time the
    path travelled since the last one reaches ``delta_m`` (evo's ``filter_pairs_by_path``)."""
    ids = [0]
    travelled = 0.0
    steps = np.hypot(*np.diff(np.asarray(xy, dtype=float).reshape(-1, 2), axis=0).T)
    for i, step in enumerate(steps, start=1):
        travelled += float(step)
        if travelled >= delta_m:
            ids.append(i)
            travelled = 0.0
    return list(zip(ids, ids[1:]))


def _relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 b`` for SE(2) poses (k, 3): b in the frame of a."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack((c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[:, 2] - a[:, 2])))


def rpe(
    est: Trajectory,
    truth: Trajectory,
    *,
    delta_m: float = DEFAULT_RPE_DELTA_M,
    max_diff_ns: int = DEFAULT_MAX_DIFF_NS,
) -> Rpe:
    """The :class:`Rpe` of ``est`` against ``truth`` (module docstring). :class:`ModelError`
    when no pair of associated poses is ``delta_m`` of true path apart."""
    if not (math.isfinite(delta_m) and delta_m > 0):
        raise ModelError(f"RPE delta must be finite and > 0 m, got {delta_m}")
    i_est, i_ref = associate_by_time(est.stamps_ns, truth.stamps_ns, max_diff_ns)
    p, q = est.poses[i_est], truth.poses[i_ref]
    pairs = path_pairs(q[:, :2], delta_m) if i_est.size else []
    if not pairs:
        raise ModelError(f"no two associated poses are {delta_m} m of true path apart")
    i, j = (np.array(v, dtype=np.intp) for v in zip(*pairs))
    e = _relative(_relative(q[i], q[j]), _relative(p[i], p[j]))
    trans = np.hypot(e[:, 0], e[:, 1])
    rot = np.abs(np.asarray(e[:, 2]))
    return Rpe(
        delta_m=float(delta_m), trans_rmse_m=float(np.sqrt(np.mean(trans**2))),
        trans_mean_m=float(np.mean(trans)), trans_median_m=float(np.median(trans)),
        trans_max_m=float(np.max(trans)), rot_rmse_rad=float(np.sqrt(np.mean(rot**2))),
        rot_mean_rad=float(np.mean(rot)), rot_max_rad=float(np.max(rot)), n=len(pairs),
        unmatched=int(len(est) - i_est.size),
    )
