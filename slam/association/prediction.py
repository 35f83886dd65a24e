"""The prediction every associator shares (docs/slam_association.md
section 2).

All associators use the same predicted landmarks, the same innovation covariances, the same
individual gate ``CHI2_2_GATE``, the same one-to-one rule and the same new-landmark rule
(``classify_unpaired``: new above ``CHI2_2_AUGMENT``, discarded between the gates, as in
Bailey's ``data_associate.m``), so that a comparison measures the method, not the bookkeeping.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from slam.association.base import Scan
from slam.ekf import EkfSlam, JointInnovation, noise_stack
from slam.errors import ModelError
from slam.linalg import (
    blocks2,
    inverse_quadratic_form,
    mahalanobis2,
    marginal_innovation_covariances,
)
from slam.sensor import FieldOfView, sensor_points
from slam.stats import chi2_ppf


@lru_cache(maxsize=256)
def chi2_gate(dof: int, p: float = 0.99) -> float:
    """``chi2.ppf(p, dof)``, cached."""
    if dof <= 0:
        raise ModelError(f"chi-square gate needs dof >= 1, got {dof}")
    return float(chi2_ppf(p, dof))


#: individual compatibility gate, chi2(2, 0.99) = 9.2103
CHI2_2_GATE = chi2_gate(2, 0.99)
#: new-landmark gate, chi2(2, 0.999) = 13.8155
CHI2_2_AUGMENT = chi2_gate(2, 0.999)


@dataclass(frozen=True)
class Prediction:
    """The map landmarks predicted into the (widened) field of view.

    ``S`` is ``H P H'`` without measurement noise: add each observation's R.
    """

    slots: np.ndarray  # (n,) int
    zhat: np.ndarray  # (n, 2)
    H_pose: np.ndarray  # (n, 2, 3)
    H_landmark: np.ndarray  # (n, 2, 2)
    S: np.ndarray  # (n, 2, 2)
    points_robot: np.ndarray  # (n, 2)

    @property
    def size(self) -> int:
        return int(self.slots.shape[0])


def _empty_prediction() -> Prediction:
    return Prediction(
        slots=np.zeros(0, dtype=np.intp),
        zhat=np.zeros((0, 2)),
        H_pose=np.zeros((0, 2, 3)),
        H_landmark=np.zeros((0, 2, 2)),
        S=np.zeros((0, 2, 2)),
        points_robot=np.zeros((0, 2)),
    )


def scan_noise(scan: Scan) -> np.ndarray:
    """The scan's noise covariances as (m, 2, 2)."""
    return noise_stack(scan.noise_cov, scan.size)


def predict_landmarks(
    ekf: EkfSlam,
    fov: FieldOfView | None,
    widen_sigma: float = 3.0,
    eligible: np.ndarray | None = None,
) -> Prediction:
    """Predict the landmarks that may be in view.

    A landmark at robot-frame distance rho is kept if it is inside ``fov`` widened by
    ``widen_sigma * sqrt(lambda_max(P_xy) + rho^2 P_thth + trace(P_landmark))``: the pose
    position, the heading and the landmark's own uncertainty. ``fov=None``: no field of view,
    every landmark is kept. The field of view is tested in the sensor's frame
    (:func:`slam.sensor.sensor_points`: a mounted sensor's). ``eligible``: only these slots
    may be kept (``Scan.map_slots``; None: every slot).
    """
    n_lm = ekf.n_landmarks
    if n_lm == 0 or (eligible is not None and eligible.size == 0):
        return _empty_prediction()
    pose = ekf.pose
    p = ekf.P
    lms = ekf.landmarks
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = lms - pose[:2]
    pts = np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))
    if fov is None:
        slots = np.arange(n_lm, dtype=np.intp)
    else:
        diag = np.diag(p)[3:]
        lm_trace = diag[0::2] + diag[1::2]
        pos_var = float(np.linalg.eigvalsh(p[:2, :2])[-1])
        rho2 = np.einsum("ij,ij->i", pts, pts)
        margin = widen_sigma * np.sqrt(pos_var + rho2 * p[2, 2] + lm_trace)
        inside = fov.contains(sensor_points(ekf.observation, pts), margin)
        slots = np.flatnonzero(inside).astype(np.intp)
    if eligible is not None:
        slots = slots[np.isin(slots, eligible)]
    if slots.size == 0:
        return _empty_prediction()
    zhat, h_pose, h_lm = ekf.predict_measurements(slots)
    cols = ekf.landmark_rows(slots)
    p_rl = np.stack((p[:3, cols], p[:3, cols + 1]), axis=-1).transpose(1, 0, 2)  # (n, 3, 2)
    s_pred = marginal_innovation_covariances(h_pose, h_lm, p[:3, :3], p_rl, blocks2(p, cols))
    return Prediction(
        slots=slots, zhat=zhat, H_pose=h_pose, H_landmark=h_lm, S=s_pred, points_robot=pts[slots]
    )


