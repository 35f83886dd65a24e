"""Motion models: the robot pose (x_m, y_m, heading_rad) moved by one control.

Every model returns the new pose and both Jacobians, ``F_pose = d pose' / d pose`` (3, 3) and
``F_control = d pose' / d control`` (3, k), so that the filter propagates the covariance as
``F_pose P F_pose' + F_control Q F_control'``. The heading of the returned pose is wrapped.

Every model here moves the robot by an increment fixed in its own frame: ``p' = p + R(th) d(u)``,
``th' = th + w(u)``, with ``d`` and ``w`` independent of the pose. So the position rows of the
heading column of ``F_pose`` are ``J R(th) d = J (p' - p)`` with ``J = [[0, -1], [1, 0]]``, and
the First-Estimates-Jacobian filter (:mod:`slam.ekf`, docs/slam.md) replaces that column by
``J (p'_{k+1|k} - p_{k|k-1})``, the two propagated position estimates
(:meth:`fej_pose_jacobian`, the same for the three models).
"""

from __future__ import annotations

import math
from typing import ClassVar, Protocol

import numpy as np

from slam.errors import ModelError
from slam.geometry import wrap_angle

#: below this |omega * dt| the unicycle arc uses its Taylor series (straight-line limit)
_SMALL_TURN_RAD = 1e-4


class MotionModel(Protocol):
    """``predict(pose, control, dt_s) -> (new_pose (3,), F_pose (3, 3), F_control (3, k))``."""

    pose_dim: ClassVar[int]
    control_dim: ClassVar[int]

    def predict(
        self, pose: np.ndarray, control: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class FejMotionModel(MotionModel, Protocol):
    """A motion model the First-Estimates-Jacobian filter can use."""

    def fej_pose_jacobian(
        self, position_before: np.ndarray, position_after: np.ndarray
    ) -> np.ndarray: ...


def increment_fej_pose_jacobian(
    position_before: np.ndarray, position_after: np.ndarray
) -> np.ndarray:
    """``F_pose`` (3, 3) of a motion by an increment fixed in the robot frame, with its heading
    column evaluated from two position estimates: ``[[1, 0, -(y1 - y0)], [0, 1, x1 - x0],
    [0, 0, 1]]``, i.e. ``[I, J (p1 - p0); 0, 1]``. With ``p0 = p_{k|k}`` (the updated estimate)
    it equals the model's own Jacobian at the estimate (to rounding); the FEJ filter passes
    ``p0 = p_{k|k-1}``, the estimate that the previous propagation produced, so that the
    rotation direction ``[J p; 1]`` of the state maps onto itself exactly."""
    dx = float(position_after[0]) - float(position_before[0])
    dy = float(position_after[1]) - float(position_before[1])
    return np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])


class _RobotFrameIncrement:
    """The FEJ propagation Jacobian shared by the models of this module."""

    def fej_pose_jacobian(
        self, position_before: np.ndarray, position_after: np.ndarray
    ) -> np.ndarray:
        """:func:`increment_fej_pose_jacobian`."""
        return increment_fej_pose_jacobian(position_before, position_after)


def _check(pose: np.ndarray, control: np.ndarray, dt_s: float, k: int) -> tuple[np.ndarray, ...]:
    pose = np.asarray(pose, dtype=float)
    control = np.asarray(control, dtype=float)
    if pose.shape != (3,):
        raise ModelError(f"pose must have shape (3,), got {pose.shape}")
    if control.shape != (k,):
        raise ModelError(f"control must have shape ({k},), got {control.shape}")
    # plain floats: numpy's reductions cost more than the check on these few values
    if not all(map(math.isfinite, pose.tolist() + control.tolist())):
        raise ModelError("pose and control must be finite")
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise ModelError(f"dt_s must be finite and >= 0, got {dt_s}")
    return pose, control


