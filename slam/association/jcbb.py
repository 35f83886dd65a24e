"""``jcbb``: Joint Compatibility Branch and Bound (Neira and Tardos, IEEE T-RA 17(6), 2001).

Depth-first search over the observations (most confident first: increasing smallest
individual distance), branching over each observation's individually compatible landmarks in
nearest-neighbour order (increasing distance), then over "not paired". A landmark is used at
most once. A node is kept only if the joint hypothesis is jointly compatible:
``nu' S^-1 nu < chi2(2k, 0.99)`` with the full joint S (all cross-covariances). The best
hypothesis has the most pairings; on ties, the smaller joint NIS.

Joint NIS is incremental: the search keeps ``L^-1`` of the joint S (Cholesky factor L) and
``w = L^-1 nu`` along the branch. Appending the pairing (i, j) with cross-covariance C to the
pairs so far and own covariance S_j + R_i: ``B = L^-1 C``, ``Lc = chol(S_j + R_i - B'B)``,
``w_new = [w; Lc^-1 (nu_ij - B'w)]``, ``NIS_new = NIS + |Lc^-1 (nu_ij - B'w)|^2``. All children
of a node are evaluated in one batch. The innovation covariances ``H P H'`` of every candidate
landmark pair are formed once per scan.

Bound: a branch is cut when its pairings plus the observations left cannot beat the best
(or can only tie it with a joint NIS already no smaller: NIS never decreases along a branch).
A node budget bounds the time: when it is hit the best hypothesis so far is returned and
``diagnostics.fallbacks`` says so. Unpaired observations go through the shared new-landmark
rule (:func:`~slam.association.prediction.classify_unpaired`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Unpack

import numpy as np

from slam.association.base import AssociationResult, Fallback, Scan, ScanDiagnostics
from slam.association.prediction import (
    CHI2_2_GATE,
    Prediction,
    chi2_gate,
    classify_unpaired,
    individual_compatibility,
    predict_landmarks,
    scan_noise,
)
from slam.association.settings import DEFAULT_NODE_BUDGET, GatedAssociator, JointGateOptions
from slam.ekf import EkfSlam
from slam.linalg import mahalanobis2, stacked_jacobian, submatrix

__all__ = ["DEFAULT_NODE_BUDGET", "JcbbAssociator", "JcbbOutcome", "jcbb_result", "jcbb_search"]


@dataclass(frozen=True)
class JcbbOutcome:
    """Result of :func:`jcbb_search`: ``pairs`` as (observation, prediction column)."""

    pairs: list[tuple[int, int]]
    joint_nis: float
    nodes: int
    budget_hit: bool


class _BudgetExhausted(Exception):
    pass


def candidate_covariances(ekf: EkfSlam, pred: Prediction, cols: np.ndarray) -> np.ndarray:
    """``H P H'`` (2c, 2c) of the predicted landmarks ``cols`` (without measurement noise)."""
    idx = ekf.state_indices([int(s) for s in pred.slots[cols]])
    h = stacked_jacobian(pred.H_pose[cols], pred.H_landmark[cols])
    g = h @ submatrix(ekf.P, idx, idx) @ h.T
    return 0.5 * (g + g.T)


def _inv_chol2(s: np.ndarray) -> np.ndarray | None:
    """Inverse of the lower Cholesky factor of a 2x2 SPD matrix, or None if not PD."""
    a = float(s[0, 0])
    if not a > 0.0:
        return None
    l00 = math.sqrt(a)
    l10 = float(s[1, 0]) / l00
    d = float(s[1, 1]) - l10 * l10
    if not d > 0.0:
        return None
    l11 = math.sqrt(d)
    return np.array([[1.0 / l00, 0.0], [-l10 / (l00 * l11), 1.0 / l11]])


