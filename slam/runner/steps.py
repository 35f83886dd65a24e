"""The steps of a SLAM stream: the robot moved (:class:`MotionStep`), the sensor saw something
(:class:`ObservationSet`). Each is checked when made; a bad value is a :class:`StreamError`
naming the argument (:class:`~slam.errors.ModelError` / :class:`~slam.errors.CovarianceError`
for the measurements and their covariances, as :class:`~slam.association.base.Scan`).

Time is integer nanoseconds (``stamp_ns``); a stream is in non-decreasing time order, and at
equal stamps a motion step comes before the observation set taken after it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from slam._frozen import unchecked
from slam.association.base import check_measurements, check_noise_covariances, check_true_ids
from slam.errors import StreamError
from slam.linalg import semidefinite_problem
from slam.sensor import check_mount

#: relative tolerance of the symmetry and semi-definiteness checks of a control covariance
_COV_RTOL = 1e-9


def check_stamp(stamp_ns: Any, where: str) -> int:
    """An integer time in ns (numpy integers accepted; not a float, not a bool)."""
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int | np.integer):
        raise StreamError(f"{where} must be an integer time in ns, got {stamp_ns!r}")
    return int(stamp_ns)


def check_control_covariance(cov: Any, k: int, where: str) -> np.ndarray:
    """A (k, k) finite, symmetric, positive semi-definite covariance (zero noise is allowed)."""
    q = np.asarray(cov, dtype=float)
    if q.shape != (k, k):
        raise StreamError(f"{where} must have shape ({k}, {k}), got {q.shape}")
    problem = semidefinite_problem(q, _COV_RTOL)
    if problem == "not symmetric":
        raise StreamError(f"{where} is not symmetric: {q.tolist()}")
    if problem is not None:
        raise StreamError(f"{where} is {problem}")
    return q


@dataclass(frozen=True)
class MotionStep:
    """The robot moved over the interval that ends at ``stamp_ns``.

    ``control`` (k,): the motion model's control or odometry increment (``[speed_mps,
    steer_rad]`` for the bicycle, ``[v_mps, omega_radps]`` for the unicycle, ``[dx_m, dy_m,
    dtheta_rad]`` in the previous robot frame for odometry increments). ``control_cov`` (k, k):
    its covariance, symmetric positive semi-definite (None: the runner's default).
    ``dt_s``: the interval (None: the time since the previous motion step, for the models that
    integrate over time; the odometry increment needs none).
    """

    stamp_ns: int
    control: np.ndarray
    control_cov: np.ndarray | None = None
    dt_s: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp_ns", check_stamp(self.stamp_ns, "MotionStep.stamp_ns"))
        u = np.asarray(self.control, dtype=float)
        if u.ndim != 1 or u.size == 0:
            raise StreamError(f"MotionStep.control must have shape (k,), got {u.shape}")
        if not np.isfinite(u).all():
            raise StreamError(f"MotionStep.control is not finite: {u.tolist()}")
        object.__setattr__(self, "control", u)
        if self.control_cov is not None:
            q = check_control_covariance(self.control_cov, u.size, "MotionStep.control_cov")
            object.__setattr__(self, "control_cov", q)
        if self.dt_s is not None and not (math.isfinite(self.dt_s) and self.dt_s >= 0.0):
            raise StreamError(f"MotionStep.dt_s must be finite and >= 0, got {self.dt_s!r}")

    @classmethod
    def prechecked(cls, stamp_ns: int, control: np.ndarray, control_cov: np.ndarray
                   ) -> MotionStep:
        """A step made without the checks, for a caller that has just made the same ones
        (an int stamp, a finite float (k,) control, a finite symmetric positive semi-definite
        float (k, k) covariance): ``hil.stream.odometry_step`` at 100 Hz. Anything else must
        use the constructor."""
        return unchecked(cls, stamp_ns=stamp_ns, control=control, control_cov=control_cov,
                         dt_s=None)


@dataclass(frozen=True)
class ObservationSet:
    """What the sensor saw at ``stamp_ns``, from the pose the robot had then.

    ``z`` (m, 2): measurements in the observation model's space (a list is accepted; one
    observation is ``[[a, b]]``). ``noise_cov``: (2, 2) shared or (m, 2, 2) per observation,
    symmetric positive definite (None: the runner's default). ``sensor_pose`` (3,): the
    sensor's pose ``(x_m, y_m, yaw_rad)`` in the robot frame (None: the runner's default).
    ``true_ids``: ground-truth landmark ids, for scoring and ``known`` only (a negative id is
    an unlabelled observation, not scored). ``moving``: per observation, True for a moving
    object: kept out of association and the map unless the runner includes moving objects.
    ``true_pose`` (3,): the true robot pose at ``stamp_ns``, for scoring only.
    """

    stamp_ns: int
    z: np.ndarray
    noise_cov: np.ndarray | None = None
    sensor_pose: np.ndarray | None = None
    true_ids: tuple[int, ...] | None = None
    moving: tuple[bool, ...] | None = None
    true_pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "stamp_ns", check_stamp(self.stamp_ns, "ObservationSet.stamp_ns"))
        z = check_measurements(self.z, "ObservationSet.z")
        m = z.shape[0]
        set_(self, "z", z)
        if self.noise_cov is not None:
            r = check_noise_covariances(self.noise_cov, m, "ObservationSet.noise_cov")
            set_(self, "noise_cov", r)
        set_(self, "true_ids", check_true_ids(self.true_ids, m, "ObservationSet.true_ids"))
        if self.sensor_pose is not None:
            set_(self, "sensor_pose", check_mount(self.sensor_pose, "ObservationSet.sensor_pose"))
        if self.true_pose is not None:
            set_(self, "true_pose", check_mount(self.true_pose, "ObservationSet.true_pose"))
        if self.moving is not None:
            moving = tuple(bool(v) for v in self.moving)
            if len(moving) != m:
                raise StreamError(
                    f"ObservationSet.moving has {len(moving)} flags for {m} observations"
                )
            set_(self, "moving", moving)

    @classmethod
    def prechecked(cls, stamp_ns: int, z: np.ndarray, noise_cov: np.ndarray,
                   true_ids: tuple[int, ...] | None = None,
                   moving: tuple[bool, ...] | None = None) -> ObservationSet:
        """A set made without the checks, for a caller that has just made the same ones (an
        int stamp, a float (m, 2) ``z`` of finite values, a float (m, 2, 2) ``noise_cov`` of
        symmetric positive definite matrices, a tuple of m ints or None, a tuple of m bools
        or None; no sensor or true pose): ``hil.stream.observation_set`` for every frame.
        Anything else must use the constructor."""
        return unchecked(cls, stamp_ns=stamp_ns, z=z, noise_cov=noise_cov, sensor_pose=None,
                         true_ids=true_ids, moving=moving, true_pose=None)

    @property
    def size(self) -> int:
        return int(self.z.shape[0])


#: one step of a stream
Step = MotionStep | ObservationSet