class BicycleModel(_RobotFrameIncrement):
    """Bailey's vehicle model (``vehicle_model.m`` of his EKF-SLAM simulator).

    control = [speed_mps, steer_rad] (steering angle G of the front wheel):
    ``x += V dt cos(th + G)``, ``y += V dt sin(th + G)``, ``th += V dt sin(G) / wheelbase``.
    """

    pose_dim: ClassVar[int] = 3
    control_dim: ClassVar[int] = 2

    def __init__(self, wheelbase_m: float) -> None:
        if not (math.isfinite(wheelbase_m) and wheelbase_m > 0.0):
            raise ModelError(f"wheelbase_m must be > 0, got {wheelbase_m}")
        self.wheelbase_m = float(wheelbase_m)

    def predict(
        self, pose: np.ndarray, control: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose, control = _check(pose, control, dt_s, 2)
        x, y, th = pose
        v, g = control
        a = th + g
        ca, sa = math.cos(a), math.sin(a)
        vdt = v * dt_s
        wb = self.wheelbase_m
        new = np.array([x + vdt * ca, y + vdt * sa, wrap_angle(th + vdt * math.sin(g) / wb)])
        f_pose = np.array([[1.0, 0.0, -vdt * sa], [0.0, 1.0, vdt * ca], [0.0, 0.0, 1.0]])
        f_control = np.array(
            [
                [dt_s * ca, -vdt * sa],
                [dt_s * sa, vdt * ca],
                [dt_s * math.sin(g) / wb, vdt * math.cos(g) / wb],
            ]
        )
        return new, f_pose, f_control


def _arc_terms(a: float) -> tuple[float, float, float, float]:
    """f1 = sin(a)/a, f2 = (1 - cos a)/a and their derivatives, series near a = 0."""
    if abs(a) < _SMALL_TURN_RAD:
        a2 = a * a
        return 1.0 - a2 / 6.0, a / 2.0 - a * a2 / 24.0, -a / 3.0, 0.5 - a2 / 8.0
    s, c = math.sin(a), math.cos(a)
    f1 = s / a
    f2 = (1.0 - c) / a
    return f1, f2, (a * c - s) / (a * a), (a * s - (1.0 - c)) / (a * a)


class UnicycleModel(_RobotFrameIncrement):
    """Differential drive from wheel odometry: control = [v_mps, omega_radps].

    The exact arc of constant v and omega over dt: the robot moves ``v dt sin(a)/a`` forward
    and ``v dt (1 - cos a)/a`` to the left of its previous heading, a = omega dt, with the
    Taylor series near a = 0 (the straight-line limit).
    """

    pose_dim: ClassVar[int] = 3
    control_dim: ClassVar[int] = 2

    def predict(
        self, pose: np.ndarray, control: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose, control = _check(pose, control, dt_s, 2)
        x, y, th = pose
        v, w = control
        a = w * dt_s
        d = v * dt_s
        f1, f2, df1, df2 = _arc_terms(a)
        fwd, left = d * f1, d * f2
        c, s = math.cos(th), math.sin(th)
        new = np.array([x + fwd * c - left * s, y + fwd * s + left * c, wrap_angle(th + a)])
        f_pose = np.array(
            [[1.0, 0.0, -fwd * s - left * c], [0.0, 1.0, fwd * c - left * s], [0.0, 0.0, 1.0]]
        )
        # d(fwd, left)/dv = dt (f1, f2); d(fwd, left)/domega = d dt (f1', f2')
        dfwd_dv, dleft_dv = dt_s * f1, dt_s * f2
        dfwd_dw, dleft_dw = d * dt_s * df1, d * dt_s * df2
        f_control = np.array(
            [
                [dfwd_dv * c - dleft_dv * s, dfwd_dw * c - dleft_dw * s],
                [dfwd_dv * s + dleft_dv * c, dfwd_dw * s + dleft_dw * c],
                [0.0, dt_s],
            ]
        )
        return new, f_pose, f_control


class OdometryIncrementModel(_RobotFrameIncrement):
    """Pose increments from odometry: control = [dx_m, dy_m, dtheta_rad] in the previous
    robot frame (``dt_s`` is ignored: the increment already covers the interval)."""

    pose_dim: ClassVar[int] = 3
    control_dim: ClassVar[int] = 3
    #: ``EkfSlam.predict`` takes no ``dt_s`` for this model
    needs_dt_s: ClassVar[bool] = False

    def predict(
        self, pose: np.ndarray, control: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pose, control = _check(pose, control, dt_s, 3)
        x, y, th = pose.tolist()  # plain floats: the same IEEE sums as numpy's scalars
        dx, dy, dth = control.tolist()
        c, s = math.cos(th), math.sin(th)
        new = np.array([x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(th + dth)])
        f_pose = np.array(
            [[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]]
        )
        f_control = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return new, f_pose, f_control
