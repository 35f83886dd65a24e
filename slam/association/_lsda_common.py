"""The parts of LSDA shared by ``lsda`` and ``lsda-literal`` (LSDA.md section 3, steps 0, 1,
4, 5, 6 and 8): the per-scan frame, the rigid fit with its heading check, the global
reassignment in the corrected frame, the re-linearised joint-compatibility check with
drop-worst, and the final result with the new-landmark rule.

Conventions: ``p`` are the observations as points in the robot frame, ``q`` the predicted map
landmarks in the robot frame at the estimated pose. The rigid fit finds ``p ~ R(phi) q + t``;
the corrected pose is then ``heading* = heading - phi``, ``xy* = xy - R(heading*) t``, for which
the predicted points are exactly ``R(phi) q + t``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from slam.association.base import AssociationResult, Scan, ScanDiagnostics
from slam.association.prediction import (
    Prediction,
    chi2_gate,
    classify_unpaired,
    individual_compatibility,
    joint_innovation,
    predict_landmarks,
    scan_noise,
)
from slam.ekf import EkfSlam
from slam.geometry import wrap_angle
from slam.models.observation import SensorFov

_UNASSIGNABLE = 1e9  # cost of a forbidden pairing in the assignment problem


@dataclass
class ScanFrame:
    """Everything LSDA needs about one scan, computed once (steps 0 and 1)."""

    ekf: EkfSlam
    scan: Scan
    pred: Prediction
    dist: np.ndarray  # (m, n) individual compatibility D_ij at the estimate
    compatible: np.ndarray  # (m, n) bool, D_ij < gate
    p: np.ndarray  # (m, 2) observations in the robot frame
    p_cov: np.ndarray  # (m, 2, 2) their covariances
    q: np.ndarray  # (n, 2) predicted landmarks in the robot frame
    lm_cov_world: np.ndarray  # (n, 2, 2) landmark covariances (world frame)
    gate: float
    augment_gate: float
    joint_p: float
    p_trace: np.ndarray = field(init=False)  # (m,) traces of p_cov
    lm_trace: np.ndarray = field(init=False)  # (n,) traces of lm_cov_world
    # state indices of the pose and of the predicted landmarks: entries 3 + 2 j, 3 + 2 j + 1
    # are prediction column j (the filter is read through them, never copied)
    state_idx: np.ndarray = field(init=False)  # (3 + 2n,)
    fits: dict[tuple[tuple[int, int], ...], RigidFit | None] = field(
        init=False, default_factory=dict
    )  # per-scan cache of rigid_fit
    # per-scan cache of the hypothesis-conditioned updates (see conditioned_costs)
    conditioned: dict[tuple[tuple[tuple[int, int], ...], bytes], _Conditioned | None] = field(
        init=False, default_factory=dict
    )

    def __post_init__(self) -> None:
        self.p_trace = self.p_cov[:, 0, 0] + self.p_cov[:, 1, 1]
        self.lm_trace = self.lm_cov_world[:, 0, 0] + self.lm_cov_world[:, 1, 1]
        self.state_idx = sub_indices(3 + 2 * self.pred.slots)

    @property
    def m(self) -> int:
        return int(self.p.shape[0])

    @property
    def n(self) -> int:
        return int(self.q.shape[0])


def sub_indices(first: np.ndarray) -> np.ndarray:
    """The pose indices followed by ``(f, f + 1)`` for each ``f`` in ``first``."""
    first = np.asarray(first, dtype=np.intp)
    return np.concatenate((np.arange(3), (first[:, None] + np.arange(2)).reshape(-1)))


def build_frame(
    ekf: EkfSlam,
    scan: Scan,
    fov: SensorFov | None,
    widen_sigma: float,
    gate: float,
    augment_gate: float,
    joint_p: float,
) -> ScanFrame:
    pred = predict_landmarks(ekf, fov, widen_sigma)
    dist = individual_compatibility(ekf, scan, pred)
    z = np.asarray(scan.z, dtype=float)
    r = scan_noise(scan)
    p = ekf.observation.to_robot_xy(z) if scan.size else np.zeros((0, 2))
    origin = np.zeros(3)
    g_z = np.empty((scan.size, 2, 2))  # d(robot xy)/dz at the zero pose
    for i in range(scan.size):
        g_z[i] = ekf.observation.inverse(origin, z[i])[2]
    p_cov = g_z @ r @ g_z.transpose(0, 2, 1)
    cols = 3 + 2 * pred.slots
    lm_cov = np.empty((pred.size, 2, 2))
    lm_cov[:, 0, 0] = ekf.P[cols, cols]
    lm_cov[:, 0, 1] = ekf.P[cols, cols + 1]
    lm_cov[:, 1, 0] = ekf.P[cols + 1, cols]
    lm_cov[:, 1, 1] = ekf.P[cols + 1, cols + 1]
    return ScanFrame(
        ekf=ekf, scan=scan, pred=pred, dist=dist, compatible=dist < gate, p=p, p_cov=p_cov,
        q=pred.points_robot, lm_cov_world=lm_cov, gate=gate, augment_gate=augment_gate,
        joint_p=joint_p,
    )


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


def rigid_fit(frame: ScanFrame, pairs: Sequence[tuple[int, int]]) -> RigidFit | None:
    """Kabsch/Umeyama in 2-D (rotation and translation, no scale), weighted, of q onto p; None
    if fewer than 2 pairs or the points are degenerate."""
    if len(pairs) < 2:
        return None
    key = tuple(pairs)
    if key in frame.fits:  # the rounds of verification refit the same pairs often
        return frame.fits[key]
    fit = _rigid_fit(frame, pairs)
    frame.fits[key] = fit
    return fit


def _rigid_fit(frame: ScanFrame, pairs: Sequence[tuple[int, int]]) -> RigidFit | None:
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
    frame: ScanFrame, pairs: Sequence[tuple[int, int]], n_best: int = 1
) -> list[list[tuple[int, int]]]:
    """The first ``n_best`` subsets of :func:`iter_consensus`."""
    return list(itertools.islice(iter_consensus(frame, pairs), n_best))


def iter_consensus(
    frame: ScanFrame, pairs: Sequence[tuple[int, int]]
) -> Iterator[list[tuple[int, int]]]:
    """The subsets of ``pairs`` consistent with one rigid motion, largest first, distinct,
    computed as they are asked for.

    Every two pairs define a rigid motion; each is scored by the pairs whose corrected-frame
    Mahalanobis distance (observation + landmark covariance + the two-point fit's own
    uncertainty) is below the gate. The motions with the most such inliers win (ties: the
    smaller summed distance); each inlier set is then refined by a least-squares fit on it
    and the inliers again. One wrong pairing among a few would otherwise drag a
    least-squares fit by metres and every gate after it would fail.
    """
    k = len(pairs)
    if k <= 2:
        yield list(pairs)
        return
    obs = np.array([i for i, _ in pairs])
    cols = np.array([j for _, j in pairs])
    p, q = frame.p[obs], frame.q[cols]
    a_idx, b_idx = np.triu_indices(k, 1)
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
    cov = own[None] + fit_var[..., None, None] * np.eye(2)
    a, b, cc, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 0], cov[..., 1, 1]
    det = a * d - b * cc
    maha = (d * res[..., 0] ** 2 - (b + cc) * res[..., 0] * res[..., 1] + a * res[..., 1] ** 2)
    maha = maha / det
    inlier = maha < frame.gate
    count = inlier.sum(axis=1)
    total = np.where(inlier, maha, 0.0).sum(axis=1)
    out: list[list[tuple[int, int]]] = []
    seen: set[tuple[int, ...]] = set()
    for h in np.lexsort((total, -count)).tolist():
        key = tuple(np.flatnonzero(inlier[h]).tolist())
        if key in seen:
            continue
        seen.add(key)
        refined = _refine_inliers(frame, pairs, p, q, own, [pairs[t] for t in key])
        if refined not in out:
            out.append(refined)
            yield refined


def _refine_inliers(
    frame: ScanFrame,
    pairs: Sequence[tuple[int, int]],
    p: np.ndarray,
    q: np.ndarray,
    own: np.ndarray,
    chosen: list[tuple[int, int]],
) -> list[tuple[int, int]]:
    """Least-squares fit on the inliers (whose own uncertainty is smaller than a two-point
    fit's), then the inliers again, until they stop changing."""
    for _ in range(3):
        fit = rigid_fit(frame, chosen)
        if fit is None:
            break
        res_all = p - fit.apply(q)
        cov_all = own + fit.point_var(q)[:, None, None] * np.eye(2)
        a, b, cc, d = cov_all[:, 0, 0], cov_all[:, 0, 1], cov_all[:, 1, 0], cov_all[:, 1, 1]
        r0, r1 = res_all[:, 0], res_all[:, 1]
        maha_all = (d * r0 * r0 - (b + cc) * r0 * r1 + a * r1 * r1) / (a * d - b * cc)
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


def corrected_costs(
    frame: ScanFrame, fit: RigidFit, pose_star: np.ndarray, cols: np.ndarray | None = None
) -> np.ndarray:
    """(m, n) squared Mahalanobis distances in the corrected frame: observation point against
    the corrected predicted point, covariance = observation + landmark (robot frame at the
    corrected heading) + the fit's own uncertainty. With ``cols`` only those columns are
    computed (the others are inf)."""
    out = np.full((frame.m, frame.n), np.inf)
    if frame.m == 0 or frame.n == 0:
        return out
    cols = np.arange(frame.n) if cols is None else cols
    q = frame.q[cols]
    qs = fit.apply(q)
    rt = rot(-float(pose_star[2]))
    lm_cov = rt @ frame.lm_cov_world[cols] @ rt.T  # (c, 2, 2)
    extra = fit.point_var(q)
    cov = frame.p_cov[:, None] + lm_cov[None]
    d = frame.p[:, None, :] - qs[None, :, :]
    a = cov[..., 0, 0] + extra
    b = cov[..., 0, 1]
    c = cov[..., 1, 0]
    e = cov[..., 1, 1] + extra
    det = a * e - b * c
    out[:, cols] = (e * d[..., 0] ** 2 - (b + c) * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det
    return out


def _stacked_jacobian(h_pose: np.ndarray, h_lm: np.ndarray) -> np.ndarray:
    """:func:`slam.ekf.stacked_jacobian` without the Python loop: (2k, 3 + 2k)."""
    k = h_pose.shape[0]
    hc = np.zeros((2 * k, 3 + 2 * k))
    hc[:, :3] = h_pose.reshape(2 * k, 3)
    hc[:, 3:].reshape(k, 2, k, 2)[np.arange(k), :, np.arange(k), :] = h_lm
    return hc


def _block_diag2(blocks: np.ndarray) -> np.ndarray:
    """:func:`slam.ekf.block_diag2` without the Python loop: (2k, 2k)."""
    k = blocks.shape[0]
    out = np.zeros((2 * k, 2 * k))
    out.reshape(k, 2, k, 2)[np.arange(k), :, np.arange(k), :] = blocks
    return out


@dataclass(frozen=True)
class _Conditioned:
    """The EKF update of :func:`conditioned_costs` before any prediction column: the Cholesky
    factor's inverse ``l_inv`` of the joint S, ``l_inv @ nu``, the joint Jacobian ``hc`` over
    the state indices ``idx``, and the updated pose block (mean and covariance) with ``w_r``,
    its rows of ``W = P H' L^-T``."""

    idx: np.ndarray
    nu: np.ndarray  # (2k,) joint innovation at the linearisation pose
    s: np.ndarray  # (2k, 2k) its covariance, symmetrised
    hc: np.ndarray
    l_inv: np.ndarray
    y: np.ndarray
    w_r: np.ndarray
    pose_post: np.ndarray
    p_rr: np.ndarray


def _condition(
    frame: ScanFrame, pairs: Sequence[tuple[int, int]], pose_star: np.ndarray
) -> _Conditioned | None:
    """The update with ``pairs`` linearised at ``pose_star``; None if S is not PD. Cached
    per frame: the last verification round and the final result condition on the same
    hypothesis."""
    key = (tuple(pairs), np.asarray(pose_star, dtype=float).tobytes())
    if key in frame.conditioned:
        return frame.conditioned[key]
    model = frame.ekf.observation
    x, p_full = frame.ekf.x, frame.ekf.P
    obs = [int(i) for i, _ in pairs]
    idx = frame.state_idx[sub_indices(3 + 2 * np.array([j for _, j in pairs], dtype=np.intp))]
    lin = np.asarray(pose_star, dtype=float)
    zhat, h_pose, h_lm = model.predict_batch(lin, x[idx[3:]].reshape(-1, 2))
    z = np.asarray(frame.scan.z, dtype=float)[obs]
    nu = model.residual(z, zhat)
    dpose = x[:3] - lin
    dpose[2] = wrap_angle(float(dpose[2]))
    nu = model.residual(nu, h_pose @ dpose).reshape(-1)
    hc = _stacked_jacobian(h_pose, h_lm)
    s_mat = hc @ p_full[np.ix_(idx, idx)] @ hc.T + _block_diag2(scan_noise(frame.scan)[obs])
    out: _Conditioned | None = None
    s_mat = 0.5 * (s_mat + s_mat.T)
    try:
        chol = np.linalg.cholesky(s_mat)
    except np.linalg.LinAlgError:
        frame.conditioned[key] = out
        return out
    # P+ = P - W W' with W = P H' L^-T; only the blocks the prediction needs are formed.
    # L is small (2k x 2k): its explicit inverse keeps the big products plain matmuls
    # (scipy's solve_triangular was measured at milliseconds per call here).
    l_inv = np.linalg.inv(chol)
    y = l_inv @ nu
    w_r = p_full[np.ix_(np.arange(3), idx)] @ hc.T @ l_inv.T  # (3, 2k)
    pose_post = x[:3] + w_r @ y
    pose_post[2] = wrap_angle(float(pose_post[2]))
    out = _Conditioned(
        idx=idx, nu=nu, s=s_mat, hc=hc, l_inv=l_inv, y=y, w_r=w_r, pose_post=pose_post,
        p_rr=p_full[:3, :3] - w_r @ w_r.T,
    )
    frame.conditioned[key] = out
    return out


def conditioned_costs(
    frame: ScanFrame,
    pairs: Sequence[tuple[int, int]],
    pose_star: np.ndarray,
    cols: np.ndarray | None = None,
) -> np.ndarray:
    """(m, n) individual compatibility of every observation with every predicted landmark in
    the filter *conditioned on* ``pairs``: an EKF update of the pose and the predicted
    landmarks with the paired observations, linearised at the corrected pose ``pose_star``
    (the innovation of LSDA.md step 6), then the shared ``D`` at the updated estimate.

    This is the corrected frame: the pose is corrected and its uncertainty shrunk by the
    hypothesis, and the landmarks keep their correlation with the pose and with each other
    (in SLAM they were all mapped from uncertain poses: their marginal covariances are large,
    their positions relative to the pose much better known). With ``cols`` only those
    prediction columns are computed (the others are inf)."""
    if not pairs:
        return frame.dist
    cond = _condition(frame, pairs, pose_star)
    if cond is None:
        return np.full((frame.m, frame.n), np.inf)
    cols = np.arange(frame.n) if cols is None else np.asarray(cols, dtype=np.intp)
    x, p_full = frame.ekf.x, frame.ekf.P
    c = cols.size
    lm_rows = frame.state_idx[(3 + 2 * cols[:, None] + np.arange(2)).reshape(-1)]
    w_l = (p_full[np.ix_(lm_rows, cond.idx)] @ cond.hc.T @ cond.l_inv.T).reshape(c, 2, -1)
    lm_post = x[lm_rows].reshape(c, 2) + w_l @ cond.y
    p_rl = p_full[:3, lm_rows].reshape(3, c, 2).transpose(1, 0, 2)
    p_rl = p_rl - np.einsum("ak,jbk->jab", cond.w_r, w_l)
    p_ll = frame.lm_cov_world[cols] - np.einsum("jak,jbk->jab", w_l, w_l)
    zhat_all, hp, hl = frame.ekf.observation.predict_batch(cond.pose_post, lm_post)
    cross = hp @ p_rl @ hl.transpose(0, 2, 1)
    s_all = hp @ cond.p_rr @ hp.transpose(0, 2, 1) + cross + cross.transpose(0, 2, 1)
    s_all += hl @ p_ll @ hl.transpose(0, 2, 1)
    post_pred = Prediction(
        slots=frame.pred.slots[cols], zhat=zhat_all, H_pose=hp, H_landmark=hl,
        S=0.5 * (s_all + s_all.transpose(0, 2, 1)), points_robot=frame.q[cols],
    )
    out = np.full((frame.m, frame.n), np.inf)
    out[:, cols] = individual_compatibility(frame.ekf, frame.scan, post_pred)
    return out


def reassign(frame: ScanFrame, cost: np.ndarray) -> list[tuple[int, int]]:
    """Step 5: one-to-one assignment minimising the corrected-frame costs, each pair gated at
    ``frame.gate`` in the corrected frame and individually compatible at the estimate; an
    observation may stay unpaired at the cost of the gate."""
    m, n = cost.shape
    if m == 0 or n == 0:
        return []
    allowed = (cost < frame.gate) & frame.compatible
    rows = np.flatnonzero(allowed.any(axis=1))
    cols = np.flatnonzero(allowed.any(axis=0))
    if rows.size == 0:
        return []
    sub = np.where(allowed[np.ix_(rows, cols)], cost[np.ix_(rows, cols)], _UNASSIGNABLE)
    dummy = np.full((rows.size, rows.size), _UNASSIGNABLE)
    np.fill_diagonal(dummy, frame.gate)
    r_idx, c_idx = linear_sum_assignment(np.hstack((sub, dummy)))
    out = []
    for r, c in zip(r_idx, c_idx):
        if c < cols.size and sub[r, c] < _UNASSIGNABLE:
            out.append((int(rows[r]), int(cols[c])))
    return sorted(out)


@dataclass
class Hypothesis:
    """A verified pairing: ``pairs`` as (observation, prediction column)."""

    pairs: list[tuple[int, int]]
    joint_nis: float
    pose_star: np.ndarray
    fit: RigidFit
    source: str = ""
    dropped: int = 0

    def better_than(self, other: Hypothesis | None) -> bool:
        if other is None:
            return True
        if len(self.pairs) != len(other.pairs):
            return len(self.pairs) > len(other.pairs)
        return self.joint_nis < other.joint_nis


def jc_verify(
    frame: ScanFrame, pairs: list[tuple[int, int]], pose_star: np.ndarray
) -> tuple[list[tuple[int, int]], float]:
    """Step 6: joint compatibility linearised at ``pose_star``; drop the worst pairing (the
    largest share ``nu_b' (S^-1 nu)_b`` of the joint NIS) until the hypothesis passes."""
    if not pairs:
        return [], 0.0
    # the innovation and its covariance are those of the conditioned update (LSDA.md step 6:
    # nu = z - h(x*) - H*(x_hat - x*), S* = H* P H*' + R), shared with conditioned_costs
    cond = _condition(frame, pairs, pose_star)
    if cond is None:
        slot_pairs = [(i, int(frame.pred.slots[j])) for i, j in pairs]
        nu, s = joint_innovation(frame.ekf, frame.scan, slot_pairs, pose_star)
    else:
        nu, s = cond.nu, cond.s
    keep = list(range(len(pairs)))
    while keep:
        if cond is not None and len(keep) == len(pairs):
            half = cond.y  # L^-1 nu, already factored
            nu_k, sol = nu, cond.l_inv.T @ half
        else:
            idx = np.array([[2 * a, 2 * a + 1] for a in keep]).reshape(-1)
            nu_k, s_k = nu[idx], s[np.ix_(idx, idx)]
            try:
                chol = np.linalg.cholesky(s_k)
            except np.linalg.LinAlgError:
                keep.pop()
                continue
            # numpy on these small (2k x 2k) matrices: scipy's wrappers cost more than the work
            half = np.linalg.solve(chol, nu_k)  # L^-1 nu
            sol = np.linalg.solve(chol.T, half)  # S^-1 nu
        nis = float(half @ half)
        if nis < chi2_gate(2 * len(keep), frame.joint_p):
            return [pairs[a] for a in keep], nis
        share = (nu_k * sol).reshape(-1, 2).sum(axis=1)
        keep.pop(int(np.argmax(share)))
    return [], 0.0


def verify(
    frame: ScanFrame,
    seed_pairs: list[tuple[int, int]],
    *,
    refits: int = 3,
    heading_sigmas: float = 4.0,
    source: str = "",
    n_consensus: int = 3,
    cache: dict[tuple[tuple[int, int], ...], Hypothesis | None] | None = None,
) -> Hypothesis | None:
    """Steps 4 to 6 from a seed pairing: fit, heading check, reassign and refit ``refits``
    times, joint compatibility at the corrected pose with drop-worst. None if rejected.
    The first fit uses a consensus subset of the seed (:func:`consensus_pairs`): the
    largest first, then the next ones (up to ``n_consensus``) while verification fails.
    ``cache`` (per scan) remembers the outcome of each consensus subset: it does not depend on
    the seed it came from."""
    for subset in itertools.islice(iter_consensus(frame, seed_pairs), n_consensus):
        key = tuple(subset)
        if cache is not None and key in cache:
            hyp = cache[key]
        else:
            hyp = _verify_subset(frame, subset, refits, heading_sigmas, source)
            if cache is not None:
                cache[key] = hyp
        if hyp is not None:
            return hyp  # the next subsets are smaller and less supported
    return None


def _verify_subset(
    frame: ScanFrame,
    seed_pairs: list[tuple[int, int]],
    refits: int,
    heading_sigmas: float,
    source: str,
) -> Hypothesis | None:
    fit = rigid_fit(frame, seed_pairs)
    if fit is None or not heading_ok(frame, fit, heading_sigmas):
        return None
    pairs = list(seed_pairs)
    cols = np.flatnonzero(frame.compatible.any(axis=0))  # reassign() needs no other column
    # refits - 1 cheap rounds in the fit's own frame (no map correlations) until the pairs
    # repeat, then one round in the filter conditioned on the pairs (conditioned_costs)
    last_round = refits - 1
    for round_ in range(refits):
        last = round_ == last_round
        pose_star = corrected_pose(frame, fit)
        if last:
            cost = conditioned_costs(frame, pairs, pose_star, cols)
        else:
            cost = corrected_costs(frame, fit, pose_star, cols)
        new_pairs = reassign(frame, cost)
        new_fit = rigid_fit(frame, new_pairs)
        if new_fit is None or not heading_ok(frame, new_fit, heading_sigmas):
            return None
        converged = new_pairs == pairs
        pairs, fit = new_pairs, new_fit
        if last:
            break
        if converged:
            last_round = round_ + 1  # the next round is the conditioned one
    pose_star = corrected_pose(frame, fit)
    accepted, nis = jc_verify(frame, pairs, pose_star)
    if not accepted:
        return None
    return Hypothesis(
        pairs=accepted, joint_nis=nis, pose_star=pose_star, fit=fit, source=source,
        dropped=len(pairs) - len(accepted),
    )


def is_weak(frame: ScanFrame, hyp: Hypothesis, min_pairs: int) -> bool:
    """Fewer than ``min_pairs`` pairings of which one is ambiguous (its observation has more
    than one individually compatible landmark). A 2-D rigid motion has 3 degrees of freedom:
    two pairings leave one distance to check, and under a large pose uncertainty almost any
    two landmarks at the right distance pass every gate (measured at 5 m / 30 deg: all 17
    scans with false pairings had 1 to 3 pairings, all wrong)."""
    if len(hyp.pairs) >= min_pairs:
        return False
    return any(int(np.count_nonzero(frame.compatible[i])) > 1 for i, _ in hyp.pairs)


@dataclass
class Tally:
    """Per-scan counters that end up in the diagnostics."""

    hypotheses: int = 0
    rejected: int = 0
    tours: int = 0
    fallbacks: list[str] = field(default_factory=list)


def hypothesis_result(
    method: str, frame: ScanFrame, best: Hypothesis, tally: Tally
) -> AssociationResult:
    """Step 8 and the result: unpaired observations are new when farther than the augment
    gate from every predicted landmark in the corrected frame, otherwise discarded."""
    pairs = sorted((i, int(frame.pred.slots[j])) for i, j in best.pairs)
    cost = conditioned_costs(frame, best.pairs, best.pose_star)  # every predicted landmark
    new, discarded = classify_unpaired(cost, [i for i, _ in best.pairs], frame.augment_gate)
    correction = best.pose_star - frame.ekf.pose
    correction[2] = wrap_angle(float(correction[2]))
    diag = ScanDiagnostics(
        method=method,
        n_observations=frame.m,
        n_predicted=frame.n,
        n_candidates=int(np.count_nonzero(frame.compatible)),
        joint_nis=best.joint_nis,
        fallbacks=list(tally.fallbacks),
        extra={
            "hypotheses": tally.hypotheses,
            "rejected": tally.rejected,
            "tours": tally.tours,
            "pose_correction": correction.tolist(),
            "chosen": best.source,
            "dropped_by_joint_test": best.dropped,
        },
    )
    return AssociationResult(pairs=pairs, new=new, discarded=discarded, diagnostics=diag)


def prior_frame_result(
    method: str, frame: ScanFrame, tally: Tally
) -> AssociationResult:
    """No pairing at all (nothing individually compatible, or only a weak hypothesis): the
    shared rule at the estimate."""
    new, discarded = classify_unpaired(frame.dist, [], frame.augment_gate)
    diag = ScanDiagnostics(
        method=method, n_observations=frame.m, n_predicted=frame.n,
        n_candidates=int(np.count_nonzero(frame.compatible)),
        fallbacks=list(tally.fallbacks),
        extra={"hypotheses": tally.hypotheses, "rejected": tally.rejected, "tours": tally.tours},
    )
    return AssociationResult(pairs=[], new=new, discarded=discarded, diagnostics=diag)

