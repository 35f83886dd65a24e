"""LSDA's verification of a seed pairing (docs/slam_association.md section 4, steps 4 to 6):
the rigid fit and its heading check, the global reassignment in the corrected frame, refits,
and the joint-compatibility test re-linearised at the corrected pose with drop-worst.

The corrected frame of the last reassignment round and of the new-landmark rule is the filter
*conditioned on* the hypothesis: :meth:`slam.ekf.EkfSlam.trial_update` with the paired
observations, linearised at the corrected pose, read for the pose and the predicted landmarks
only (:func:`conditioned_costs`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from slam.association.lsda_frame import Pair, ScanCache, ScanFrame
from slam.association.prediction import (
    Prediction,
    chi2_gate,
    individual_compatibility,
    joint_innovation,
    scan_noise,
)
from slam.association.rigid_fit import (
    RigidFit,
    corrected_pose,
    heading_ok,
    iter_consensus,
    rigid_fit,
    rot,
)
from slam.ekf import TrialUpdate
from slam.errors import CovarianceError
from slam.linalg import mahalanobis2, marginal_innovation_covariances, submatrix

_UNASSIGNABLE = 1e9  # cost of a forbidden pairing in the assignment problem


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
    cov = frame.p_cov[:, None] + lm_cov[None] + fit.point_var(q)[None, :, None, None] * np.eye(2)
    out[:, cols] = mahalanobis2(frame.p[:, None, :] - qs[None, :, :], cov)
    return out


def condition(
    frame: ScanFrame,
    pairs: Sequence[Pair],
    pose_star: np.ndarray,
    cache: ScanCache | None = None,
) -> TrialUpdate | None:
    """The trial update of the filter with ``pairs`` linearised at ``pose_star`` (the
    innovation of step 6); None if its S is not positive definite. Memoised in
    ``cache.trials`` if given."""
    key = (tuple(pairs), np.asarray(pose_star, dtype=float).tobytes())
    if cache is not None and key in cache.trials:
        return cache.trials[key]
    obs = [int(i) for i, _ in pairs]
    z = np.asarray(frame.scan.z, dtype=float)[obs]
    slots = [int(frame.pred.slots[j]) for _, j in pairs]
    trial: TrialUpdate | None
    try:
        trial = frame.ekf.trial_update(
            z, scan_noise(frame.scan)[obs], slots, np.asarray(pose_star, dtype=float)
        )
    except CovarianceError:
        trial = None
    if cache is not None:
        cache.trials[key] = trial
    return trial


def conditioned_costs(
    frame: ScanFrame,
    pairs: Sequence[Pair],
    pose_star: np.ndarray,
    cols: np.ndarray | None = None,
    cache: ScanCache | None = None,
) -> np.ndarray:
    """(m, n) individual compatibility of every observation with every predicted landmark in
    the filter *conditioned on* ``pairs``: the trial update of the pose and the predicted
    landmarks with the paired observations, linearised at the corrected pose ``pose_star``
    (:func:`condition`), then the shared ``D`` at the updated estimate.

    This is the corrected frame: the pose is corrected and its uncertainty shrunk by the
    hypothesis, and the landmarks keep their correlation with the pose and with each other
    (in SLAM they were all mapped from uncertain poses: their marginal covariances are large,
    their positions relative to the pose much better known). With ``cols`` only those
    prediction columns are computed (the others are inf)."""
    if not pairs:
        return frame.dist
    trial = condition(frame, pairs, pose_star, cache)
    if trial is None:
        return np.full((frame.m, frame.n), np.inf)
    cols = np.arange(frame.n) if cols is None else np.asarray(cols, dtype=np.intp)
    slots = frame.pred.slots[cols]
    lm_post, p_rl, p_ll = trial.landmark_posterior(slots)
    zhat_all, hp, hl = frame.ekf.observation.predict_batch(trial.pose, lm_post)
    post_pred = Prediction(
        slots=slots, zhat=zhat_all, H_pose=hp, H_landmark=hl,
        S=marginal_innovation_covariances(hp, hl, trial.pose_cov, p_rl, p_ll),
        points_robot=frame.q[cols],
    )
    out = np.full((frame.m, frame.n), np.inf)
    out[:, cols] = individual_compatibility(frame.ekf, frame.scan, post_pred)
    return out


def reassign(frame: ScanFrame, cost: np.ndarray) -> list[Pair]:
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
    sub = np.where(submatrix(allowed, rows, cols), submatrix(cost, rows, cols), _UNASSIGNABLE)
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

    pairs: list[Pair]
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
    frame: ScanFrame,
    pairs: list[Pair],
    pose_star: np.ndarray,
    cache: ScanCache | None = None,
) -> tuple[list[Pair], float]:
    """Step 6: joint compatibility linearised at ``pose_star``; drop the worst pairing (the
    largest share ``nu_b' (S^-1 nu)_b`` of the joint NIS) until the hypothesis passes."""
    if not pairs:
        return [], 0.0
    # the innovation and its covariance are those of the trial update conditioned on the
    # same pairs at the same x* (step 6: nu = z - h(x*) - H*(x_hat - x*), S* = H* P H*' + R)
    trial = condition(frame, pairs, pose_star, cache)
    if trial is None:
        slot_pairs = [(i, int(frame.pred.slots[j])) for i, j in pairs]
        nu, s = joint_innovation(frame.ekf, frame.scan, slot_pairs, pose_star)
    else:
        nu, s = trial.innovation.nu, trial.innovation.S
    keep = list(range(len(pairs)))
    while keep:
        if trial is not None and len(keep) == len(pairs):
            half = trial.y  # L^-1 nu, already factored
            nu_k, sol = nu, trial.l_inv.T @ half
        else:
            idx = np.array([[2 * a, 2 * a + 1] for a in keep]).reshape(-1)
            nu_k, s_k = nu[idx], submatrix(s, idx, idx)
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
    seed_pairs: list[Pair],
    cache: ScanCache,
    *,
    refits: int = 3,
    heading_sigmas: float = 4.0,
    source: str = "",
    n_consensus: int = 3,
    single_pair: bool = False,
) -> Hypothesis | None:
    """Steps 4 to 6 from a seed pairing: fit, heading check, reassign and refit ``refits``
    times, joint compatibility at the corrected pose with drop-worst. None if rejected.
    The first fit uses a consensus subset of the seed
    (:func:`~slam.association.rigid_fit.iter_consensus`): the largest first, then the next
    ones (up to ``n_consensus``) while verification fails. ``cache`` (one per scan) remembers
    the outcome of each consensus subset (``cache.subsets``: it does not depend on the seed it
    came from, so a later seed reuses the hypothesis, with the first seed's ``source``)."""
    for subset in itertools.islice(iter_consensus(frame, seed_pairs, cache), n_consensus):
        key = tuple(subset)
        if key in cache.subsets:
            hyp = cache.subsets[key]
        else:
            hyp = _verify_subset(
                frame, subset, cache, refits, heading_sigmas, source, single_pair
            )
            cache.subsets[key] = hyp
        if hyp is not None:
            return hyp  # the next subsets are smaller and less supported
    return None


