"""EKF-SLAM with 2-D point landmarks: state ``[x, y, heading, l1x, l1y, ...]``, full covariance.

The state grows as landmarks are added, so it is kept in plain arrays rather than in a
fixed-size filter object. Prediction touches only the pose rows and columns (O(N) per control
step); the batch update costs O(N^2 k) for k observations: the rows of ``P H'`` are formed from
the 3 + 2k columns of P that H touches, never from a dense H.

Jacobians are evaluated in three places only, one per kind: :meth:`EkfSlam.propagate` (motion),
:meth:`EkfSlam.predict_measurements` (update, joint innovation, the associators' prediction)
and :meth:`EkfSlam.initialise_landmarks` (augmentation). A different linearisation (the ideal
EKF of :mod:`slam.evaluation.ideal`, or the Jacobian policy) changes those and nothing else.

The Jacobian policy (``jacobians``): ``"standard"`` linearises at the current estimate;
``"fej"`` is the First-Estimates-Jacobian EKF (Huang, Mourikis and Roumeliotis, ICRA 2008, IJRR
2010): the propagation Jacobian's heading column uses the two propagated position estimates,
``J (p_{k+1|k} - p_{k|k-1})``, the measurement Jacobians the propagated pose ``p_{k|k-1}`` and
each landmark's first estimate, and a new landmark's ``G_pose`` the propagated pose and its own
estimate. Then the global translation and rotation stay unobservable in the linearised filter,
as they are in the true system (docs/slam.md, "First-Estimates Jacobians"). The means (the
prediction, ``zhat``, the landmark a measurement puts on the map) are the estimate's under both.

What an update *would* do, without doing it, is :meth:`EkfSlam.joint_innovation` (the joint
innovation of k pairings with all cross-covariances) and :meth:`EkfSlam.trial_update` (its
factorisation, and the would-be state and covariance, or any rows of them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, cast

import numpy as np
import scipy.linalg

from slam.errors import CovarianceError, ModelError, SlamError
from slam.geometry import wrap_angle
from slam.linalg import (
    block_diag2,
    blocks2,
    mahalanobis2,
    mahalanobis2_float,
    pair_indices,
    stacked_jacobian,
    submatrix,
    whitened_gain,
)
from slam.models.motion import FejMotionModel, MotionModel
from slam.models.observation import FejObservationModel, ObservationModel
from slam.policy import DEFAULT_JACOBIANS as DEFAULT_JACOBIANS
from slam.policy import JACOBIAN_POLICIES as JACOBIAN_POLICIES
from slam.policy import JacobianPolicy as JacobianPolicy

UpdateForm = Literal["cholesky", "joseph"]

#: the pose's rows at the top of the state; the landmarks follow, two rows each
POSE_DIM = 3
#: relative tolerance of the symmetry check of the covariance
_SYMMETRY_RTOL = 1e-9
#: the covariance may be positive semi-definite: its smallest eigenvalue must be at least
#: ``-_PSD_RTOL * max(1, max |P|)`` (rounding of exact zeros, e.g. an anchored first pose)
_PSD_RTOL = 1e-12


def noise_stack(noise_covs: np.ndarray, k: int) -> np.ndarray:
    """Per-observation noise covariances (k, 2, 2) from a shared (2, 2) or a (k, 2, 2)."""
    r = np.asarray(noise_covs, dtype=float)
    if r.shape == (2, 2):
        return np.broadcast_to(r, (k, 2, 2))
    if r.shape != (k, 2, 2):
        raise ModelError(f"noise covariances must be (2, 2) or ({k}, 2, 2), got {r.shape}")
    return r


def _smallest_eigenvalue_if_not_pd(p: np.ndarray) -> float | None:
    """None when ``p`` is positive definite (its Cholesky succeeds: the fast path), else the
    smallest eigenvalue of its symmetric part."""
    try:
        np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        return float(np.linalg.eigvalsh(0.5 * (p + p.T))[0]) if p.size else 0.0
    return None


class StaleTrialError(SlamError):
    """A :class:`TrialUpdate` was read after its filter changed."""


@dataclass(frozen=True)
class JointInnovation:
    """The joint innovation of k observations of k distinct landmarks.

    ``idx`` (3 + 2k,): the state indices ``H`` acts on (the pose, then the landmarks in
    order); ``nu`` (2k,); ``S`` (2k, 2k) ``= H P H' + R`` with all cross-covariances,
    symmetrised; ``H`` (2k, 3 + 2k) over ``idx``.
    """

    idx: np.ndarray
    nu: np.ndarray
    S: np.ndarray
    H: np.ndarray

    @property
    def size(self) -> int:
        """The number of observations k."""
        return int(self.nu.shape[0]) // 2


@dataclass(frozen=True)
class UpdateInnovation:
    """The innovation of the last :meth:`EkfSlam.update` (what a consistency check needs
    without any truth): ``nu`` (2k,), ``S`` (2k, 2k), the joint NIS ``nu' S^-1 nu`` with
    :attr:`dof` ``= 2k`` degrees of freedom and ``logdet = log det S`` (for the likelihood of
    the innovations), both from the update's own factorisation."""

    nu: np.ndarray
    S: np.ndarray
    nis: float
    logdet: float = math.nan

    @property
    def dof(self) -> int:
        """The degrees of freedom of :attr:`nis`: 2k."""
        return int(self.nu.shape[0])

    def pair_nis(self) -> np.ndarray:
        """Each observation's NIS (k,) under its own 2 x 2 block of S (2 degrees of freedom);
        computed once (the runner and the writers both ask), a fresh copy each call."""
        done = self.__dict__.get("_pair_nis")
        if done is None:
            done = block_nis(self.nu, self.S)
            self.__dict__["_pair_nis"] = done  # frozen: not a field, not compared
        return done.copy()


