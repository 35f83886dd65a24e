"""Observation models of 2-D point landmarks seen from the robot pose (x_m, y_m, heading_rad).

Each model gives the predicted measurement with its Jacobians ``H_pose`` (2, 3) and
``H_landmark`` (2, 2), the inverse (landmark from pose and measurement, for augmentation)
with ``G_pose`` (2, 3) and ``G_z`` (2, 2), the residual (bearing wrapped), and the
measurement as a Cartesian point in the robot frame. ``predict_batch`` is the vectorised
form over n landmarks, used by the shared prediction of the associators.

Both models are functions of the landmark in the robot frame, ``z = m(R(th)' (l - p))``, and
both inverses are ``l = p + R(th) f(z)``. So ``H_pose [J p; 1] + H_landmark J l = 0`` and
``H_pose [I; 0] + H_landmark = 0`` at any point (the global rotation and translation are not
observed), and ``G_pose = [I, J (l - p)]``. The First-Estimates-Jacobian filter evaluates
``H`` at the propagated pose and each landmark's first estimate (``predict_batch`` there) and
``G_pose`` at the propagated pose and the new landmark's estimate
(:meth:`fej_inverse_pose_jacobian`), docs/slam.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from slam.errors import ModelError
from slam.geometry import wrap_angle

#: a landmark closer than this to the sensor has no defined bearing
_MIN_RANGE_M = 1e-9


class ObservationModel(Protocol):
    def predict(
        self, pose: np.ndarray, landmark_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def predict_batch(
        self, pose: np.ndarray, landmarks_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def inverse(
        self, pose: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def residual(self, z: np.ndarray, zhat: np.ndarray) -> np.ndarray: ...

    def to_robot_xy(self, z: np.ndarray) -> np.ndarray: ...


class FejObservationModel(ObservationModel, Protocol):
    """An observation model the First-Estimates-Jacobian filter can use."""

    def fej_inverse_pose_jacobian(
        self, pose: np.ndarray, landmark_xy: np.ndarray
    ) -> np.ndarray: ...

    def predict_batch_fej(
        self,
        pose: np.ndarray,
        landmarks_xy: np.ndarray,
        lin_pose: np.ndarray,
        lin_landmarks_xy: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class SensorFov:
    """The sensor's field of view: a disc of ``max_range_m``, optionally only its front half
    (Bailey's ``get_visible_landmarks``: robot-frame x > 0)."""

    max_range_m: float = 30.0
    front_half_plane: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_range_m) and self.max_range_m > 0.0):
            raise ModelError(f"max_range_m must be > 0, got {self.max_range_m}")

    def contains(self, points_robot: np.ndarray, margin_m: np.ndarray | float = 0.0) -> np.ndarray:
        """Boolean mask (n,) of robot-frame points inside the view widened by ``margin_m``
        (a scalar or one margin per point)."""
        pts = np.asarray(points_robot, dtype=float).reshape(-1, 2)
        r = np.hypot(pts[:, 0], pts[:, 1])
        mask = r < self.max_range_m + margin_m
        if self.front_half_plane:
            mask &= pts[:, 0] > -np.asarray(margin_m)
        return mask


