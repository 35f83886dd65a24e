"""Simulated differential-drive motion along a seeded route (the robot the simulators share).

The robot drives towards random waypoints drawn from a seeded generator inside the world's
bounds, at a fixed forward speed with a proportional heading controller, and integrates the
unicycle exactly (constant v and omega over each fixed step). Wheel travel is
``v*dt -/+ omega*dt*track/2``. Deterministic: the same seed and the same number of steps give
the same poses and wheel travel, bit for bit.

Not modelled: wheel slip, acceleration limits and motor dynamics, wheel-radius differences,
collisions (the route keeps a margin from the bounds but ignores inner walls).
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from hil_mocks.errors import SimConfigError


@dataclass(frozen=True)
class DiffDriveParams:
    """Geometry and limits of the simulated robot (SI units)."""

    wheel_radius_m: float = 0.05
    track_width_m: float = 0.30
    speed_mps: float = 0.25
    max_yaw_rate_radps: float = 1.0
    heading_gain_per_s: float = 2.0
    waypoint_tolerance_m: float = 0.15
    route_margin_m: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SimConfigError(f"robot {f.name} must be a positive number, got {value!r}")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> DiffDriveParams:
        return dataclass_from_mapping(cls, cfg, "robot")


@dataclass(frozen=True)
class Pose2D:
    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True)
class WheelTravel:
    """Distance each wheel rolled during one step, metres (forward positive)."""

    left_m: float
    right_m: float


class RobotMotion:
    """Differential-drive robot following seeded waypoints inside ``bounds``."""

    def __init__(
        self,
        params: DiffDriveParams,
        bounds: tuple[float, float, float, float],
        *,
        seed: int,
        start: Pose2D | None = None,
    ) -> None:
        x_min, y_min, x_max, y_max = bounds
        m = params.route_margin_m
        if x_max - x_min <= 2 * m or y_max - y_min <= 2 * m:
            raise SimConfigError(f"bounds {bounds} too small for route margin {m} m")
        self.params = params
        self._area = (x_min + m, y_min + m, x_max - m, y_max - m)
        self._rng = random.Random(seed)
        cx, cy = (x_min + x_max) / 2, (y_min + y_max) / 2
        self.pose = start if start is not None else Pose2D(cx, cy, 0.0)
        self.waypoint = self._draw_waypoint()
        self.waypoints_reached = 0
        self.v_mps = 0.0
        self.omega_radps = 0.0

    def _draw_waypoint(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self._area
        return (self._rng.uniform(x0, x1), self._rng.uniform(y0, y1))

    def step(self, dt_s: float) -> WheelTravel:
        """Advance by ``dt_s`` seconds; return how far each wheel rolled."""
        p = self.params
        wx, wy = self.waypoint
        if math.hypot(wx - self.pose.x_m, wy - self.pose.y_m) < p.waypoint_tolerance_m:
            self.waypoint = self._draw_waypoint()
            self.waypoints_reached += 1
            wx, wy = self.waypoint
        desired = math.atan2(wy - self.pose.y_m, wx - self.pose.x_m)
        err = math.atan2(math.sin(desired - self.pose.theta_rad),
                         math.cos(desired - self.pose.theta_rad))
        omega = max(-p.max_yaw_rate_radps, min(p.max_yaw_rate_radps, p.heading_gain_per_s * err))
        # slow down while turning hard so the robot does not orbit the waypoint
        v = p.speed_mps * max(0.0, math.cos(err))
        self.v_mps, self.omega_radps = v, omega
        x, y, th = self.pose.x_m, self.pose.y_m, self.pose.theta_rad
        if abs(omega) < 1e-12:
            x += v * dt_s * math.cos(th)
            y += v * dt_s * math.sin(th)
        else:
            r = v / omega
            x += r * (math.sin(th + omega * dt_s) - math.sin(th))
            y -= r * (math.cos(th + omega * dt_s) - math.cos(th))
        th = math.atan2(math.sin(th + omega * dt_s), math.cos(th + omega * dt_s))
        self.pose = Pose2D(x, y, th)
        half = omega * dt_s * p.track_width_m / 2
        return WheelTravel(left_m=v * dt_s - half, right_m=v * dt_s + half)


def dataclass_from_mapping(cls: Any, cfg: Mapping[str, Any], table: str) -> Any:
    """``cls(**cfg)`` for a config table; unknown keys and bad values raise SimConfigError."""
    names = {f.name for f in fields(cls)}
    unknown = set(cfg) - names
    if unknown:
        raise SimConfigError(f"unknown [{table}] keys: {sorted(unknown)}")
    try:
        return cls(**dict(cfg))
    except TypeError as exc:
        raise SimConfigError(f"bad [{table}] table: {exc}") from exc
