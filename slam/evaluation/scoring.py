"""Scoring: association confusion against the true ids (:class:`AssociationScorer`, kept by
the runner as it goes) and the score of a whole run (:func:`score_run`): association
confusion and duplicates (with true ids), pose NEES, ATE and RPE (with a truth trajectory), and
the NIS of every pairing and every joint update (always: it needs no truth).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from slam.association.scoring import OUTCOMES, AssociationScorer, duplicates_of
from slam.errors import ModelError
from slam.evaluation.metrics import pose_nees
from slam.evaluation.trajectory import (
    DEFAULT_MAX_DIFF_NS,
    Ate,
    Rpe,
    Trajectory,
    associate_by_time,
    ate,
    rpe,
)
from slam.runner import RunLog
from slam.stats import chi2_ppf

#: two-sided confidence of the NEES and NIS bounds
DEFAULT_CONFIDENCE = 0.95


@dataclass(frozen=True)
class ChiSquareSummary:
    """Values of a chi-square statistic with ``dof[i]`` degrees of freedom each: how many, the
    mean of value / dof (1 for a consistent filter), and the fractions inside, above and below
    the two-sided ``confidence`` bounds ``chi2.ppf([(1 - c)/2, (1 + c)/2], dof)``."""

    n: int
    mean_per_dof: float
    inside: float
    above: float
    below: float
    confidence: float


def chi_square_summary(
    values: np.ndarray, dof: np.ndarray, confidence: float = DEFAULT_CONFIDENCE
) -> ChiSquareSummary:
    v = np.asarray(values, dtype=float).reshape(-1)
    d = np.broadcast_to(np.asarray(dof, dtype=float), v.shape)
    ok = np.isfinite(v) & (d > 0)
    v, d = v[ok], d[ok]
    if v.size == 0:
        return ChiSquareSummary(0, float("nan"), 0.0, 0.0, 0.0, confidence)
    a = (1.0 - confidence) / 2.0
    lo, hi = chi2_ppf(a, d), chi2_ppf(1.0 - a, d)
    above = float(np.mean(v > hi))
    below = float(np.mean(v < lo))
    return ChiSquareSummary(
        int(v.size), float(np.mean(v / d)), 1.0 - above - below, above, below, confidence
    )


@dataclass(frozen=True)
class RunScore:
    """The score of one run (:func:`score_run`). Association figures (over the
    ``scored_decisions`` whose sets had true ids) are None without true ids; NEES and ATE are
    None without a truth trajectory. ``nees_inside`` is the fraction of
    decisions whose single-run NEES is inside the two-sided chi2(3) bounds."""

    decisions: int
    scored_decisions: int
    association: dict[str, int] | None
    right_decisions: float | None
    duplicates: int | None
    nees: np.ndarray | None
    nees_mean: float | None
    nees_inside: float | None
    nis_joint: ChiSquareSummary
    nis_pairs: ChiSquareSummary
    ate_aligned: Ate | None
    ate_unaligned: Ate | None
    counts: dict[str, int]
    #: relative pose error per metre of true path (slam.evaluation.trajectory.rpe)
    rpe: Rpe | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain numbers (the NEES series left out), for JSON."""
        out = asdict(self)
        out.pop("nees")
        return out


def truth_of(log: RunLog) -> Trajectory | None:
    """The truth the decisions carry (each observation set's ``true_pose``), if all do."""
    poses = log.true_poses()
    return None if poses is None else Trajectory(log.stamps_ns(), poses)


def score_run(
    log: RunLog,
    truth: Trajectory | None = None,
    *,
    max_diff_ns: int = DEFAULT_MAX_DIFF_NS,
    confidence: float = DEFAULT_CONFIDENCE,
) -> RunScore:
    """Score a run. ``truth``: the true trajectory (default: the decisions' own true poses);
    each decision is matched to the nearest true pose within ``max_diff_ns``."""
    decisions = log.decisions
    outcomes = log.outcomes()
    association = right = None
    if outcomes is not None:
        association = {name: int(outcomes[:, k].sum()) for k, name in enumerate(OUTCOMES)}
        right = float(np.mean((outcomes[:, 1] == 0) & (outcomes[:, 2] == 0)
                              & (outcomes[:, 3] == 0)))
    truth = truth if truth is not None else truth_of(log)
    nees = nees_mean = nees_inside = None
    ate_a = ate_u = None
    rpe_1m = None
    if truth is not None and decisions:
        est = Trajectory(log.stamps_ns(), log.poses())
        i_est, i_ref = associate_by_time(est.stamps_ns, truth.stamps_ns, max_diff_ns)
        if i_est.size:
            nees = np.full(len(decisions), np.nan)
            nees[i_est] = pose_nees(truth.poses[i_ref], est.poses[i_est], log.pose_covs()[i_est])
            nees_mean = float(np.nanmean(nees))
            s = chi_square_summary(nees[i_est], np.full(i_est.size, 3), confidence)
            nees_inside = s.inside
            try:
                ate_a = ate(est, truth, align=True, max_diff_ns=max_diff_ns)
                ate_u = ate(est, truth, align=False, max_diff_ns=max_diff_ns)
            except ModelError:
                ate_a = ate_u = None
            try:
                rpe_1m = rpe(est, truth, max_diff_ns=max_diff_ns)
            except ModelError:  # a path shorter than one delta
                rpe_1m = None
    joint = [d.joint_nis for d in decisions if d.joint_dof > 0]
    joint_dof = [d.joint_dof for d in decisions if d.joint_dof > 0]
    pairs = np.concatenate([d.pair_nis for d in decisions]) if decisions else np.zeros(0)
    return RunScore(
        decisions=len(decisions), scored_decisions=0 if outcomes is None else len(outcomes),
        association=association, right_decisions=right,
        duplicates=log.duplicates, nees=nees, nees_mean=nees_mean, nees_inside=nees_inside,
        nis_joint=chi_square_summary(np.asarray(joint), np.asarray(joint_dof), confidence),
        nis_pairs=chi_square_summary(pairs, np.full(pairs.size, 2), confidence),
        ate_aligned=ate_a, ate_unaligned=ate_u, counts=dict(log.counts), rpe=rpe_1m,
    )


__all__ = [
    "DEFAULT_CONFIDENCE",
    "OUTCOMES",
    "AssociationScorer",
    "ChiSquareSummary",
    "RunScore",
    "chi_square_summary",
    "duplicates_of",
    "score_run",
    "truth_of",
]
