"""The sensor on the robot: its pose in the robot frame (the mount) and its field of view.

- :class:`MountedObservation` turns any observation model of the library, defined for a sensor
  at the robot's origin looking along its heading, into the same model for a sensor mounted at
  ``mount_pose = (x_m, y_m, yaw_rad)`` in the robot frame (a camera ahead of the axle, on a pan
  head): the sensor pose is ``s = pose (+) mount`` and every Jacobian is chained through
  ``ds/dpose``. Measurements stay in the sensor's own space (range and bearing from the
  sensor); :meth:`MountedObservation.to_robot_xy` gives robot-frame points.
- :class:`FieldOfView` is what the associators ask of a field of view (``contains(points,
  margin_m)`` on sensor-frame points); :class:`~slam.models.observation.SensorFov` (Bailey's
  disc or front half-disc) and :class:`SectorFov` (a camera's sector) satisfy it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, cast

import numpy as np

from slam.errors import ModelError
from slam.models.observation import FejObservationModel, ObservationModel


class FieldOfView(Protocol):
    """Boolean mask (n,) of sensor-frame points (n, 2) inside the view widened by
    ``margin_m`` (a scalar or one per point; negative shrinks it)."""

    def contains(
        self, points_robot: np.ndarray, margin_m: np.ndarray | float = 0.0
    ) -> np.ndarray: ...


@dataclass(frozen=True)
class SectorFov:
    """A sector of radius ``max_range_m`` and half-angle ``half_angle_rad`` about the sensor's
    x axis (``half_angle_rad >= pi``: the whole disc). A margin m widens the range by m and the
    half-angle by ``atan2(m, r)`` at distance r (the angle m subtends there)."""

    max_range_m: float
    half_angle_rad: float = math.pi

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_range_m) and self.max_range_m > 0.0):
            raise ModelError(f"SectorFov.max_range_m must be > 0, got {self.max_range_m}")
        if not (math.isfinite(self.half_angle_rad) and self.half_angle_rad > 0.0):
            raise ModelError(f"SectorFov.half_angle_rad must be > 0, got {self.half_angle_rad}")

    def contains(self, points_robot: np.ndarray, margin_m: np.ndarray | float = 0.0) -> np.ndarray:
        pts = np.asarray(points_robot, dtype=float).reshape(-1, 2)
        r = np.hypot(pts[:, 0], pts[:, 1])
        margin = np.broadcast_to(np.asarray(margin_m, dtype=float), r.shape)
        mask = r < self.max_range_m + margin
        if self.half_angle_rad < math.pi:
            bearing = np.abs(np.arctan2(pts[:, 1], pts[:, 0]))
            mask &= (bearing <= self.half_angle_rad + np.arctan2(margin, r)) | (r < margin)
        return mask


def compose(pose: np.ndarray, mount: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``s = pose (+) mount`` (3,) and ``ds/dpose`` (3, 3)."""
    x, y, th = (float(v) for v in pose)
    mx, my, mth = (float(v) for v in mount)
    c, s = math.cos(th), math.sin(th)
    sensor = np.array([x + c * mx - s * my, y + s * mx + c * my, th + mth])
    jac = np.array([[1.0, 0.0, -s * mx - c * my], [0.0, 1.0, c * mx - s * my], [0.0, 0.0, 1.0]])
    return sensor, jac


def check_mount(mount_pose: np.ndarray | tuple[float, float, float], where: str) -> np.ndarray:
    """The mount as a finite (3,) float array, else :class:`ModelError` naming ``where``."""
    m = np.asarray(mount_pose, dtype=float)
    if m.shape != (3,) or not np.isfinite(m).all():
        raise ModelError(
            f"{where} must be a finite (x_m, y_m, yaw_rad), got {np.asarray(mount_pose)!r}"
        )
    return m


