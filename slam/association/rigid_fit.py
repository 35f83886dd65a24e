"""LSDA's rigid fit (docs/slam_association.md section 4, step 4): the 2-D rigid motion that maps
the predicted landmarks onto the observations, the consensus that seeds it, its heading check
and the corrected pose.

The fit finds ``p ~ R(phi) q + t``; the corrected pose is then ``heading* = heading - phi``,
``xy* = xy - R(heading*) t``, for which the predicted points are exactly ``R(phi) q + t``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from slam.association.lsda_frame import Pair, ScanCache, ScanFrame
from slam.geometry import wrap_angle
from slam.linalg import mahalanobis2


@lru_cache(maxsize=64)
def _pair_indices(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(k, 1)`` (every pair a < b of k items), cached per k and read-only:
    made at every consensus, it cost more than the arithmetic on the pairs."""
    a, b = np.triu_indices(k, 1)
    a.flags.writeable = False
    b.flags.writeable = False
    return a, b


def rot(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class RigidFit:
    """``p ~ R(phi) q + t`` (t = ``translation_m``), weighted least squares over the pairs with
    weights w = 1 / (per-axis variance of the pair's residual): a near landmark seen with 0.1 m
    noise counts more than a far one with 1.7 m of bearing noise. ``q_mean`` is the weighted
    centroid; ``translation_var_m2`` = 1 / sum w and ``rotation_var_rad2`` =
    1 / sum w |q - q_mean|^2 are the fit's own (isotropic, small-angle) uncertainty."""

    phi_rad: float
    translation_m: np.ndarray
    q_mean: np.ndarray
    translation_var_m2: float
    rotation_var_rad2: float

    def apply(self, q: np.ndarray) -> np.ndarray:
        return q @ rot(self.phi_rad).T + self.translation_m

    def point_var(self, q: np.ndarray) -> np.ndarray:
        """Isotropic variance (n,) the fit adds to the predicted point of each q."""
        d = q - self.q_mean
        return self.translation_var_m2 + (d[:, 0] ** 2 + d[:, 1] ** 2) * self.rotation_var_rad2


def rigid_fit(
    frame: ScanFrame,
    pairs: Sequence[Pair],
    cache: ScanCache | None = None,
    single_pair: bool = False,
) -> RigidFit | None:
    """Kabsch/Umeyama in 2-D (rotation and translation, no scale), weighted, of q onto p; None
    if fewer than 2 pairs or the points are degenerate. Memoised in ``cache.fits`` if given.
    ``single_pair``: one pair gives a translation-only fit (:func:`translation_fit`)."""
    if len(pairs) == 1 and single_pair:
        return translation_fit(frame, pairs[0])
    if len(pairs) < 2:
        return None
    if cache is None:
        return _rigid_fit(frame, pairs)
    key = tuple(pairs)
    if key in cache.fits:  # the rounds of verification refit the same pairs often
        return cache.fits[key]
    fit = _rigid_fit(frame, pairs)
    cache.fits[key] = fit
    return fit


def translation_fit(frame: ScanFrame, pair: Pair) -> RigidFit:
    """One pairing: no rotation is observable from one point, so the fit is the translation
    ``p_i - q_j`` with the pair's residual variance, and its rotation uncertainty the prior
    heading variance (so that the corrected frame keeps it)."""
    i, j = pair
    var = 0.5 * float(frame.p_trace[i] + frame.lm_trace[j])
    return RigidFit(0.0, frame.p[i] - frame.q[j], frame.q[j].copy(), var,
                    float(frame.ekf.P[2, 2]))


def _rigid_fit(frame: ScanFrame, pairs: Sequence[Pair]) -> RigidFit | None:
    obs = np.array([i for i, _ in pairs])
    cols = np.array([j for _, j in pairs])
    p, q = frame.p[obs], frame.q[cols]
    w = 2.0 / (frame.p_trace[obs] + frame.lm_trace[cols])
    w_sum = float(np.sum(w))
    pm = (w @ p) / w_sum
    qm = (w @ q) / w_sum
    pc, qc = p - pm, q - qm
    spread = float(w @ (qc[:, 0] ** 2 + qc[:, 1] ** 2))
    if spread < 1e-9 * w_sum:
        return None
    cross = float(w @ (qc[:, 0] * pc[:, 1] - qc[:, 1] * pc[:, 0]))
    dot = float(w @ (qc[:, 0] * pc[:, 0] + qc[:, 1] * pc[:, 1]))
    phi = math.atan2(cross, dot)
    t = pm - rot(phi) @ qm
    return RigidFit(phi, t, qm, 1.0 / w_sum, 1.0 / spread)


def consensus_pairs(
    frame: ScanFrame, pairs: Sequence[Pair], n_best: int = 1, cache: ScanCache | None = None
) -> list[list[Pair]]:
    """The first ``n_best`` subsets of :func:`iter_consensus`."""
    return list(itertools.islice(iter_consensus(frame, pairs, cache), n_best))


def iter_consensus(
    frame: ScanFrame, pairs: Sequence[Pair], cache: ScanCache | None = None
) -> Iterator[list[Pair]]:
    """The subsets of ``pairs`` consistent with one rigid motion, largest first, distinct,
    computed as they are asked for.

    Every two pairs define a rigid motion; each is scored by the pairs whose corrected-frame
    Mahalanobis distance (observation + landmark covariance + the two-point fit's own
    uncertainty) is below the gate. The motions with the most such inliers win (ties: the
    smaller summed distance); each inlier set is then refined by a least-squares fit on it
    and the inliers again. One wrong pairing among a few would otherwise drag a
    least-squares fit by metres and every gate after it would fail. ``cache`` memoises the
    least-squares fits.
    """
    k = len(pairs)
    if k <= 2:
        yield list(pairs)
        return
    obs = np.array([i for i, _ in pairs])
    cols = np.array([j for _, j in pairs])
    p, q = frame.p[obs], frame.q[cols]
    a_idx, b_idx = _pair_indices(k)
    dp = p[b_idx] - p[a_idx]
    dq = q[b_idx] - q[a_idx]
    phi = np.arctan2(dp[:, 1], dp[:, 0]) - np.arctan2(dq[:, 1], dq[:, 0])
    c, s = np.cos(phi), np.sin(phi)
    qm = 0.5 * (q[a_idx] + q[b_idx])
    pm = 0.5 * (p[a_idx] + p[b_idx])
    # residual of every pair c under every two-point motion h: p_c - (R_h (q_c - qm_h) + pm_h)
    qc = q[None, :, :] - qm[:, None, :]
    pred_x = c[:, None] * qc[..., 0] - s[:, None] * qc[..., 1] + pm[:, None, 0]
    pred_y = s[:, None] * qc[..., 0] + c[:, None] * qc[..., 1] + pm[:, None, 1]
    res = np.stack((p[None, :, 0] - pred_x, p[None, :, 1] - pred_y), axis=-1)
    own = frame.p_cov[obs] + frame.lm_cov_world[cols]  # (k, 2, 2)
    var0 = float(np.sum(frame.p_trace[obs]) + np.sum(frame.lm_trace[cols])) / (2.0 * k)
    half_base2 = np.maximum(0.5 * np.einsum("ij,ij->i", dq, dq), 1e-9)
    fit_var = var0 * (0.5 + np.einsum("hkj,hkj->hk", qc, qc) / half_base2[:, None])
    maha = mahalanobis2(res, own[None] + fit_var[..., None, None] * np.eye(2))
    inlier = maha < frame.gate
    count = inlier.sum(axis=1)
    total = np.where(inlier, maha, 0.0).sum(axis=1)
    out: list[list[Pair]] = []
    seen: set[tuple[int, ...]] = set()
    for h in np.lexsort((total, -count)).tolist():
        key = tuple(np.flatnonzero(inlier[h]).tolist())
        if key in seen:
            continue
        seen.add(key)
        refined = _refine_inliers(frame, pairs, p, q, own, [pairs[t] for t in key], cache)
        if refined not in out:
            out.append(refined)
            yield refined


def _refine_inliers(
    frame: ScanFrame,
    pairs: Sequence[Pair],
    p: np.ndarray,
    q: np.ndarray,
    own: np.ndarray,
    chosen: list[Pair],
    cache: ScanCache | None,
) -> list[Pair]:
    """Least-squares fit on the inliers (whose own uncertainty is smaller than a two-point
    fit's), then the inliers again, until they stop changing."""
    for _ in range(3):
        fit = rigid_fit(frame, chosen, cache)
        if fit is None:
            break
        cov_all = own + fit.point_var(q)[:, None, None] * np.eye(2)
        maha_all = mahalanobis2(p - fit.apply(q), cov_all)
        again = [pairs[int(t)] for t in np.flatnonzero(maha_all < frame.gate)]
        if len(again) < 2 or again == chosen:
            break
        chosen = again
    return chosen


def heading_ok(frame: ScanFrame, fit: RigidFit, n_sigma: float = 4.0) -> bool:
    """Step 4's rejection: |phi| within ``n_sigma`` of the heading (and of the fit's own
    rotation noise, so that a near-certain heading does not reject every fit)."""
    var = float(frame.ekf.P[2, 2]) + fit.rotation_var_rad2
    return abs(fit.phi_rad) <= n_sigma * math.sqrt(var)


def corrected_pose(frame: ScanFrame, fit: RigidFit) -> np.ndarray:
    pose = frame.ekf.pose
    heading = float(wrap_angle(float(pose[2]) - fit.phi_rad))
    xy = pose[:2] - rot(heading) @ fit.translation_m
    return np.array([xy[0], xy[1], heading])
