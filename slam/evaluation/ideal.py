"""The "ideal EKF" oracle (Huang and Dissanayake, IEEE T-RO 2007): every Jacobian evaluated at
the true state instead of the estimate, the means still propagated from the estimate.

It is a diagnostic, not a filter: it shows whether an inconsistency comes from linearising at
the estimate (then the ideal EKF is consistent) or from somewhere else (the association, or a
bug). The runner feeds the truth in before each step: the true pose and control of each
control step, the true pose of each scan and the true positions of the landmarks being updated
(those the slots were made from) and added.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from slam.errors import SlamError
from slam.models.motion import MotionModel
from slam.models.observation import ObservationModel


class TruthLinearisedMotion:
    """A motion model whose Jacobians come from the true pose and true control of the step."""

    pose_dim: ClassVar[int] = 3
    control_dim: ClassVar[int] = 2

    def __init__(self, model: MotionModel) -> None:
        self.model = model
        self.true_pose: np.ndarray | None = None
        self.true_control: np.ndarray | None = None

    @property
    def needs_dt_s(self) -> bool:
        return bool(getattr(self.model, "needs_dt_s", True))

    def predict(
        self, pose: np.ndarray, control: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.true_pose is None or self.true_control is None:
            raise SlamError("ideal EKF: the true pose and control of this step were not set")
        new_pose, _, _ = self.model.predict(pose, control, dt_s)
        _, f_pose, f_control = self.model.predict(self.true_pose, self.true_control, dt_s)
        return new_pose, f_pose, f_control


class TruthLinearisedObservation:
    """An observation model whose update and augmentation Jacobians come from the truth.

    ``set_truth(true_pose, update_landmarks, new_landmarks)`` before applying one scan's
    result: the true positions of the landmarks of the pairs (in pair order) and of the new
    ones (in ``new`` order). Outside of that window it is the plain model (for associators).
    """

    def __init__(self, model: ObservationModel) -> None:
        self.model = model
        self._pose: np.ndarray | None = None
        self._update: np.ndarray | None = None
        self._new: list[np.ndarray] = []

    def set_truth(
        self, true_pose: np.ndarray, update_landmarks: np.ndarray, new_landmarks: np.ndarray
    ) -> None:
        self._pose = np.asarray(true_pose, float)
        self._update = np.asarray(update_landmarks, float).reshape(-1, 2)
        self._new = [np.asarray(p, float) for p in np.asarray(new_landmarks).reshape(-1, 2)]

    def clear(self) -> None:
        self._pose, self._update, self._new = None, None, []

    def predict(
        self, pose: np.ndarray, landmark_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.model.predict(pose, landmark_xy)

    def predict_batch(
        self, pose: np.ndarray, landmarks_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z, h_pose, h_lm = self.model.predict_batch(pose, landmarks_xy)
        if self._pose is not None and self._update is not None:
            if self._update.shape != np.shape(landmarks_xy):
                raise SlamError("ideal EKF: the truth does not match the updated landmarks")
            _, h_pose, h_lm = self.model.predict_batch(self._pose, self._update)
        return z, h_pose, h_lm

    def inverse(self, pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lm, g_pose, g_z = self.model.inverse(pose, z)
        if self._pose is not None:
            if not self._new:
                raise SlamError("ideal EKF: more new landmarks than true positions given")
            true_z, _, _ = self.model.predict(self._pose, self._new.pop(0))
            _, g_pose, g_z = self.model.inverse(self._pose, true_z)
        return lm, g_pose, g_z

    def residual(self, z: np.ndarray, zhat: np.ndarray) -> np.ndarray:
        return self.model.residual(z, zhat)

    def to_robot_xy(self, z: np.ndarray) -> np.ndarray:
        return self.model.to_robot_xy(z)