def individual_compatibility(ekf: EkfSlam, scan: Scan, pred: Prediction) -> np.ndarray:
    """(m, n) squared Mahalanobis distances of observation i to predicted landmark j, with
    ``S_j + R_i`` and the residual wrapped (inf where that covariance is not PD)."""
    m, n = scan.size, pred.size
    if m == 0 or n == 0:
        return np.zeros((m, n))
    z = np.asarray(scan.z, dtype=float)
    nu = ekf.observation.residual(z[:, None, :], pred.zhat[None, :, :])  # (m, n, 2)
    s = pred.S[None, :, :, :] + scan_noise(scan)[:, None, :, :]  # (m, n, 2, 2)
    return mahalanobis2(nu, s)


def pair_innovation(
    ekf: EkfSlam,
    scan: Scan,
    pairs: Sequence[tuple[int, int]],
    linearisation_pose: np.ndarray | None = None,
) -> JointInnovation:
    """:meth:`EkfSlam.joint_innovation` of the (observation, slot) ``pairs`` of ``scan``."""
    obs = [int(i) for i, _ in pairs]
    z = np.asarray(scan.z, dtype=float).reshape(-1, 2)[obs]
    return ekf.joint_innovation(
        z, scan_noise(scan)[obs], [int(j) for _, j in pairs], linearisation_pose
    )


def joint_innovation(
    ekf: EkfSlam,
    scan: Scan,
    pairs: Sequence[tuple[int, int]],
    linearisation_pose: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Joint innovation (2k,) and its covariance (2k, 2k) with all cross-covariances of the
    (observation, slot) ``pairs`` (:meth:`EkfSlam.joint_innovation`; with
    ``linearisation_pose`` x* linearised there, docs/slam_association.md section 4,
    step 6)."""
    if not pairs:
        return np.zeros(0), np.zeros((0, 0))
    inn = pair_innovation(ekf, scan, pairs, linearisation_pose)
    return inn.nu, inn.S


def joint_nis(
    ekf: EkfSlam,
    scan: Scan,
    pairs: Sequence[tuple[int, int]],
    linearisation_pose: np.ndarray | None = None,
) -> float:
    """``nu' S^-1 nu`` of the joint hypothesis (0 for none, inf if S is not PD)."""
    nu, s = joint_innovation(ekf, scan, pairs, linearisation_pose)
    if nu.size == 0:
        return 0.0
    return inverse_quadratic_form(s, nu)  # scipy's cho_factor / cho_solve numbers


def classify_unpaired(
    D: np.ndarray,
    paired_obs: Sequence[int] | set[int],
    augment_gate: float = CHI2_2_AUGMENT,
) -> tuple[list[int], list[int]]:
    """Split the unpaired observations (rows of D not in ``paired_obs``) into new (farther
    than ``augment_gate`` from every predicted landmark, or none predicted) and discarded."""
    paired = set(int(i) for i in paired_obs)
    new: list[int] = []
    discarded: list[int] = []
    for i in range(D.shape[0]):
        if i in paired:
            continue
        if D.shape[1] == 0 or float(np.min(D[i])) > augment_gate:
            new.append(i)
        else:
            discarded.append(i)
    return new, discarded


def gated_pairs(dist: np.ndarray, gate: float = CHI2_2_GATE) -> list[tuple[int, int]]:
    """All (observation, column) pairs with ``dist < gate``, by increasing distance (ties by
    observation, then column)."""
    rows, cols = np.nonzero(dist < gate)
    order = np.lexsort((cols, rows, dist[rows, cols]))
    return [(int(rows[t]), int(cols[t])) for t in order]
