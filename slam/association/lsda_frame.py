"""LSDA's view of one scan (docs/slam_association.md section 4, steps 0 and 1), and the per-scan
memo of its pure functions.

Conventions of every LSDA module: ``p`` are the observations as points in the robot frame,
``q`` the predicted map landmarks in the robot frame at the estimated pose; a pair
``(i, j)`` is observation ``i`` with prediction column ``j`` (``frame.pred.slots[j]`` is the map
slot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from slam.association.base import Scan
from slam.association.prediction import (
    Prediction,
    individual_compatibility,
    predict_landmarks,
    scan_noise,
)
from slam.ekf import EkfSlam, TrialUpdate
from slam.linalg import blocks2
from slam.models.observation import ObservationModel, RangeBearingModel
from slam.sensor import FieldOfView

if TYPE_CHECKING:
    from slam.association.rigid_fit import RigidFit
    from slam.association.verification import Hypothesis

#: (observation, prediction column)
Pair = tuple[int, int]
Pairs = tuple[Pair, ...]


@dataclass(frozen=True)
class ScanFrame:
    """Everything LSDA needs about one scan, computed once (steps 0 and 1). Read-only: the
    filter is read through it, never copied or changed.

    The observations as robot-frame points (:attr:`p`, :attr:`p_cov`, :attr:`p_trace`) are
    made when first read: a scan that goes to JCBB or pairs nothing never reads them."""

    ekf: EkfSlam
    scan: Scan
    pred: Prediction
    dist: np.ndarray  # (m, n) individual compatibility D_ij at the estimate
    compatible: np.ndarray  # (m, n) bool, D_ij < gate
    q: np.ndarray  # (n, 2) predicted landmarks in the robot frame
    lm_cov_world: np.ndarray  # (n, 2, 2) landmark covariances (world frame)
    gate: float
    augment_gate: float
    joint_p: float
    #: the observation model of the scan (the filter's when the frame was built)
    observation: ObservationModel
    lm_trace: np.ndarray = field(init=False)  # (n,) traces of lm_cov_world

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "lm_trace", self.lm_cov_world[:, 0, 0] + self.lm_cov_world[:, 1, 1]
        )

    @cached_property
    def p(self) -> np.ndarray:
        """(m, 2) observations in the robot frame."""
        if not self.scan.size:
            return np.zeros((0, 2))
        return self.observation.to_robot_xy(np.asarray(self.scan.z, dtype=float))

    @cached_property
    def p_cov(self) -> np.ndarray:
        """(m, 2, 2) their covariances: ``G R G'`` with ``G = d(robot xy)/dz`` at the zero
        pose."""
        z = np.asarray(self.scan.z, dtype=float)
        return _robot_xy_covariances(self.observation, z, scan_noise(self.scan))

    @cached_property
    def p_trace(self) -> np.ndarray:
        """(m,) traces of :attr:`p_cov`."""
        return self.p_cov[:, 0, 0] + self.p_cov[:, 1, 1]

    @property
    def m(self) -> int:
        return self.scan.size

    @property
    def n(self) -> int:
        return int(self.q.shape[0])


def _robot_xy_covariances(observation: ObservationModel, z: np.ndarray,
                          r: np.ndarray) -> np.ndarray:
    """``G R G'`` (m, 2, 2) of the observations ``z`` (m, 2) with noise ``r`` (m, 2, 2), ``G``
    the Jacobian of :meth:`inverse` at the zero pose in z. For the range-bearing model its
    entries in plain floats, the expressions of :meth:`RangeBearingModel.inverse` (the same
    numbers without its per-observation arrays)."""
    m = z.shape[0]
    if type(observation) is RangeBearingModel:
        rows = []
        for rng, bearing in z.reshape(-1, 2).tolist():
            a = 0.0 + bearing  # the zero pose's heading plus the bearing, as inverse() sums
            c, s = math.cos(a), math.sin(a)
            rows.append(((c, -rng * s), (s, rng * c)))
        g_z = np.array(rows, dtype=float).reshape(m, 2, 2)
    else:
        origin = np.zeros(3)
        g_z = np.empty((m, 2, 2))
        for i in range(m):
            g_z[i] = observation.inverse(origin, z[i])[2]
    return g_z @ r @ g_z.transpose(0, 2, 1)


@dataclass
class ScanCache:
    """The memo of one scan (make a new one per scan). Everything in it is a pure function of
    the frame and the key, so it changes the time of a scan, never its result.

    ``fits``: :func:`~slam.association.rigid_fit.rigid_fit` per pair set (the refit rounds and
    the consensus refine the same pairs often); ``trials``: the trial update of a hypothesis
    per (pairs, linearisation pose) (the last reassignment round, the joint test and the final
    new-landmark rule condition on the same hypothesis), None when its S is not positive
    definite; ``subsets``: the verification outcome per consensus subset (it does not depend
    on the seed the subset came from); ``rounds``: the outcome of verification from the start
    of a refit round on, per (round, pairs), the round -1 for the conditioned (last) one: the
    fit of a round is that of its pairs, so two subsets whose rounds meet go on the same way
    from there (the outcome is ``(accepted pairs, joint NIS, corrected pose, fit, dropped)``,
    or None when rejected); ``reassigned``: the reassignment of a round before the conditioned
    one, per pairs (in their fit's own frame: the same whichever round).
    """

    fits: dict[Pairs, RigidFit | None] = field(default_factory=dict)
    trials: dict[tuple[Pairs, bytes], TrialUpdate | None] = field(default_factory=dict)
    subsets: dict[Pairs, Hypothesis | None] = field(default_factory=dict)
    reassigned: dict[Pairs, list[Pair]] = field(default_factory=dict)
    rounds: dict[tuple[int, Pairs],
                 tuple[list[Pair], float, np.ndarray, RigidFit, int] | None] = field(
        default_factory=dict)


def build_frame(
    ekf: EkfSlam,
    scan: Scan,
    fov: FieldOfView | None,
    widen_sigma: float,
    gate: float,
    augment_gate: float,
    joint_p: float,
) -> ScanFrame:
    """Steps 0 and 1: the shared prediction and D, the observations as robot-frame points with
    their covariances, the predicted landmarks' covariances."""
    pred = predict_landmarks(ekf, fov, widen_sigma, scan.map_slots)
    dist = individual_compatibility(ekf, scan, pred)
    return ScanFrame(
        ekf=ekf, scan=scan, pred=pred, dist=dist, compatible=dist < gate, q=pred.points_robot,
        lm_cov_world=blocks2(ekf.P, ekf.landmark_rows(pred.slots)), gate=gate,
        augment_gate=augment_gate, joint_p=joint_p, observation=ekf.observation,
    )