def _verify_subset(
    frame: ScanFrame,
    seed_pairs: list[Pair],
    cache: ScanCache,
    refits: int,
    heading_sigmas: float,
    source: str,
    single_pair: bool = False,
) -> Hypothesis | None:
    fit = rigid_fit(frame, seed_pairs, cache, single_pair)
    if fit is None or not heading_ok(frame, fit, heading_sigmas):
        return None
    outcome = _refit_rounds(frame, list(seed_pairs), fit, cache, refits, heading_sigmas,
                            single_pair)
    if outcome is None:
        return None
    accepted, nis, pose_star, fit, dropped = outcome
    return Hypothesis(pairs=list(accepted), joint_nis=nis, pose_star=pose_star.copy(), fit=fit,
                      source=source, dropped=dropped)


def _refit_rounds(
    frame: ScanFrame,
    pairs: list[Pair],
    fit: RigidFit,
    cache: ScanCache,
    refits: int,
    heading_sigmas: float,
    single_pair: bool,
) -> tuple[list[Pair], float, np.ndarray, RigidFit, int] | None:
    """The refit rounds and the joint test from ``pairs`` and their ``fit`` (step 5 and 6):
    ``(accepted, joint NIS, corrected pose, fit, dropped)`` or None. Each round's state
    (its pairs, and for a round before the conditioned one its number) determines the rest
    (the fit is its pairs' fit, memoised), so its outcome is remembered in ``cache.rounds``
    and a state met again ends there."""
    cols = np.flatnonzero(frame.compatible.any(axis=0))  # reassign() needs no other column
    # refits - 1 cheap rounds in the fit's own frame (no map correlations) until the pairs
    # repeat, then one round in the filter conditioned on the pairs (conditioned_costs)
    last_round = refits - 1
    states: list[tuple[int, tuple[Pair, ...]]] = []
    outcome: tuple[list[Pair], float, np.ndarray, RigidFit, int] | None = None
    for round_ in range(refits):
        last = round_ == last_round
        # the conditioned round ends the rounds whichever it is (-1); before it, what is left
        # depends on the round (the conditioned one comes at the latest at refits - 1)
        state = (-1 if last else round_, tuple(pairs))
        if state in cache.rounds:
            outcome = cache.rounds[state]
            break
        states.append(state)
        if last:
            cost = conditioned_costs(frame, pairs, corrected_pose(frame, fit), cols, cache)
            new_pairs = reassign(frame, cost)
        else:  # a cheap round's reassignment is its pairs' (whichever round it is)
            new_pairs = _corrected_reassignment(frame, pairs, fit, cols, cache)
        new_fit = rigid_fit(frame, new_pairs, cache, single_pair)
        if new_fit is None or not heading_ok(frame, new_fit, heading_sigmas):
            break  # rejected: outcome None
        converged = new_pairs == pairs
        pairs, fit = new_pairs, new_fit
        if last:  # every run of the rounds ends here (refits >= 1)
            outcome = _joint_outcome(frame, pairs, fit, cache)
            break
        if converged:
            last_round = round_ + 1  # the next round is the conditioned one
    else:
        if refits < 1:  # no round: the joint test on the seed's pairs and fit
            outcome = _joint_outcome(frame, pairs, fit, cache)
    for state in states:
        cache.rounds[state] = outcome
    return outcome