#: up to this many pairings :func:`block_nis` works in plain floats
_BLOCK_NIS_FLOATS_MAX = 8


def block_nis(nu: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Each pairing's NIS (k,) of a joint innovation ``nu`` (2k,) under its own 2 x 2
    diagonal block of ``s`` (2k, 2k): :func:`~slam.linalg.mahalanobis2` of the blocks. Up to
    :data:`_BLOCK_NIS_FLOATS_MAX` pairings of float64 arrays in plain floats: the same IEEE
    operations in the same order as mahalanobis2's arrays (``x**2`` is numpy's ``x * x``), so
    the same numbers, without a dozen numpy calls on a scan's few pairings."""
    k = nu.shape[0] // 2
    if not (k <= _BLOCK_NIS_FLOATS_MAX and nu.dtype == np.float64 and s.dtype == np.float64
            and nu.shape == (2 * k,) and s.shape == (2 * k, 2 * k)):
        blocks = s.reshape(k, 2, k, 2)[np.arange(k), :, np.arange(k), :]
        return mahalanobis2(nu.reshape(k, 2), blocks)
    v = nu.tolist()
    rows = s.tolist()
    out = []
    for i in range(k):
        r0, r1 = rows[2 * i], rows[2 * i + 1]
        out.append(mahalanobis2_float(v[2 * i], v[2 * i + 1],
                                      r0[2 * i], r0[2 * i + 1], r1[2 * i], r1[2 * i + 1]))
    return np.array(out, dtype=float)


