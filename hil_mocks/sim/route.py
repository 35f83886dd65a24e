"""The field robot's motion: a differential-drive robot following a route of waypoints.

:class:`RouteMotion` has the interface :class:`hil_mocks.sim.simulation.Simulation` steps
(``step(dt_s) -> WheelTravel``, ``pose``, ``v_mps``, ``omega_radps``), like
:class:`hil_mocks.motion.RobotMotion`, but drives a given route instead of random waypoints:
towards waypoint ``i`` at that waypoint's speed with the proportional heading controller of
:class:`~hil_mocks.motion.DiffDriveParams` (forward speed scaled by cos of the heading error,
so it turns on the spot when facing away), the next waypoint once within
``waypoint_tolerance_m``; after the last, back to the first (``loop``) or stopped.
Integration is the exact unicycle over each step (constant v and omega), so the same route
and the same steps give the same poses and wheel travel, bit for bit.

Not modelled (as RobotMotion): wheel slip, acceleration limits and motor dynamics, collisions
(a route is a list of points; it is the world file's job to keep it clear of posts and walls).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hil_mocks.errors import SimConfigError
from hil_mocks.motion import DiffDriveParams, Pose2D, WheelTravel


@dataclass(frozen=True)
class Waypoint:
    """A point of the route and the forward speed to drive towards it."""

    x_m: float
    y_m: float
    speed_mps: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x_m) and math.isfinite(self.y_m)):
            raise SimConfigError(f"waypoint ({self.x_m}, {self.y_m}) is not finite")
        if not (math.isfinite(self.speed_mps) and self.speed_mps > 0):
            raise SimConfigError(f"waypoint speed must be > 0 m/s, got {self.speed_mps}")


def integrate_unicycle(pose: Pose2D, v_mps: float, omega_radps: float, dt_s: float) -> Pose2D:
    """The exact pose after ``dt_s`` at constant forward speed and yaw rate."""
    x, y, th = pose.x_m, pose.y_m, pose.theta_rad
    if abs(omega_radps) < 1e-12:
        x += v_mps * dt_s * math.cos(th)
        y += v_mps * dt_s * math.sin(th)
    else:
        r = v_mps / omega_radps
        x += r * (math.sin(th + omega_radps * dt_s) - math.sin(th))
        y -= r * (math.cos(th + omega_radps * dt_s) - math.cos(th))
    th = math.atan2(math.sin(th + omega_radps * dt_s), math.cos(th + omega_radps * dt_s))
    return Pose2D(x, y, th)


class RouteMotion:
    """Drives ``waypoints`` in order from ``start`` (module docstring)."""

    def __init__(self, params: DiffDriveParams, waypoints: Sequence[Waypoint], *,
                 start: Pose2D, loop: bool = True) -> None:
        if not waypoints:
            raise SimConfigError("a route needs at least one waypoint")
        self.params = params
        self.waypoints = tuple(waypoints)
        self.loop = loop
        self.pose = start
        self.index = 0  #: the waypoint driven towards
        self.waypoints_reached = 0
        self.laps = 0
        self.finished = False  #: the last waypoint of an open route was reached
        self.v_mps = 0.0
        self.omega_radps = 0.0

    def _target(self) -> Waypoint | None:
        p = self.params
        while not self.finished:
            wp = self.waypoints[self.index]
            if math.hypot(wp.x_m - self.pose.x_m, wp.y_m - self.pose.y_m) >= \
                    p.waypoint_tolerance_m:
                return wp
            self.waypoints_reached += 1
            self.index += 1
            if self.index == len(self.waypoints):
                self.index = 0
                self.laps += 1
                self.finished = not self.loop
            if self.waypoints_reached > 10 * len(self.waypoints) and self.loop and all(
                    math.hypot(w.x_m - self.pose.x_m, w.y_m - self.pose.y_m)
                    < p.waypoint_tolerance_m for w in self.waypoints):
                self.finished = True  # every waypoint is here: nothing to drive
        return None

    def step(self, dt_s: float) -> WheelTravel:
        """Advance by ``dt_s`` seconds; how far each wheel rolled."""
        p = self.params
        wp = self._target()
        if wp is None:
            self.v_mps = self.omega_radps = 0.0
            return WheelTravel(0.0, 0.0)
        desired = math.atan2(wp.y_m - self.pose.y_m, wp.x_m - self.pose.x_m)
        err = math.atan2(math.sin(desired - self.pose.theta_rad),
                         math.cos(desired - self.pose.theta_rad))
        omega = max(-p.max_yaw_rate_radps, min(p.max_yaw_rate_radps, p.heading_gain_per_s * err))
        v = wp.speed_mps * max(0.0, math.cos(err))
        self.v_mps, self.omega_radps = v, omega
        self.pose = integrate_unicycle(self.pose, v, omega, dt_s)
        half = omega * dt_s * p.track_width_m / 2
        return WheelTravel(left_m=v * dt_s - half, right_m=v * dt_s + half)

    def pose_after(self, dt_s: float) -> Pose2D:
        """Where the robot is ``dt_s`` after its last step at the last step's v and omega
        (a frame taken between two ticks)."""
        if dt_s <= 0:
            return self.pose
        return integrate_unicycle(self.pose, self.v_mps, self.omega_radps, dt_s)