class MountedObservation:
    """``model`` for a sensor at ``mount_pose`` (x_m, y_m, yaw_rad) in the robot frame."""

    def __init__(self, model: ObservationModel, mount_pose: np.ndarray) -> None:
        self.model = model
        self.mount_pose = check_mount(mount_pose, "mount_pose")

    def predict(
        self, pose: np.ndarray, landmark_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z, hp, hl = self.predict_batch(pose, np.asarray(landmark_xy, dtype=float).reshape(1, 2))
        return z[0], hp[0], hl[0]

    def predict_batch(
        self, pose: np.ndarray, landmarks_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sensor, jac = compose(np.asarray(pose, dtype=float), self.mount_pose)
        z, h_sensor, h_lm = self.model.predict_batch(sensor, landmarks_xy)
        return z, h_sensor @ jac, h_lm

    def inverse(self, pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sensor, jac = compose(np.asarray(pose, dtype=float), self.mount_pose)
        lm, g_sensor, g_z = self.model.inverse(sensor, z)
        return lm, g_sensor @ jac, g_z

    def residual(self, z: np.ndarray, zhat: np.ndarray) -> np.ndarray:
        return self.model.residual(z, zhat)

    # ---- FEJ (slam.models.FejObservationModel), when the mounted model has it ------------
    def _fej(self) -> FejObservationModel:
        if not all(hasattr(self.model, m)
                   for m in ("predict_batch_fej", "fej_inverse_pose_jacobian")):
            raise ModelError(f"{type(self.model).__name__} has no FEJ Jacobians: a filter with "
                             "jacobians='fej' cannot use it (use 'standard')")
        return cast(FejObservationModel, self.model)

    def predict_batch_fej(
        self,
        pose: np.ndarray,
        landmarks_xy: np.ndarray,
        lin_pose: np.ndarray,
        lin_landmarks_xy: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``zhat`` from the sensor at ``pose (+) mount`` and the Jacobians at the sensor pose
        of ``lin_pose`` chained through ``ds/dpose`` at ``lin_pose``. The rotation direction
        ``[J p; 1]`` at ``lin_pose`` maps to ``[J s; 1]`` at its sensor pose, so the mounted
        model keeps the base model's null space."""
        fej = self._fej()
        sensor, _ = compose(np.asarray(pose, dtype=float), self.mount_pose)
        lin_sensor, jac = compose(np.asarray(lin_pose, dtype=float), self.mount_pose)
        z, h_sensor, h_lm = fej.predict_batch_fej(sensor, landmarks_xy, lin_sensor,
                                                  lin_landmarks_xy)
        return z, h_sensor @ jac, h_lm

    def fej_inverse_pose_jacobian(self, pose: np.ndarray, landmark_xy: np.ndarray) -> np.ndarray:
        """The base model's FEJ ``G_pose`` at the sensor pose of ``pose``, chained through
        ``ds/dpose``: ``[I, J (l - p)]`` again (the mount's offset cancels)."""
        lin_sensor, jac = compose(np.asarray(pose, dtype=float), self.mount_pose)
        return self._fej().fej_inverse_pose_jacobian(lin_sensor, landmark_xy) @ jac

    def to_robot_xy(self, z: np.ndarray) -> np.ndarray:
        """The measurements as robot-frame points (n, 2): the mount applied to the sensor-frame
        points."""
        pts = self.model.to_robot_xy(z)
        mx, my, mth = self.mount_pose
        c, s = math.cos(mth), math.sin(mth)
        x, y = pts[:, 0], pts[:, 1]
        return np.column_stack((mx + c * x - s * y, my + s * x + c * y))

    def sensor_points(self, points_robot: np.ndarray) -> np.ndarray:
        """Robot-frame points (n, 2) in the sensor frame."""
        mx, my, mth = self.mount_pose
        c, s = math.cos(mth), math.sin(mth)
        d = np.asarray(points_robot, dtype=float).reshape(-1, 2) - (mx, my)
        return np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))


def sensor_points(observation: object, points_robot: np.ndarray) -> np.ndarray:
    """Robot-frame points in the frame of the sensor of ``observation`` (the points themselves
    unless it is a :class:`MountedObservation`): where a field of view is tested."""
    if isinstance(observation, MountedObservation):
        return observation.sensor_points(points_robot)
    return points_robot