class EkfSlam:
    """EKF-SLAM filter.

    ``update_form``: ``"cholesky"`` (default; ``P -= W1 W1'`` with ``W1 = P H' L^-T``,
    ``S = L L'``: one symmetric rank-2k downdate, as in Bailey's ``KF_cholesky_update``) or
    ``"joseph"`` (``(I - K H) P (I - K H)' + K R K'``, evaluated on the touched columns only).

    ``jacobians``: ``"fej"`` (default, :data:`DEFAULT_JACOBIANS`) or ``"standard"`` (module
    docstring). FEJ keeps two linearisation records: :attr:`lin_pose`, the pose the current
    step is linearised at (the last propagated pose ``p_{k|k-1}``; the initial pose before any
    propagation), and one first estimate per landmark slot (:attr:`landmark_first_estimates`,
    indexed like the landmark rows). Whoever sets ``x`` and ``P`` directly calls
    :meth:`reset_linearisation` afterwards; whoever removes landmark slots removes their
    records through :meth:`remove_landmarks` or :meth:`merge_landmarks` (the first estimates
    are a registered landmark record, :meth:`register_landmark_record`).
    """

    def __init__(
        self,
        pose: np.ndarray,
        pose_cov: np.ndarray,
        motion: MotionModel,
        observation: ObservationModel,
        *,
        update_form: UpdateForm = "cholesky",
        jacobians: JacobianPolicy = DEFAULT_JACOBIANS,
    ) -> None:
        pose = np.asarray(pose, dtype=float)
        pose_cov = np.asarray(pose_cov, dtype=float)
        if pose.shape != (3,) or pose_cov.shape != (3, 3):
            raise ModelError(
                f"pose (3,) and pose_cov (3, 3) expected, got {pose.shape}, {pose_cov.shape}"
            )
        if update_form not in ("cholesky", "joseph"):
            raise ModelError(f"update_form must be 'cholesky' or 'joseph', got {update_form!r}")
        if jacobians not in JACOBIAN_POLICIES:
            raise ModelError(
                f"jacobians must be one of {', '.join(JACOBIAN_POLICIES)}, got {jacobians!r}"
            )
        if jacobians == "fej":
            for model, method in (
                (motion, "fej_pose_jacobian"),
                (observation, "fej_inverse_pose_jacobian"),
                (observation, "predict_batch_fej"),
            ):
                if not callable(getattr(model, method, None)):
                    raise ModelError(
                        f"jacobians='fej' needs {type(model).__name__}.{method} "
                        "(slam.models.FejMotionModel / FejObservationModel)"
                    )
        self.x = pose.copy()
        self.x[2] = wrap_angle(float(self.x[2]))
        self.P = pose_cov.copy()
        self.motion = motion
        self.observation = observation
        self.update_form: UpdateForm = update_form
        self.jacobians: JacobianPolicy = jacobians
        #: incremented by every change of the filter (predict, update, augment, remove, merge)
        self.revision = 0
        #: the pose this step's Jacobians are evaluated at under FEJ: the last propagated pose
        #: p_{k|k-1} (kept under both policies; only FEJ reads it)
        self.lin_pose = self.x[:3].copy()
        #: names of per-landmark arrays kept aligned with the map (:meth:`register_landmark_record`)
        self.landmark_records: list[str] = []
        # the per-landmark first estimates (FEJ only, else None): row s is slot s's first
        # estimate; registered so that removals and merges drop its rows with the slots'
        self._lm_first: np.ndarray | None = None
        if jacobians == "fej":
            self._lm_first = np.zeros((0, 2))
            self.register_landmark_record("_lm_first")
        #: the innovation of the last :meth:`update` (None before the first)
        self.last_update: UpdateInnovation | None = None
        self.check_covariance()

    # ---- views -------------------------------------------------------------------------
    @property
    def n_landmarks(self) -> int:
        return (self.x.shape[0] - 3) // 2

    @property
    def pose(self) -> np.ndarray:
        """The pose estimate (3,), a view into ``x``."""
        return self.x[:3]

    @property
    def pose_cov(self) -> np.ndarray:
        """The pose covariance (3, 3), a view into ``P``."""
        return self.P[:3, :3]

    @property
    def landmarks(self) -> np.ndarray:
        """All landmark estimates (N, 2), a view into ``x``."""
        return self.x[3:].reshape(-1, 2)

    @staticmethod
    def landmark_rows(slots: np.ndarray) -> np.ndarray:
        """The first state row of each landmark slot (vectorised, not checked): landmark
        ``s`` is ``x[r:r + 2]`` with ``r = landmark_rows(s)``. With :meth:`_slot`, the only
        place that knows where the landmarks are in the state."""
        return POSE_DIM + 2 * np.asarray(slots, dtype=np.intp)

    def _slot(self, slot: int) -> int:
        """The first state row of one landmark slot, checked."""
        if not 0 <= slot < self.n_landmarks:
            raise ModelError(f"landmark slot {slot} out of range (map has {self.n_landmarks})")
        return POSE_DIM + 2 * slot

    def landmark(self, slot: int) -> np.ndarray:
        i = self._slot(slot)
        return self.x[i : i + 2]

    def landmark_cov(self, slot: int) -> np.ndarray:
        i = self._slot(slot)
        return self.P[i : i + 2, i : i + 2]

    def state_indices(self, slots: Sequence[int]) -> np.ndarray:
        """Indices into ``x`` of the pose followed by the given landmarks (3 + 2k,)."""
        idx = [0, 1, 2]
        for s in slots:
            i = self._slot(int(s))
            idx += [i, i + 1]
        return np.array(idx, dtype=np.intp)

    def copy(self) -> EkfSlam:
        other = object.__new__(EkfSlam)
        other.x = self.x.copy()
        other.P = self.P.copy()
        other.motion = self.motion
        other.observation = self.observation
        other.update_form = self.update_form
        other.jacobians = self.jacobians
        other.revision = 0
        other.lin_pose = self.lin_pose.copy()
        other._lm_first = None
        other.landmark_records = list(self.landmark_records)
        other.last_update = self.last_update
        for name in self.landmark_records:
            setattr(other, name, np.array(getattr(self, name), copy=True))
        return other

    # ---- the FEJ linearisation records ---------------------------------------------------
    @property
    def landmark_first_estimates(self) -> np.ndarray:
        """Each landmark slot's first estimate (N, 2), a copy; the FEJ linearisation point of
        its measurement Jacobians. Under ``"standard"`` the current estimates."""
        return self._first_estimates(np.arange(self.n_landmarks)).copy()

    def _first_estimates(self, slots: np.ndarray) -> np.ndarray:
        """The first estimates (k, 2) of ``slots`` (FEJ), checked against the map size."""
        first = self._lm_first
        if first is None:
            return self.landmarks[slots]
        if first.shape[0] != self.n_landmarks:
            raise ModelError(
                f"the filter has {first.shape[0]} landmark linearisation records for "
                f"{self.n_landmarks} landmarks: x was set directly; call reset_linearisation()"
            )
        return first[slots]

    def reset_linearisation(self) -> None:
        """Linearise from here on at the current estimate: :attr:`lin_pose` = the pose and
        every landmark's first estimate = its estimate (after setting ``x`` and ``P`` by hand,
        or to start FEJ afresh from a given state)."""
        self.lin_pose = self.x[:3].copy()
        if self._lm_first is not None:
            self._lm_first = self.landmarks.copy()

    def _append_landmark_records(self, new_landmarks: np.ndarray) -> None:
        """Records of the landmarks just appended to the state (k, 2), in slot order."""
        if self._lm_first is not None:
            self._lm_first = np.vstack((self._lm_first, new_landmarks.reshape(-1, 2)))

    # ---- Jacobians: the only places the filter linearises ------------------------------
    def propagate(
        self, control: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pose after ``control`` and the motion Jacobians ``(new_pose, F_pose (3, 3),
        F_control (3, k))`` (used by :meth:`predict`). ``standard``: at the current estimate;
        ``fej``: ``F_pose``'s heading column from the two propagated positions,
        ``J (p_{k+1|k} - p_{k|k-1})`` (:attr:`lin_pose` is ``p_{k|k-1}``); ``F_control`` at the
        estimate under both (it does not act on the unobservable directions)."""
        new_pose, f_pose, f_control = self.motion.predict(self.x[:3], control, dt_s)
        if self.jacobians == "fej":
            motion = cast(FejMotionModel, self.motion)
            f_pose = motion.fej_pose_jacobian(self.lin_pose[:2], new_pose[:2])
        return new_pose, f_pose, f_control

    def predict_measurements(
        self, slots: np.ndarray | Sequence[int], pose: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The predicted measurements ``zhat`` (k, 2) of the landmarks ``slots`` and the
        Jacobians ``H_pose`` (k, 2, 3), ``H_landmark`` (k, 2, 2). ``zhat`` is at the estimates.
        The Jacobians: ``standard``, at the pose estimate and the landmark estimates; ``fej``,
        at :attr:`lin_pose` and each landmark's first estimate. With ``pose`` given, ``zhat``
        and the Jacobians are at that pose and the landmark estimates under both policies (an
        associator's own linearisation point). Used by :meth:`update`,
        :meth:`joint_innovation` and the associators' prediction. The slots are not checked
        here (the callers have)."""
        slots = np.asarray(slots, dtype=np.intp)
        lms = self.x[pair_indices(self.landmark_rows(slots))].reshape(-1, 2)
        if pose is not None or self.jacobians == "standard":
            return self.observation.predict_batch(self.x[:3] if pose is None else pose, lms)
        fej = cast(FejObservationModel, self.observation)
        return fej.predict_batch_fej(self.x[:3], lms, self.lin_pose, self._first_estimates(slots))

    def initialise_landmarks(
        self, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """New landmarks from observations ``z`` (k, 2) at the current pose and their Jacobians:
        ``(landmarks (2k,), G_pose (2k, 3), G_z (k, 2, 2))`` (used by :meth:`augment`, one
        observation at a time in order). ``fej``: ``G_pose`` at :attr:`lin_pose` and the new
        landmark's estimate (``[I, J (l - p_{k|k-1})]``), so that the landmark's row of the
        rotation direction is ``J l``; ``G_z`` at the estimate under both."""
        k = z.shape[0]
        pose = self.x[:3].copy()
        new_x = np.empty(2 * k)
        g_pose = np.empty((2 * k, 3))
        g_z = np.empty((k, 2, 2))
        fej = cast(FejObservationModel, self.observation) if self.jacobians == "fej" else None
        for i in range(k):
            lm, gp, gz = self.observation.inverse(pose, z[i])
            if fej is not None:
                gp = fej.fej_inverse_pose_jacobian(self.lin_pose, lm)
            new_x[2 * i : 2 * i + 2] = lm
            g_pose[2 * i : 2 * i + 2] = gp
            g_z[i] = gz
        return new_x, g_pose, g_z

    # ---- prediction --------------------------------------------------------------------
    def predict(
        self, control: np.ndarray, control_cov: np.ndarray, dt_s: float | None = None
    ) -> None:
        """Move the pose by one control with covariance ``control_cov`` (k, k). O(N).

        ``dt_s`` is required by the models that integrate over time (bicycle, unicycle); a
        model whose control already covers the interval (``OdometryIncrementModel``, class
        attribute ``needs_dt_s = False``) takes none."""
        control = np.asarray(control, dtype=float)
        q = np.asarray(control_cov, dtype=float)
        k = control.shape[0] if control.ndim == 1 else -1
        if q.shape != (k, k):
            raise ModelError(f"control_cov must be ({k}, {k}), got {q.shape}")
        if not all(map(math.isfinite, q.ravel().tolist())):  # plain floats: cheaper here
            raise ModelError("control_cov must be finite")
        if dt_s is None:
            if getattr(self.motion, "needs_dt_s", True):
                raise ModelError(f"{type(self.motion).__name__}.predict needs dt_s (seconds)")
            dt_s = 0.0
        new_pose, f_pose, f_control = self.propagate(control, dt_s)
        self.revision += 1
        self.x[:3] = new_pose
        self.lin_pose = new_pose.copy()
        p_rr = f_pose @ self.P[:3, :3] @ f_pose.T + f_control @ q @ f_control.T
        self.P[:3, :3] = 0.5 * (p_rr + p_rr.T)
        if self.n_landmarks:
            p_rm = f_pose @ self.P[:3, 3:]
            self.P[:3, 3:] = p_rm
            self.P[3:, :3] = p_rm.T

    # ---- what an update would do -------------------------------------------------------
    def joint_innovation(
        self,
        z: np.ndarray,
        noise_covs: np.ndarray,
        slots: Sequence[int],
        linearisation_pose: np.ndarray | None = None,
    ) -> JointInnovation:
        """The joint innovation of observations ``z`` (k, 2) of the distinct landmarks
        ``slots``, with all cross-covariances; the filter is not changed.

        With ``linearisation_pose`` x* the measurement model is linearised there:
        ``nu = z - h(x*) - H*(x_hat - x*)``, ``S* = H* P H*' + R`` (the landmarks stay at their
        estimates); docs/slam_association.md section 4, step 6.
        """
        slots = [int(s) for s in slots]
        k = len(slots)
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        if z.shape[0] != k:
            raise ModelError(f"{z.shape[0]} observations for {k} slots")
        if k == 0:
            return JointInnovation(
                np.arange(3, dtype=np.intp), np.zeros(0), np.zeros((0, 0)), np.zeros((0, 3))
            )
        r = noise_stack(noise_covs, k)
        idx = self.state_indices(slots)
        pose_hat = self.pose
        lin = pose_hat if linearisation_pose is None else np.asarray(linearisation_pose, float)
        zhat, h_pose, h_lm = self.predict_measurements(slots, lin)
        nu = self.observation.residual(z, zhat)
        if linearisation_pose is not None:
            dpose = pose_hat - lin
            dpose[2] = wrap_angle(float(dpose[2]))
            nu = self.observation.residual(nu, h_pose @ dpose)
        hc = stacked_jacobian(h_pose, h_lm)
        s = hc @ submatrix(self.P, idx, idx) @ hc.T + block_diag2(r)
        return JointInnovation(idx=idx, nu=nu.reshape(-1), S=0.5 * (s + s.T), H=hc)

    def trial_update(
        self,
        z: np.ndarray,
        noise_covs: np.ndarray,
        slots: Sequence[int],
        linearisation_pose: np.ndarray | None = None,
    ) -> TrialUpdate:
        """The update with ``z`` of ``slots`` as it would be (:class:`TrialUpdate`), without
        changing the filter. :class:`CovarianceError` if the joint S is not positive definite.
        """
        return TrialUpdate(self, self.joint_innovation(z, noise_covs, slots, linearisation_pose))

    # ---- update ------------------------------------------------------------------------
    def update(self, z: np.ndarray, noise_covs: np.ndarray, slots: Sequence[int]) -> None:
        """Batch update with observations ``z`` (k, 2) of the landmarks in ``slots``."""
        slots = [int(s) for s in slots]
        k = len(slots)
        if k == 0:
            return
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        if z.shape[0] != k:
            raise ModelError(f"{z.shape[0]} observations for {k} slots")
        if len(set(slots)) != k:
            raise ModelError(f"a landmark slot appears twice in one update: {slots}")
        r = noise_stack(noise_covs, k)
        idx = self.state_indices(slots)
        zhat, h_pose, h_lm = self.predict_measurements(slots)
        nu = self.observation.residual(z, zhat).reshape(-1)
        hc = stacked_jacobian(h_pose, h_lm)
        pht = self.P[:, idx] @ hc.T  # (n, 2k) = P H'
        r_block = block_diag2(r)
        s = hc @ pht[idx, :] + r_block
        s = 0.5 * (s + s.T)
        chol, w1, y = whitened_gain(  # W1 = P H' L^-T, K = W1 L^-1
            s, pht, nu, f"innovation covariance S ({2 * k}x{2 * k}) is not positive definite")
        self.revision += 1
        self.last_update = UpdateInnovation(
            nu=nu, S=s, nis=float(y @ y), logdet=2.0 * float(np.sum(np.log(np.diag(chol))))
        )
        self.x += w1 @ y
        self.x[2] = wrap_angle(float(self.x[2]))
        if self.update_form == "cholesky":
            self.P -= w1 @ w1.T
        else:
            gain = scipy.linalg.solve_triangular(chol.T, w1.T, lower=False).T
            m = self.P - gain @ pht.T  # (I - K H) P
            m -= (m[:, idx] @ hc.T) @ gain.T  # ... (I - K H)'
            m += gain @ r_block @ gain.T
            self.P = 0.5 * (m + m.T)
        self._check_touched(idx)

    def _check_touched(self, idx: np.ndarray) -> None:
        """Cheap check after an update: a non-negative diagonal and a positive semi-definite
        block of the touched state (the full check is :meth:`check_covariance`)."""
        diag = np.diag(self.P)
        scale = max(1.0, float(np.max(diag)))
        if not (diag >= -_PSD_RTOL * scale).all():
            bad = int(np.argmin(diag))
            raise CovarianceError(f"covariance diagonal element {bad} is {self.P[bad, bad]:.3g}")
        w = _smallest_eigenvalue_if_not_pd(submatrix(self.P, idx, idx))
        if w is not None and w < -_PSD_RTOL * scale:
            raise CovarianceError(
                "covariance of the updated states is not positive semi-definite "
                f"(smallest eigenvalue {w:.3g})"
            )

    # ---- augmentation ------------------------------------------------------------------
    def augment(self, z: np.ndarray, noise_covs: np.ndarray) -> list[int]:
        """Add the landmarks observed as ``z`` (k, 2), with all cross-covariances.

        Returns the new slots, ``n_landmarks, n_landmarks + 1, ...`` in the order of ``z``.
        """
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        k = z.shape[0]
        if k == 0:
            return []
        r = noise_stack(noise_covs, k)
        n = self.x.shape[0]
        new_x, g_pose, g_z = self.initialise_landmarks(z)
        own = np.empty((k, 2, 2))
        for i in range(k):  # one 2x2 product at a time (the same sums as a batch would not be)
            own[i] = g_z[i] @ r[i] @ g_z[i].T
        p_new_old = g_pose @ self.P[:3, :]  # (2k, n)
        p_new_new = g_pose @ self.P[:3, :3] @ g_pose.T + block_diag2(own)
        p = np.empty((n + 2 * k, n + 2 * k))
        p[:n, :n] = self.P
        p[n:, :n] = p_new_old
        p[:n, n:] = p_new_old.T
        p[n:, n:] = 0.5 * (p_new_new + p_new_new.T)
        first = self.n_landmarks
        self.revision += 1
        self.x = np.concatenate((self.x, new_x))
        self.P = p
        self._append_landmark_records(new_x)
        return list(range(first, first + k))

    def replace_state(self, x: np.ndarray, P: np.ndarray, appended: int = 0) -> list[int]:
        """Take the state and covariance of an update computed outside the filter (the window's
        update over cloned poses, :mod:`slam.runner.window`): the same slots in the same rows,
        then ``appended`` new landmarks at the end. No linearisation record of the existing
        slots changes (as after :meth:`update`); the filter's own records (the FEJ first
        estimates) get the new landmarks' rows as after :meth:`augment`, the rows of any other
        registered landmark record are the caller's to append. Returns the new slots."""
        x = np.asarray(x, dtype=float)
        n = self.x.shape[0] + 2 * int(appended)
        if appended < 0 or x.shape != (n,) or np.shape(P) != (n, n):
            raise ModelError(
                f"replace_state: x ({n},) and P ({n}, {n}) expected for {appended} appended "
                f"landmarks, got {x.shape}, {np.shape(P)}"
            )
        first = self.n_landmarks
        self.revision += 1
        self.x = x.copy()
        self.x[2] = wrap_angle(float(self.x[2]))
        p = np.asarray(P, dtype=float)
        self.P = 0.5 * (p + p.T)
        if appended:
            # the new landmarks' first estimates (FEJ), as after augment
            self._append_landmark_records(self.x[x.shape[0] - 2 * int(appended):])
        return list(range(first, first + int(appended)))

    # ---- removing and merging landmarks -------------------------------------------------
    def register_landmark_record(self, name: str) -> None:
        """Declare the attribute ``name``: an array whose first axis is the landmark slot
        (length :attr:`n_landmarks`), kept aligned by :meth:`remove_landmarks` and
        :meth:`merge_landmarks` (the removed slots' rows are dropped) and copied by
        :meth:`copy`. Whoever registers it appends the rows of new landmarks."""
        if not hasattr(self, name):
            raise ModelError(f"landmark record {name!r} is not an attribute of the filter")
        if name not in self.landmark_records:
            self.landmark_records.append(name)

    def _check_slots(self, slots: Sequence[int] | np.ndarray, what: str) -> np.ndarray:
        out = np.asarray(slots, dtype=np.intp).reshape(-1)
        if out.size and (out.min() < 0 or out.max() >= self.n_landmarks):
            raise ModelError(
                f"{what}: landmark slot out of range (map has {self.n_landmarks}): "
                f"{out.tolist()}"
            )
        if np.unique(out).size != out.size:
            raise ModelError(f"{what}: a landmark slot appears twice: {out.tolist()}")
        return out

    def remove_landmarks(self, slots: Sequence[int] | np.ndarray) -> np.ndarray:
        """Remove the landmarks ``slots`` (marginalise them out: drop their rows and columns).

        The remaining landmarks keep their order and move down; returns the map from old to
        new slots, ``(n_landmarks_before,)`` with -1 for a removed slot. Every registered
        per-landmark record (:meth:`register_landmark_record`) loses the same rows."""
        drop = self._check_slots(slots, "remove_landmarks")
        n_before = self.n_landmarks
        keep = np.ones(n_before, dtype=bool)
        keep[drop] = False
        mapping = np.full(n_before, -1, dtype=np.intp)
        mapping[keep] = np.arange(int(keep.sum()), dtype=np.intp)
        if drop.size == 0:
            return mapping
        kept_rows = pair_indices(self.landmark_rows(np.flatnonzero(keep)))
        rows = np.concatenate((np.arange(POSE_DIM, dtype=np.intp), kept_rows))
        for name in self.landmark_records:
            record = getattr(self, name)
            if len(record) != n_before:
                raise ModelError(
                    f"landmark record {name!r} has {len(record)} rows for {n_before} landmarks"
                )
        self.revision += 1
        self.x = self.x[rows]
        self.P = self.P[np.ix_(rows, rows)]
        for name in self.landmark_records:
            setattr(self, name, getattr(self, name)[keep])
        return mapping

    def landmark_difference(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """``d = l_a - l_b`` (2,) and its covariance ``P_aa + P_bb - P_ab - P_ba`` (2, 2):
        the two landmarks are jointly compatible as one point when ``d' C^-1 d`` is below a
        chi-square gate with 2 degrees of freedom."""
        i, j = self._slot(int(a)), self._slot(int(b))
        if i == j:
            raise ModelError(f"landmark_difference of slot {a} with itself")
        d = self.x[i : i + 2] - self.x[j : j + 2]
        p = self.P
        c = p[i : i + 2, i : i + 2] + p[j : j + 2, j : j + 2] - p[i : i + 2, j : j + 2]
        c = c - p[j : j + 2, i : i + 2]
        return d, 0.5 * (c + c.T)

    def merge_landmarks(self, keep: int, drop: int) -> np.ndarray:
        """Merge landmark ``drop`` into ``keep`` as one point: condition the state on
        ``l_keep - l_drop = 0`` (an exact constraint, the update with the pseudo-observation
        0 of ``l_keep - l_drop`` without noise, all cross-covariances), then remove ``drop``.
        Returns the slot map of :meth:`remove_landmarks`. :class:`CovarianceError` if the
        difference's covariance is not positive definite (the two cannot be told apart)."""
        i, j = self._slot(int(keep)), self._slot(int(drop))
        d, c = self.landmark_difference(keep, drop)
        pht = self.P[:, i : i + 2] - self.P[:, j : j + 2]  # P H' with H = [I, -I]
        _, w1, y = whitened_gain(
            c, pht, -d, f"merge of landmarks {keep} and {drop}: their difference has no "
            "positive definite covariance")
        self.revision += 1
        self.x = self.x + w1 @ y
        self.x[2] = wrap_angle(float(self.x[2]))
        p = self.P - w1 @ w1.T
        self.P = 0.5 * (p + p.T)
        return self.remove_landmarks([drop])

    # ---- checks ------------------------------------------------------------------------
    def check_covariance(self) -> None:
        """Raise :class:`CovarianceError` unless P is finite, symmetric and positive
        semi-definite (smallest eigenvalue at least ``-1e-12 max(1, max |P|)``).

        Semi-definite is sound here: every update adds a positive definite measurement noise to
        ``S = H P H' + R`` and every new landmark its own ``G_z R G_z'``, so an exactly known
        (anchored) first pose, ``pose_cov = 0``, is accepted."""
        p = self.P
        n = self.x.shape[0]
        if p.shape != (n, n):
            raise CovarianceError(f"covariance is {p.shape} for a state of {n}")
        if not np.isfinite(p).all():
            raise CovarianceError("covariance has non-finite entries")
        scale = max(1.0, float(np.max(np.abs(p))))
        asym = float(np.max(np.abs(p - p.T)))
        if asym > _SYMMETRY_RTOL * scale:
            raise CovarianceError(f"covariance is not symmetric (max |P - P'| = {asym:.3g})")
        w = _smallest_eigenvalue_if_not_pd(p)
        if w is not None and w < -_PSD_RTOL * scale:
            raise CovarianceError(
                f"covariance is not positive semi-definite (smallest eigenvalue {w:.3g})"
            )

    def pose_nees(self, true_pose: np.ndarray) -> float:
        """e' P_pose^-1 e with e = true - estimate, heading error wrapped."""
        e = np.asarray(true_pose, dtype=float) - self.x[:3]
        e[2] = wrap_angle(float(e[2]))
        return float(e @ np.linalg.solve(self.P[:3, :3], e))


class TrialUpdate:
    """The update with one joint innovation as it would be, without changing the filter.

    Built by :meth:`EkfSlam.trial_update`: ``S = L L'`` (Cholesky), ``L^-1`` and the whitened
    innovation ``y = L^-1 nu`` are formed once; any rows of the would-be state and covariance
    are then ``x+ = x + W y`` and ``P+ = P - W W'`` with ``W = P H' L^-T`` restricted to those
    rows (:meth:`gain_rows`), so that an associator can look at the pose and a few landmarks
    after a hypothetical update for O(rows k) instead of O(N^2 k). ``L`` is small (2k x 2k):
    its explicit inverse keeps the products plain matrix products (faster here than
    triangular solves; :meth:`EkfSlam.update` itself uses triangular solves on all N rows, so
    the two agree to rounding, not bit for bit).

    It reads the filter's arrays when asked, so it is valid until the filter next changes;
    after that every accessor raises :class:`StaleTrialError`.
    """

    def __init__(self, ekf: EkfSlam, innovation: JointInnovation) -> None:
        self._ekf = ekf
        self._x = ekf.x
        self._p = ekf.P
        self._revision = ekf.revision
        self.innovation = innovation
        k = innovation.size
        try:
            chol = np.linalg.cholesky(innovation.S)
        except np.linalg.LinAlgError as exc:
            raise CovarianceError(
                f"innovation covariance S ({2 * k}x{2 * k}) is not positive definite"
            ) from exc
        #: L^-1 of ``S = L L'``
        self.l_inv = np.linalg.inv(chol)
        #: the whitened innovation ``L^-1 nu``
        self.y = self.l_inv @ innovation.nu
        self._pose_rows: np.ndarray | None = None
        self._pose: np.ndarray | None = None
        self._pose_cov: np.ndarray | None = None

    def _check(self) -> None:
        ekf = self._ekf
        if ekf.revision != self._revision or ekf.x is not self._x or ekf.P is not self._p:
            raise StaleTrialError("the filter changed after this trial update was made")

    @property
    def nis(self) -> float:
        """``nu' S^-1 nu``."""
        return float(self.y @ self.y)

    def gain_rows(self, rows: np.ndarray) -> np.ndarray:
        """Rows ``rows`` of ``W = P H' L^-T`` (r, 2k)."""
        self._check()
        inn = self.innovation
        return submatrix(self._p, rows, inn.idx) @ inn.H.T @ self.l_inv.T

    def _pose_gain(self) -> np.ndarray:
        if self._pose_rows is None:
            self._pose_rows = self.gain_rows(np.arange(3))
        else:
            self._check()
        return self._pose_rows

    @property
    def pose(self) -> np.ndarray:
        """The would-be pose (3,), heading wrapped."""
        w_r = self._pose_gain()
        if self._pose is None:
            pose = self._x[:3] + w_r @ self.y
            pose[2] = wrap_angle(float(pose[2]))
            self._pose = pose
        return self._pose.copy()

    @property
    def pose_cov(self) -> np.ndarray:
        """The would-be pose covariance (3, 3)."""
        w_r = self._pose_gain()
        if self._pose_cov is None:
            self._pose_cov = self._p[:3, :3] - w_r @ w_r.T
        return self._pose_cov.copy()

    def landmark_posterior(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The would-be landmarks ``slots`` (c,): means (c, 2), their cross-covariances with
        the pose (c, 3, 2) and their own covariances (c, 2, 2)."""
        slots = np.asarray(slots, dtype=np.intp)
        first = self._ekf.landmark_rows(slots)
        rows = pair_indices(first)
        c = slots.size
        w_r = self._pose_gain()
        w_l = self.gain_rows(rows).reshape(c, 2, -1)
        means = self._x[rows].reshape(c, 2) + w_l @ self.y
        p_rl = self._p[:3, rows].reshape(3, c, 2).transpose(1, 0, 2)
        p_rl = p_rl - np.einsum("ak,jbk->jab", w_r, w_l)
        p_ll = blocks2(self._p, first) - np.einsum("jak,jbk->jab", w_l, w_l)
        return means, p_rl, p_ll

    def state(self) -> np.ndarray:
        """The whole would-be state (n,), heading wrapped. O(N k)."""
        w = self.gain_rows(np.arange(self._x.shape[0]))
        x = self._x + w @ self.y
        x[2] = wrap_angle(float(x[2]))
        return x

    def covariance(self) -> np.ndarray:
        """The whole would-be covariance (n, n). O(N^2 k)."""
        w = self.gain_rows(np.arange(self._x.shape[0]))
        return self._p - w @ w.T