def jcbb_search(
    ekf: EkfSlam,
    scan: Scan,
    pred: Prediction,
    dist: np.ndarray,
    *,
    gate: float = CHI2_2_GATE,
    joint_p: float = 0.99,
    node_budget: int = DEFAULT_NODE_BUDGET,
) -> JcbbOutcome:
    """Branch and bound over the individually compatible pairs of ``dist`` (m, n)."""
    compatible = dist < gate
    has_cand = np.flatnonzero(compatible.any(axis=1)) if dist.size else np.zeros(0, int)
    if has_cand.size == 0:
        return JcbbOutcome([], 0.0, 0, False)
    order = has_cand[np.argsort(dist[has_cand].min(axis=1), kind="stable")].tolist()
    cols = np.flatnonzero(compatible.any(axis=0))
    local = np.full(dist.shape[1], -1, dtype=np.intp)
    local[cols] = np.arange(cols.size)
    g = candidate_covariances(ekf, pred, cols)
    z = np.asarray(scan.z, dtype=float)
    r = scan_noise(scan)
    obs_model = ekf.observation
    # per level (observation): candidate columns in NN order, their local indices, their
    # innovations, own covariances S_j + R_i and the columns of g against every candidate
    cand_cols: list[list[int]] = []
    cand_loc: list[list[int]] = []
    cand_nu: list[np.ndarray] = []
    cand_s: list[np.ndarray] = []
    cand_g: list[np.ndarray] = []
    for i in order:
        js = np.flatnonzero(compatible[i])
        js = js[np.argsort(dist[i, js], kind="stable")]
        loc = local[js]
        cand_cols.append(js.tolist())
        cand_loc.append(loc.tolist())
        cand_nu.append(obs_model.residual(np.broadcast_to(z[i], (js.size, 2)), pred.zhat[js]))
        gcols = np.stack((2 * loc, 2 * loc + 1), axis=1).reshape(-1)
        blocks = submatrix(g, gcols, gcols).reshape(js.size, 2, js.size, 2)
        cand_s.append(blocks[np.arange(js.size), :, np.arange(js.size), :] + r[i])
        cand_g.append(g[:, gcols])
    gates = [chi2_gate(2 * k, joint_p) for k in range(1, len(order) + 1)]
    n_levels = len(order)

    best_pairs: list[tuple[int, int]] = []
    best_nis = math.inf
    best_k = 0
    nodes = 0
    pairs: list[tuple[int, int]] = []
    used = np.zeros(cols.size, dtype=bool)  # by local index

    def visit(t: int, linv: np.ndarray, w: np.ndarray, nis: float, rows: np.ndarray) -> None:
        nonlocal best_pairs, best_nis, best_k, nodes
        nodes += 1
        if nodes > node_budget:
            raise _BudgetExhausted
        k = len(pairs)
        left = n_levels - t
        if k + left < best_k or (k + left == best_k and nis >= best_nis):
            return
        if t == n_levels:
            best_pairs, best_nis, best_k = list(pairs), nis, k
            return
        locs = cand_loc[t]
        if not all(used[a] for a in locs):
            c = len(locs)
            nu = cand_nu[t]
            if k:
                b = linv @ cand_g[t][rows]  # (2k, 2c) = L^-1 C
                b3 = b.reshape(2 * k, c, 2)
                s_c = cand_s[t] - np.einsum("kca,kcb->cab", b3, b3)
                e = nu - (w @ b).reshape(c, 2)
            else:
                b = np.zeros((0, 2 * c))
                s_c, e = cand_s[t], nu
            inc = mahalanobis2(e, s_c)  # inf where S_c is not PD
            limit = gates[k]
            i = order[t]
            for c_idx in range(c):
                a = locs[c_idx]
                if used[a]:
                    continue
                new_nis = nis + float(inc[c_idx])
                if not new_nis < limit:
                    continue
                lc_inv = _inv_chol2(s_c[c_idx])
                if lc_inv is None:
                    continue
                b_j = b[:, 2 * c_idx : 2 * c_idx + 2]
                new_linv = np.zeros((2 * k + 2, 2 * k + 2))
                new_linv[: 2 * k, : 2 * k] = linv
                new_linv[2 * k :, : 2 * k] = -lc_inv @ b_j.T @ linv
                new_linv[2 * k :, 2 * k :] = lc_inv
                new_w = np.concatenate((w, lc_inv @ e[c_idx]))
                pairs.append((i, cand_cols[t][c_idx]))
                used[a] = True
                visit(t + 1, new_linv, new_w, new_nis, np.append(rows, (2 * a, 2 * a + 1)))
                pairs.pop()
                used[a] = False
        visit(t + 1, linv, w, nis, rows)

    budget_hit = False
    try:
        visit(0, np.zeros((0, 0)), np.zeros(0), 0.0, np.zeros(0, dtype=np.intp))
    except _BudgetExhausted:
        budget_hit = True
    if best_k == 0:
        best_nis = 0.0
    return JcbbOutcome(sorted(best_pairs), best_nis, min(nodes, node_budget), budget_hit)


class JcbbAssociator(GatedAssociator):
    """Joint compatibility branch and bound with a node budget (see the module docstring);
    the options are the shared :class:`~slam.association.settings.JointGateOptions`
    (``node_budget`` among them)."""

    name = "jcbb"

    def __init__(self, **options: Unpack[JointGateOptions]) -> None:
        super().__init__(**options)  # the seed is kept for the common constructor only

    @property
    def node_budget(self) -> int:
        return self.settings.node_budget

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        cfg = self.settings
        pred = predict_landmarks(ekf, cfg.fov, cfg.widen_sigma, scan.map_slots)
        dist = individual_compatibility(ekf, scan, pred)
        outcome = jcbb_search(
            ekf,
            scan,
            pred,
            dist,
            gate=cfg.gate,
            joint_p=cfg.joint_p,
            node_budget=self.node_budget,
        )
        return jcbb_result(self.name, scan, pred, dist, outcome, cfg.augment_gate, cfg.gate)


def jcbb_result(
    method: str,
    scan: Scan,
    pred: Prediction,
    dist: np.ndarray,
    outcome: JcbbOutcome,
    augment_gate: float,
    gate: float,
    fallbacks: list[Fallback] | None = None,
) -> AssociationResult:
    """Turn a :class:`JcbbOutcome` into an :class:`AssociationResult` (shared new rule)."""
    pairs = [(i, int(pred.slots[j])) for i, j in outcome.pairs]
    new, discarded = classify_unpaired(dist, [i for i, _ in pairs], augment_gate)
    notes = list(fallbacks or [])
    if outcome.budget_hit:
        notes.append(
            Fallback("jcbb", "node_budget", {"nodes": outcome.nodes})
        )
    diag = ScanDiagnostics(
        method=method,
        n_observations=scan.size,
        n_predicted=pred.size,
        n_candidates=int(np.count_nonzero(dist < gate)),
        joint_nis=outcome.joint_nis,
        fallbacks=notes,
        extra={"jcbb_nodes": outcome.nodes},
    )
    return AssociationResult(pairs=pairs, new=new, discarded=discarded, diagnostics=diag)
