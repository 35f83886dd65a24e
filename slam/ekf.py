"""EKF-SLAM with 2-D point landmarks: state ``[x, y, heading, l1x, l1y, ...]``, full covariance.

The state grows as landmarks are added, so it is kept in plain arrays rather than in a
fixed-size filter object. Prediction touches only the pose rows and columns (O(N) per control
step); the batch update costs O(N^2 k) for k observations: the rows of ``P H'`` are formed from
the 3 + 2k columns of P that H touches, never from a dense H.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import scipy.linalg

from slam.errors import CovarianceError, ModelError
from slam.geometry import wrap_angle
from slam.models.motion import MotionModel
from slam.models.observation import ObservationModel

UpdateForm = Literal["cholesky", "joseph"]

#: relative tolerance of the symmetry check of the covariance
_SYMMETRY_RTOL = 1e-9


def noise_stack(noise_covs: np.ndarray, k: int) -> np.ndarray:
    """Per-observation noise covariances (k, 2, 2) from a shared (2, 2) or a (k, 2, 2)."""
    r = np.asarray(noise_covs, dtype=float)
    if r.shape == (2, 2):
        return np.broadcast_to(r, (k, 2, 2))
    if r.shape != (k, 2, 2):
        raise ModelError(f"noise covariances must be (2, 2) or ({k}, 2, 2), got {r.shape}")
    return r


def block_diag2(blocks: np.ndarray) -> np.ndarray:
    """The block-diagonal (2k, 2k) matrix of k (2, 2) blocks."""
    k = blocks.shape[0]
    out = np.zeros((2 * k, 2 * k))
    for i in range(k):
        out[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = blocks[i]
    return out


def stacked_jacobian(h_pose: np.ndarray, h_lm: np.ndarray) -> np.ndarray:
    """The joint Jacobian (2k, 3 + 2k) of k observations over the columns
    ``state_indices(slots)`` (pose, then the k landmarks in order)."""
    k = h_pose.shape[0]
    hc = np.zeros((2 * k, 3 + 2 * k))
    for i in range(k):
        hc[2 * i : 2 * i + 2, :3] = h_pose[i]
        hc[2 * i : 2 * i + 2, 3 + 2 * i : 5 + 2 * i] = h_lm[i]
    return hc


class EkfSlam:
    """EKF-SLAM filter.

    ``update_form``: ``"cholesky"`` (default; ``P -= W1 W1'`` with ``W1 = P H' L^-T``,
    ``S = L L'``: one symmetric rank-2k downdate, as in Bailey's ``KF_cholesky_update``) or
    ``"joseph"`` (``(I - K H) P (I - K H)' + K R K'``, evaluated on the touched columns only).
    """

    def __init__(
        self,
        pose: np.ndarray,
        pose_cov: np.ndarray,
        motion: MotionModel,
        observation: ObservationModel,
        *,
        update_form: UpdateForm = "cholesky",
    ) -> None:
        pose = np.asarray(pose, dtype=float)
        pose_cov = np.asarray(pose_cov, dtype=float)
        if pose.shape != (3,) or pose_cov.shape != (3, 3):
            raise ModelError(
                f"pose (3,) and pose_cov (3, 3) expected, got {pose.shape}, {pose_cov.shape}"
            )
        if update_form not in ("cholesky", "joseph"):
            raise ModelError(f"update_form must be 'cholesky' or 'joseph', got {update_form!r}")
        self.x = pose.copy()
        self.x[2] = wrap_angle(float(self.x[2]))
        self.P = pose_cov.copy()
        self.motion = motion
        self.observation = observation
        self.update_form: UpdateForm = update_form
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

    def _slot(self, slot: int) -> int:
        if not 0 <= slot < self.n_landmarks:
            raise ModelError(f"landmark slot {slot} out of range (map has {self.n_landmarks})")
        return 3 + 2 * slot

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
        return other

    # ---- prediction --------------------------------------------------------------------
    def predict(self, control: np.ndarray, control_cov: np.ndarray, dt_s: float) -> None:
        """Move the pose by one control with covariance ``control_cov`` (k, k). O(N)."""
        control = np.asarray(control, dtype=float)
        q = np.asarray(control_cov, dtype=float)
        k = control.shape[0] if control.ndim == 1 else -1
        if q.shape != (k, k):
            raise ModelError(f"control_cov must be ({k}, {k}), got {q.shape}")
        new_pose, f_pose, f_control = self.motion.predict(self.x[:3], control, dt_s)
        self.x[:3] = new_pose
        p_rr = f_pose @ self.P[:3, :3] @ f_pose.T + f_control @ q @ f_control.T
        self.P[:3, :3] = 0.5 * (p_rr + p_rr.T)
        if self.n_landmarks:
            p_rm = f_pose @ self.P[:3, 3:]
            self.P[:3, 3:] = p_rm
            self.P[3:, :3] = p_rm.T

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
        zhat, h_pose, h_lm = self.observation.predict_batch(
            self.x[:3], self.x[idx[3:]].reshape(-1, 2)
        )
        nu = self.observation.residual(z, zhat).reshape(-1)
        hc = stacked_jacobian(h_pose, h_lm)
        pht = self.P[:, idx] @ hc.T  # (n, 2k) = P H'
        r_block = block_diag2(r)
        s = hc @ pht[idx, :] + r_block
        s = 0.5 * (s + s.T)
        try:
            chol = scipy.linalg.cholesky(s, lower=True)
        except np.linalg.LinAlgError as exc:
            raise CovarianceError(
                f"innovation covariance S ({2 * k}x{2 * k}) is not positive definite"
            ) from exc
        # W1 = P H' L^-T, K = W1 L^-1
        w1 = scipy.linalg.solve_triangular(chol, pht.T, lower=True).T
        self.x += w1 @ scipy.linalg.solve_triangular(chol, nu, lower=True)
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
        """Cheap check after an update: positive diagonal and a PD block of the touched
        state (the full check is :meth:`check_covariance`)."""
        if not np.all(np.diag(self.P) > 0.0):
            bad = int(np.argmin(np.diag(self.P)))
            raise CovarianceError(f"covariance diagonal element {bad} is {self.P[bad, bad]:.3g}")
        try:
            np.linalg.cholesky(self.P[np.ix_(idx, idx)])
        except np.linalg.LinAlgError as exc:
            raise CovarianceError(
                "covariance of the updated states is not positive definite"
            ) from exc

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
        pose = self.x[:3].copy()
        new_x = np.empty(2 * k)
        g_pose = np.empty((2 * k, 3))
        own = np.empty((k, 2, 2))
        for i in range(k):
            lm, gp, gz = self.observation.inverse(pose, z[i])
            new_x[2 * i : 2 * i + 2] = lm
            g_pose[2 * i : 2 * i + 2] = gp
            own[i] = gz @ r[i] @ gz.T
        p_new_old = g_pose @ self.P[:3, :]  # (2k, n)
        p_new_new = g_pose @ self.P[:3, :3] @ g_pose.T + block_diag2(own)
        p = np.empty((n + 2 * k, n + 2 * k))
        p[:n, :n] = self.P
        p[n:, :n] = p_new_old
        p[:n, n:] = p_new_old.T
        p[n:, n:] = 0.5 * (p_new_new + p_new_new.T)
        first = self.n_landmarks
        self.x = np.concatenate((self.x, new_x))
        self.P = p
        return list(range(first, first + k))

    # ---- checks ------------------------------------------------------------------------
    def check_covariance(self) -> None:
        """Raise :class:`CovarianceError` unless P is finite, symmetric and positive definite."""
        p = self.P
        n = self.x.shape[0]
        if p.shape != (n, n):
            raise CovarianceError(f"covariance is {p.shape} for a state of {n}")
        if not np.all(np.isfinite(p)):
            raise CovarianceError("covariance has non-finite entries")
        scale = max(1.0, float(np.max(np.abs(p))))
        asym = float(np.max(np.abs(p - p.T)))
        if asym > _SYMMETRY_RTOL * scale:
            raise CovarianceError(f"covariance is not symmetric (max |P - P'| = {asym:.3g})")
        try:
            np.linalg.cholesky(p)
        except np.linalg.LinAlgError as exc:
            w = float(np.linalg.eigvalsh(0.5 * (p + p.T))[0])
            raise CovarianceError(
                f"covariance is not positive definite (smallest eigenvalue {w:.3g})"
            ) from exc

    def pose_nees(self, true_pose: np.ndarray) -> float:
        """e' P_pose^-1 e with e = true - estimate, heading error wrapped."""
        e = np.asarray(true_pose, dtype=float) - self.x[:3]
        e[2] = wrap_angle(float(e[2]))
        return float(e @ np.linalg.solve(self.P[:3, :3], e))
