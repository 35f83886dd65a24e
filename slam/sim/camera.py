"""A camera-like sensor on a sweeping pan head, for the sparse-sensor version of the paper's
experiment (docs/results.md, "The camera sensor"; parameters: ``hil/configs/sensors/``).

The head pans back and forth between ``-pan_limit_rad`` and ``+pan_limit_rad`` at
``pan_speed_radps`` (a triangle wave in time, starting at ``-pan_limit_rad`` moving left);
at each frame the camera sees the landmarks within ``max_range_m`` and ``half_fov_rad`` of
its optical axis and measures range and bearing from the camera (the head's centre, at
``mount_x_m`` ahead of the robot's origin). The sensor pose on the robot of each frame is the
observation set's ``sensor_pose``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam.errors import ModelError


@dataclass(frozen=True)
class CameraSensor:
    """A camera on a pan head (module docstring); every value in SI units."""

    max_range_m: float = 8.0
    half_fov_rad: float = math.radians(30.0)
    pan_limit_rad: float = math.radians(60.0)
    pan_speed_radps: float = math.radians(120.0)
    mount_x_m: float = 0.0
    name: str = "camera"

    def __post_init__(self) -> None:
        for what in ("max_range_m", "half_fov_rad", "pan_speed_radps"):
            v = getattr(self, what)
            if not (math.isfinite(v) and v > 0.0):
                raise ModelError(f"CameraSensor.{what} must be finite and > 0, got {v}")
        if not (math.isfinite(self.pan_limit_rad) and 0.0 <= self.pan_limit_rad < math.pi):
            raise ModelError(
                f"CameraSensor.pan_limit_rad must be in [0, pi), got {self.pan_limit_rad}"
            )
        if not math.isfinite(self.mount_x_m):
            raise ModelError(f"CameraSensor.mount_x_m must be finite, got {self.mount_x_m}")

    @property
    def sweep_s(self) -> float:
        """The time of one sweep from one pan limit to the other."""
        return 2.0 * self.pan_limit_rad / self.pan_speed_radps

    def pan_at(self, t_s: float) -> float:
        """The head's pan (rad) at time ``t_s``: a triangle wave between the limits."""
        if self.pan_limit_rad == 0.0:
            return 0.0
        period = 2.0 * self.sweep_s
        phase = math.fmod(t_s, period) / self.sweep_s  # [0, 2)
        frac = phase if phase <= 1.0 else 2.0 - phase
        return -self.pan_limit_rad + 2.0 * self.pan_limit_rad * frac

    def mount_at(self, t_s: float) -> np.ndarray:
        """The sensor's pose on the robot ``(x_m, y_m, yaw_rad)`` at ``t_s``."""
        return np.array([self.mount_x_m, 0.0, self.pan_at(t_s)])

    def visible(self, pose: np.ndarray, landmarks: np.ndarray, mount: np.ndarray) -> np.ndarray:
        """Indices of the landmarks the camera sees from robot ``pose`` with ``mount``."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        sx = pose[0] + c * mount[0] - s * mount[1]
        sy = pose[1] + s * mount[0] + c * mount[1]
        d = landmarks - (sx, sy)
        r = np.hypot(d[:, 0], d[:, 1])
        bearing = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - pose[2] - mount[2])))
        return np.flatnonzero((r < self.max_range_m) & (np.abs(bearing) <= self.half_fov_rad))


def camera_from_mapping(values: dict[str, object], source: str) -> CameraSensor:
    """A :class:`CameraSensor` from a sensor file's ``[camera]`` table (degrees and metres:
    ``max_range_m``, ``fov_deg``, ``pan_limit_deg``, ``pan_speed_deg_s``, ``mount_x_m``);
    :class:`ModelError` naming ``source`` for an unknown key or a bad value."""
    known = {"name", "max_range_m", "fov_deg", "pan_limit_deg", "pan_speed_deg_s", "mount_x_m"}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ModelError(f"{source}: unknown camera setting {unknown[0]!r}")

    def num(key: str, default: float) -> float:
        v = values.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ModelError(f"{source}: {key} must be a number, got {v!r}")
        return float(v)

    return CameraSensor(
        max_range_m=num("max_range_m", 8.0),
        half_fov_rad=math.radians(num("fov_deg", 60.0)) / 2.0,
        pan_limit_rad=math.radians(num("pan_limit_deg", 60.0)),
        pan_speed_radps=math.radians(num("pan_speed_deg_s", 120.0)),
        mount_x_m=num("mount_x_m", 0.0),
        name=str(values.get("name", "camera")),
    )