def _pose(pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    # plain floats: numpy's reduction costs more than the check of three values
    if pose.shape != (3,) or not all(map(math.isfinite, pose.tolist())):
        raise ModelError(f"pose must be a finite (3,) array, got shape {pose.shape}")
    return pose


def _offsets(
    pose: np.ndarray, landmarks_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The checked pose (3,) and the world-frame offsets ``dx``, ``dy`` (n,) of the landmarks
    (n, 2) from it."""
    pose = _pose(pose)
    pts = np.asarray(landmarks_xy, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ModelError(f"landmarks must have shape (n, 2), got {pts.shape}")
    return pose, pts[:, 0] - pose[0], pts[:, 1] - pose[1]


class _PointLandmarkModel:
    """``predict`` of one landmark through the model's vectorised ``predict_batch``."""

    def predict(
        self, pose: np.ndarray, landmark_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z, hp, hl = self.predict_batch(pose, np.asarray(landmark_xy, dtype=float).reshape(1, 2))
        return z[0], hp[0], hl[0]

    def predict_batch(
        self, pose: np.ndarray, landmarks_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def predict_batch_fej(
        self,
        pose: np.ndarray,
        landmarks_xy: np.ndarray,
        lin_pose: np.ndarray,
        lin_landmarks_xy: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``zhat`` of ``landmarks_xy`` (n, 2) seen from ``pose`` and the Jacobians at
        ``lin_pose`` and ``lin_landmarks_xy`` (n, 2): what ``predict_batch`` gives at each
        point, in one call (the FEJ filter's measurement prediction)."""
        z, _, _ = self.predict_batch(pose, landmarks_xy)
        _, h_pose, h_lm = self.predict_batch(lin_pose, lin_landmarks_xy)
        if h_pose.shape[0] != z.shape[0]:
            raise ModelError(f"{h_pose.shape[0]} linearisation points for {z.shape[0]} landmarks")
        return z, h_pose, h_lm

    def fej_inverse_pose_jacobian(self, pose: np.ndarray, landmark_xy: np.ndarray) -> np.ndarray:
        """``G_pose`` (2, 3) of the inverse ``l = p + R(th) f(z)`` expressed through the pose
        and the landmark it gives: ``[[1, 0, -(ly - y)], [0, 1, lx - x]] = [I, J (l - p)]``.
        At the pose of :meth:`inverse` it is that method's ``G_pose``; the FEJ filter passes
        the propagated pose, so that the new landmark's row of the rotation direction is
        ``J l``."""
        dx = float(landmark_xy[0]) - float(pose[0])
        dy = float(landmark_xy[1]) - float(pose[1])
        return np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx]])


class RangeBearingModel(_PointLandmarkModel):
    """z = [range_m, bearing_rad]: ``range = |l - p|``, ``bearing = atan2(dy, dx) - heading``."""

    def predict_batch(
        self, pose: np.ndarray, landmarks_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose, dx, dy = _offsets(pose, landmarks_xy)
        q, r = self._ranges(dx, dy)
        z = self._measure(pose, dx, dy, r)
        h_pose, h_lm = self._jacobians(dx, dy, q, r)
        return z, h_pose, h_lm

    def predict_batch_fej(
        self,
        pose: np.ndarray,
        landmarks_xy: np.ndarray,
        lin_pose: np.ndarray,
        lin_landmarks_xy: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose, dx, dy = _offsets(pose, landmarks_xy)
        z = self._measure(pose, dx, dy, self._ranges(dx, dy)[1])
        _, lx, ly = _offsets(lin_pose, lin_landmarks_xy)
        if lx.shape != dx.shape:
            raise ModelError(f"{lx.size} linearisation points for {dx.size} landmarks")
        h_pose, h_lm = self._jacobians(lx, ly, *self._ranges(lx, ly))
        return z, h_pose, h_lm

    @staticmethod
    def _ranges(dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = dx * dx + dy * dy
        r = np.sqrt(q)
        if (r < _MIN_RANGE_M).any():
            raise ModelError("a landmark coincides with the sensor: bearing undefined")
        return q, r

    @staticmethod
    def _measure(pose: np.ndarray, dx: np.ndarray, dy: np.ndarray, r: np.ndarray) -> np.ndarray:
        z = np.empty((dx.shape[0], 2))
        z[:, 0] = r
        z[:, 1] = wrap_angle(np.arctan2(dy, dx) - pose[2])
        return z

    @staticmethod
    def _jacobians(
        dx: np.ndarray, dy: np.ndarray, q: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        n = dx.shape[0]
        h_lm = np.empty((n, 2, 2))
        h_lm[:, 0, 0] = dx / r
        h_lm[:, 0, 1] = dy / r
        h_lm[:, 1, 0] = -dy / q
        h_lm[:, 1, 1] = dx / q
        h_pose = np.zeros((n, 2, 3))
        h_pose[:, :, :2] = -h_lm
        h_pose[:, 1, 2] = -1.0
        return h_pose, h_lm

    def inverse(self, pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose = _pose(pose)
        r, b = (float(v) for v in np.asarray(z, dtype=float).reshape(2))
        a = pose[2] + b
        c, s = math.cos(a), math.sin(a)
        lm = np.array([pose[0] + r * c, pose[1] + r * s])
        g_pose = np.array([[1.0, 0.0, -r * s], [0.0, 1.0, r * c]])
        g_z = np.array([[c, -r * s], [s, r * c]])
        return lm, g_pose, g_z

    def residual(self, z: np.ndarray, zhat: np.ndarray) -> np.ndarray:
        """z - zhat with the bearing wrapped; broadcasts over leading axes (..., 2)."""
        d = np.asarray(z, dtype=float) - np.asarray(zhat, dtype=float)
        d[..., 1] = wrap_angle(d[..., 1])
        return d

    def to_robot_xy(self, z: np.ndarray) -> np.ndarray:
        zz = np.asarray(z, dtype=float).reshape(-1, 2)
        return np.column_stack((zz[:, 0] * np.cos(zz[:, 1]), zz[:, 0] * np.sin(zz[:, 1])))


class CartesianPointModel(_PointLandmarkModel):
    """z = [x_m, y_m] of the landmark in the robot frame: ``z = R(heading)' (l - p)``."""

    def predict_batch(
        self, pose: np.ndarray, landmarks_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose, dx, dy = _offsets(pose, landmarks_xy)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        n = dx.shape[0]
        z = np.column_stack((c * dx + s * dy, -s * dx + c * dy))
        rt = np.array([[c, s], [-s, c]])
        h_lm = np.broadcast_to(rt, (n, 2, 2)).copy()
        h_pose = np.empty((n, 2, 3))
        h_pose[:, :, :2] = -rt
        # d R(th)'/d th (l - p) = [[-s, c], [-c, -s]] (dx, dy)
        h_pose[:, 0, 2] = -s * dx + c * dy
        h_pose[:, 1, 2] = -c * dx - s * dy
        return z, h_pose, h_lm

    def inverse(self, pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose = _pose(pose)
        zx, zy = (float(v) for v in np.asarray(z, dtype=float).reshape(2))
        c, s = math.cos(pose[2]), math.sin(pose[2])
        lm = np.array([pose[0] + c * zx - s * zy, pose[1] + s * zx + c * zy])
        g_pose = np.array([[1.0, 0.0, -s * zx - c * zy], [0.0, 1.0, c * zx - s * zy]])
        g_z = np.array([[c, -s], [s, c]])
        return lm, g_pose, g_z

    def residual(self, z: np.ndarray, zhat: np.ndarray) -> np.ndarray:
        return np.asarray(z, dtype=float) - np.asarray(zhat, dtype=float)

    def to_robot_xy(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z, dtype=float).reshape(-1, 2).copy()