def _corrected_reassignment(
    frame: ScanFrame, pairs: list[Pair], fit: RigidFit, cols: np.ndarray, cache: ScanCache
) -> list[Pair]:
    """Step 5 in the fit's own frame (:func:`corrected_costs`, :func:`reassign`) for
    ``pairs`` and their ``fit``, memoised per pairs in ``cache.reassigned``."""
    key = tuple(pairs)
    done = cache.reassigned.get(key)
    if done is None:
        done = cache.reassigned[key] = reassign(
            frame, corrected_costs(frame, fit, corrected_pose(frame, fit), cols))
    return list(done)


def _joint_outcome(
    frame: ScanFrame, pairs: list[Pair], fit: RigidFit, cache: ScanCache
) -> tuple[list[Pair], float, np.ndarray, RigidFit, int] | None:
    """Step 6 on the pairs of the last round: the joint test at the corrected pose."""
    pose_star = corrected_pose(frame, fit)
    accepted, nis = jc_verify(frame, pairs, pose_star, cache)
    if not accepted:
        return None
    return accepted, nis, pose_star, fit, len(pairs) - len(accepted)


def is_weak(frame: ScanFrame, hyp: Hypothesis, min_pairs: int) -> bool:
    """Fewer than ``min_pairs`` pairings of which one is ambiguous (its observation has more
    than one individually compatible landmark). A 2-D rigid motion has 3 degrees of freedom:
    two pairings leave one distance to check, and under a large pose uncertainty almost any
    two landmarks at the right distance pass every gate (measured at 5 m / 30 deg: all 17
    scans with false pairings had 1 to 3 pairings, all wrong)."""
    if len(hyp.pairs) >= min_pairs:
        return False
    return any(int(np.count_nonzero(frame.compatible[i])) > 1 for i, _ in hyp.pairs)
