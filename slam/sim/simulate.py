"""Bailey's simulator loop (``ekfslam_sim.m``): the truth drives the route with the true
controls; the filter gets the controls with noise; every ``observe_every`` control steps the
sensor returns range-bearing observations of the visible landmarks with noise and true ids.

The route is deterministic (noise-free truth), so every run of an experiment has the same
steps; the noise differs per run and is drawn from generators seeded by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from slam.association.base import Scan
from slam.errors import ModelError
from slam.geometry import wrap_angle
from slam.models.motion import BicycleModel
from slam.sim.camera import CameraSensor
from slam.sim.params import NoiseParams, VehicleParams

#: a route that has not reached its last waypoint after this many control steps is an error
MAX_CONTROL_STEPS = 2_000_000


@dataclass(frozen=True)
class Route:
    """The true drive: ``poses`` (T + 1, 3) at the start and after each control step,
    ``controls`` (T, 2) the true (speed_mps, steer_rad) of each step."""

    poses: np.ndarray
    controls: np.ndarray
    waypoints: np.ndarray

    @property
    def n_steps(self) -> int:
        return int(self.controls.shape[0])

    def length_m(self) -> float:
        d = np.diff(self.poses[:, :2], axis=0)
        return float(np.sum(np.hypot(d[:, 0], d[:, 1])))


def _steer(pose: np.ndarray, target: np.ndarray, steer_rad: float, vehicle: VehicleParams) -> float:
    """Bailey's ``compute_steering``: turn the wheel towards the waypoint, rate- and
    angle-limited."""
    bearing = math.atan2(target[1] - pose[1], target[0] - pose[0])
    delta = float(wrap_angle(bearing - pose[2] - steer_rad))
    max_delta = vehicle.max_steer_rate_radps * vehicle.control_dt_s
    delta = max(-max_delta, min(max_delta, delta))
    steer = steer_rad + delta
    return max(-vehicle.max_steer_rad, min(vehicle.max_steer_rad, steer))


def drive_route(
    waypoints: np.ndarray,
    vehicle: VehicleParams | None = None,
    start_pose: np.ndarray | None = None,
) -> Route:
    """Drive the waypoints (k, 2) from ``start_pose`` (default the origin, heading 0), switching
    to the next waypoint within ``at_waypoint_m``, ``n_loops`` times round."""
    vehicle = VehicleParams() if vehicle is None else vehicle
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if wps.shape[0] == 0:
        raise ModelError("a route needs at least one waypoint")
    model = BicycleModel(vehicle.wheelbase_m)
    pose = np.zeros(3) if start_pose is None else np.asarray(start_pose, float).copy()
    poses = [pose.copy()]
    controls: list[tuple[float, float]] = []
    steer = 0.0
    iwp = 0
    loops_left = vehicle.n_loops
    reach2 = vehicle.at_waypoint_m**2
    dt = vehicle.control_dt_s
    while True:
        target = wps[iwp]
        if (target[0] - pose[0]) ** 2 + (target[1] - pose[1]) ** 2 < reach2:
            iwp += 1
            if iwp == wps.shape[0]:
                loops_left -= 1
                if loops_left <= 0:
                    break
                iwp = 0
            target = wps[iwp]
        steer = _steer(pose, target, steer, vehicle)
        pose = model.predict(pose, np.array([vehicle.speed_mps, steer]), dt)[0]
        poses.append(pose)
        controls.append((vehicle.speed_mps, steer))
        if len(controls) > MAX_CONTROL_STEPS:
            raise ModelError(f"route not finished after {MAX_CONTROL_STEPS} control steps")
    if not controls:  # no step, no observation: a run would score nothing (NEES nan)
        raise ModelError(f"the route ends where it starts: every waypoint is within "
                         f"at_waypoint_m = {vehicle.at_waypoint_m:g} m of the start pose")
    return Route(
        poses=np.asarray(poses), controls=np.asarray(controls).reshape(-1, 2), waypoints=wps
    )


def visible_landmarks(
    pose: np.ndarray, landmarks: np.ndarray, vehicle: VehicleParams
) -> np.ndarray:
    """Indices of the landmarks the sensor sees from ``pose`` (Bailey's
    ``get_visible_landmarks``: within range and, optionally, in the front half-plane)."""
    d = landmarks - pose[:2]
    mask = d[:, 0] ** 2 + d[:, 1] ** 2 < vehicle.max_range_m**2
    if vehicle.front_half_plane:
        mask &= d[:, 0] * math.cos(pose[2]) + d[:, 1] * math.sin(pose[2]) > 0.0
    return np.flatnonzero(mask)


@dataclass(frozen=True)
class SimRun:
    """One run's data: everything the filter gets, and the truth to score it.

    ``controls``: (T, 2) noisy controls for the filter; ``scan_steps`` (K,): scan k is taken
    after control step ``scan_steps[k]`` (1-based, i.e. at ``route.poses[scan_steps[k]]``);
    ``initial_estimate`` (3,): the filter's start pose, the truth plus a draw from P0.
    """

    landmarks: np.ndarray
    route: Route
    controls: np.ndarray
    scan_steps: np.ndarray
    scans: tuple[Scan, ...]
    initial_estimate: np.ndarray
    vehicle: VehicleParams
    noise: NoiseParams
    #: the camera on its pan head (None: Bailey's sensor) and each scan's sensor pose (K, 3)
    camera: CameraSensor | None = None
    sensor_poses: np.ndarray | None = None

    def true_pose_at_scan(self, k: int) -> np.ndarray:
        return self.route.poses[int(self.scan_steps[k])]


def scan_steps(route: Route, vehicle: VehicleParams) -> np.ndarray:
    """The control steps after which a scan is taken: every ``observe_every`` steps."""
    return np.arange(vehicle.observe_every, route.n_steps + 1, vehicle.observe_every)


def simulate_run(
    landmarks: np.ndarray,
    route: Route,
    noise: NoiseParams,
    rng: np.random.Generator,
    vehicle: VehicleParams | None = None,
    camera: CameraSensor | None = None,
) -> SimRun:
    """Draw one run's noise: initial pose error, control noise, observation noise.

    Observations are ordered by increasing bearing (a scanning sensor), not by landmark id.
    ``camera``: the camera on its sweeping head instead of Bailey's sensor (range and bearing
    from the camera; each scan's sensor pose in ``SimRun.sensor_poses``); the same noise
    draws in the same order.
    """
    vehicle = VehicleParams() if vehicle is None else vehicle
    lms = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    init_rng, control_rng, sensor_rng = rng.spawn(3)
    start = route.poses[0]
    initial = start + np.linalg.cholesky(noise.initial_pose_cov) @ init_rng.standard_normal(3)
    initial[2] = wrap_angle(float(initial[2]))
    l_q = np.linalg.cholesky(noise.control_cov)
    controls = route.controls + control_rng.standard_normal(route.controls.shape) @ l_q.T
    l_r = np.linalg.cholesky(noise.sensor_cov)
    steps = scan_steps(route, vehicle)
    scans = []
    mounts = []
    for t in steps:
        pose = route.poses[t]
        if camera is None:
            ids = visible_landmarks(pose, lms, vehicle)
            sensor = pose
        else:
            mount = camera.mount_at(t * vehicle.control_dt_s)
            mounts.append(mount)
            ids = camera.visible(pose, lms, mount)
            c, s_ = math.cos(pose[2]), math.sin(pose[2])
            sensor = np.array([pose[0] + c * mount[0] - s_ * mount[1],
                               pose[1] + s_ * mount[0] + c * mount[1], pose[2] + mount[2]])
        d = lms[ids] - sensor[:2]
        z = np.column_stack(
            (np.hypot(d[:, 0], d[:, 1]), wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - sensor[2]))
        )
        z = z + sensor_rng.standard_normal(z.shape) @ l_r.T
        z[:, 1] = wrap_angle(z[:, 1])
        order = np.argsort(z[:, 1], kind="stable")
        scans.append(
            Scan(
                z=z[order],
                noise_cov=noise.sensor_cov,
                true_ids=tuple(int(i) for i in ids[order]),
                stamp_ns=int(round(t * vehicle.control_dt_s * 1e9)),
            )
        )
    return SimRun(
        landmarks=lms,
        route=route,
        controls=controls,
        scan_steps=steps,
        scans=tuple(scans),
        initial_estimate=initial,
        vehicle=vehicle,
        noise=noise,
        camera=camera,
        sensor_poses=None if camera is None else np.asarray(mounts).reshape(-1, 3),
    )


@dataclass(frozen=True)
class VisibilityStats:
    """Landmarks visible per scan along a route."""

    counts: np.ndarray  # (K,)

    @property
    def min(self) -> int:
        return int(self.counts.min()) if self.counts.size else 0

    @property
    def mean(self) -> float:
        return float(self.counts.mean()) if self.counts.size else 0.0

    @property
    def max(self) -> int:
        return int(self.counts.max()) if self.counts.size else 0

    def fraction_between(self, lo: int, hi: int) -> float:
        if not self.counts.size:
            return 0.0
        return float(np.mean((self.counts >= lo) & (self.counts <= hi)))


def visibility_stats(
    landmarks: np.ndarray,
    route: Route,
    vehicle: VehicleParams | None = None,
    camera: CameraSensor | None = None,
) -> VisibilityStats:
    """Landmarks visible per scan (by ``camera`` on its sweeping head when given)."""
    vehicle = VehicleParams() if vehicle is None else vehicle
    lms = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    steps = scan_steps(route, vehicle)
    if camera is None:
        counts = [visible_landmarks(route.poses[t], lms, vehicle).size for t in steps]
    else:
        counts = [
            camera.visible(route.poses[t], lms, camera.mount_at(t * vehicle.control_dt_s)).size
            for t in steps
        ]
    return VisibilityStats(counts=np.asarray(counts, dtype=int))
