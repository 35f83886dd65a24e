"""Small geometric helpers shared by the models, the filter and the simulator."""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap an angle (or an array of angles) into [-pi, pi)."""
    if isinstance(angle_rad, np.ndarray):
        return (angle_rad + np.pi) % (2.0 * np.pi) - np.pi
    return (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi


def rotation(theta_rad: float) -> np.ndarray:
    """The 2-D rotation matrix R(theta): robot frame -> world frame."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s], [s, c]])
