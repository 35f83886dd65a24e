"""The paper's experiment (docs/slam_association.md section 7), defined in one place: its world
(Bailey's route through a map generated along it, or a given one), its configuration, its
seeding, one task (one method on one noise draw) and the aggregation of the tasks.

One run is one (noise, run index) truth shared by every method (a paired comparison): its noise
is drawn from ``SeedSequence([seed, noise code, run index])`` inside the task, so whoever runs
the task gets the same run. Everything here is pure (no files, no clock, no parallelism):
``hil eval paper`` reads the files, runs :func:`run_task` on Dask with BLAS on one thread (so
that the summation order, and with it every estimate, is the same on any worker), shows the
progress and writes the report; ``hil eval run`` logs one task to MCAP.

Every task runs one Jacobian policy of the filter (``filters``: ``standard`` and ``fej``, on
the same truth). Two scenarios: ``paper`` (Bailey's route, the paper's setting) and
``blind-loop`` (the route continued round to its start over its first waypoints again, the
landmark sensor blind for ``blind_s`` seconds before the robot is back among the landmarks it
mapped first: association at re-entry with a large pose uncertainty).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np

from slam.association import associator_class
from slam.association.base import Scan
from slam.ekf import JACOBIAN_POLICIES, JacobianPolicy
from slam.errors import SlamError
from slam.evaluation.runner import RunResult, run_method
from slam.evaluation.summary import MethodSummary, summarize
from slam.runner.management import LandmarkManagement
from slam.runner.window import Window
from slam.sim import (
    NoiseParams,
    SimRun,
    VehicleParams,
    VisibilityStats,
    generate_map,
    noise_params,
    simulate_run,
    visibility_stats,
)
from slam.sim.camera import CameraSensor
from slam.sim.simulate import Route, drive_route, scan_steps, visible_landmarks

#: Tim Bailey's example route (``example_webmap.mat`` / ``example_densemap.mat`` of his
#: EKF-SLAM simulator; the same 17 waypoints as ../shared/data/bailey/example_densemap_wp.csv)
BAILEY_WAYPOINTS = np.array(
    [
        [12.64953271, -41.58878505], [44.73676012, -54.98442368], [85.54672897, -45.01557632],
        [93.64641745, -17.28971963], [64.98598131, 5.763239875], [71.83956386, 31.61993769],
        [71.2165109, 70.56074766], [33.52180685, 76.47975078], [12.96105919, 51.5576324],
        [-32.52180685, 67.44548287], [-74.8894081, 69.00311526], [-97.31931464, 41.90031153],
        [-107.5996885, 6.386292835], [-86.41588785, -25.70093458], [-83.92367601, -64.01869159],
        [-39.37538941, -81.46417445], [-17.56853583, -51.5576324],
    ]
)  # fmt: skip

#: the default map: landmarks stratified at this density within this corridor of the route
#: (8 to 20 visible per scan); the stress map: 30 or more visible per scan
DEFAULT_DENSITY_PER_KM2 = 9000.0
STRESS_DENSITY_PER_KM2 = 30000.0
DEFAULT_CORRIDOR_M = 35.0
DEFAULT_MAP_SEED = 1
#: the noise level's code in a run's seed sequence
NOISE_CODES = {"low": 0, "high": 1}
#: a method name with this suffix runs that associator in the ideal EKF (Jacobians at the
#: truth, :mod:`slam.evaluation.ideal`): the diagnostic of linearisation inconsistency
IDEAL_SUFFIX = "+ideal"
#: the experiment's scenarios (module docstring)
SCENARIOS = ("paper", "blind-loop")
#: blind-loop: the sensor is blind for this long before the re-entry
DEFAULT_BLIND_S = 40.0
#: blind-loop: the route goes on over this many of its first waypoints again
LOOP_EXTRA_WAYPOINTS = 4
#: blind-loop: the re-entry is the first scan at which at least half of the visible landmarks
#: (and at least 3) were already visible this long before
REENTRY_AGE_S = 100.0


class ExperimentConfigError(SlamError, ValueError):
    """A setting of the experiment that cannot run."""


# ---- the world -------------------------------------------------------------------------
@dataclass(frozen=True)
class BlindWindow:
    """The scans ``start_scan <= k < reentry_scan`` have no observations (blind-loop);
    ``start_s`` and ``reentry_s`` are their route times."""

    start_scan: int
    reentry_scan: int
    start_s: float
    reentry_s: float


@dataclass(frozen=True)
class World:
    """The map and the route every run of the experiment uses (and the blind stretch of the
    blind-loop scenario)."""

    landmarks: np.ndarray
    route: Route
    vehicle: VehicleParams
    description: str
    visibility: VisibilityStats
    scenario: str = "paper"
    blind: BlindWindow | None = None
    #: the camera on its sweeping head instead of Bailey's sensor (``hil eval paper --sensor``)
    camera: CameraSensor | None = None


@dataclass(frozen=True)
class WorldConfig:
    """How the world is made. ``landmarks`` (N, 2): a given map (``map_source`` names it in the
    description), else a map generated along the route at ``density_per_km2`` within
    ``DEFAULT_CORRIDOR_M`` of it from ``default_rng(map_seed)``. ``waypoints`` (W, 2): the route
    (default Bailey's); ``route_waypoints``: drive only the first N of them. ``scenario``:
    ``"paper"`` or ``"blind-loop"`` (the same map; the route continued over its first
    :data:`LOOP_EXTRA_WAYPOINTS` waypoints, blind for ``blind_s`` seconds before the
    re-entry)."""

    landmarks: np.ndarray | None = None
    map_source: str = "given"
    waypoints: np.ndarray | None = None
    route_waypoints: int | None = None
    density_per_km2: float = DEFAULT_DENSITY_PER_KM2
    map_seed: int = DEFAULT_MAP_SEED
    scenario: str = "paper"
    blind_s: float = DEFAULT_BLIND_S

    def check(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ExperimentConfigError(
                f"unknown scenario {self.scenario!r} (known: {', '.join(SCENARIOS)})"
            )
        if not (np.isfinite(self.blind_s) and self.blind_s > 0.0):
            raise ExperimentConfigError(f"blind_s must be > 0, got {self.blind_s}")
        for name, pts in (("landmarks", self.landmarks), ("waypoints", self.waypoints)):
            if pts is None:
                continue
            a = np.asarray(pts)
            if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] == 0:
                raise ExperimentConfigError(f"{name} must be (n >= 1, 2), got shape {a.shape}")
            if not np.isfinite(a).all():
                raise ExperimentConfigError(f"{name} must be finite")
        if self.landmarks is None and not self.density_per_km2 > 0.0:
            raise ExperimentConfigError(
                f"density_per_km2 must be > 0, got {self.density_per_km2}"
            )


def build_world(cfg: WorldConfig | None = None) -> World:
    """The landmarks (given, or generated along the route) and the route."""
    cfg = WorldConfig() if cfg is None else cfg
    cfg.check()
    vehicle = VehicleParams()
    waypoints = BAILEY_WAYPOINTS if cfg.waypoints is None else np.asarray(cfg.waypoints, float)
    if cfg.route_waypoints is not None:
        waypoints = waypoints[: max(1, cfg.route_waypoints)]
    route = drive_route(waypoints, vehicle)
    if cfg.landmarks is not None:
        landmarks = np.asarray(cfg.landmarks, dtype=float)
        description = f"map {cfg.map_source} ({landmarks.shape[0]} landmarks)"
    else:
        rng = np.random.default_rng(cfg.map_seed)
        landmarks = generate_map(
            route.poses[:: vehicle.observe_every * 5, :2],
            cfg.density_per_km2,
            rng,
            corridor_m=DEFAULT_CORRIDOR_M,
        )
        description = (
            f"generated map: {landmarks.shape[0]} landmarks stratified at "
            f"{cfg.density_per_km2:g} per km^2 within {DEFAULT_CORRIDOR_M:g} m of the route "
            f"(map seed {cfg.map_seed})"
        )
    blind = None
    if cfg.scenario == "blind-loop":
        extra = waypoints[: min(LOOP_EXTRA_WAYPOINTS, waypoints.shape[0])]
        route = drive_route(np.vstack((waypoints, extra)), vehicle)
        blind = blind_window(landmarks, route, vehicle, cfg.blind_s)
        description += (
            f"; blind-loop: route continued over its first {extra.shape[0]} waypoints, sensor "
            f"blind {blind.start_s:.1f}-{blind.reentry_s:.1f} s"
        )
    vis = visibility_stats(landmarks, route, vehicle)
    return World(landmarks, route, vehicle, description, vis, cfg.scenario, blind)


def blind_window(
    landmarks: np.ndarray, route: Route, vehicle: VehicleParams, blind_s: float
) -> BlindWindow:
    """The blind stretch of ``blind_s`` seconds that ends at the re-entry: the first scan at
    which at least half of the visible landmarks, and at least 3, were visible
    :data:`REENTRY_AGE_S` seconds or more before (from the truth)."""
    steps = scan_steps(route, vehicle)
    times = steps * vehicle.control_dt_s
    first_seen: dict[int, float] = {}
    reentry = None
    for k, t in enumerate(steps):
        ids = visible_landmarks(route.poses[t], landmarks, vehicle)
        old = sum(1 for i in ids if times[k] - first_seen.get(int(i), times[k]) >= REENTRY_AGE_S)
        if old >= 3 and 2 * old >= ids.size:
            reentry = k
            break
        for i in ids:
            first_seen.setdefault(int(i), float(times[k]))
    if reentry is None:
        raise ExperimentConfigError("blind-loop: the route never comes back to mapped landmarks")
    start = int(np.searchsorted(times, times[reentry] - blind_s - 1e-9))
    if start == 0:
        raise ExperimentConfigError(
            f"blind-loop: blind_s {blind_s:g} s reaches back to the start of the route"
        )
    return BlindWindow(start, reentry, float(times[start]), float(times[reentry]))


# ---- the configuration and the tasks ----------------------------------------------------
def split_method(name: str) -> tuple[str, bool]:
    """``"known+ideal"`` -> ``("known", True)``; ``"nn"`` -> ``("nn", False)``."""
    if name.endswith(IDEAL_SUFFIX):
        return name[: -len(IDEAL_SUFFIX)], True
    return name, False


@dataclass(frozen=True)
class Task:
    """One cell of the experiment: ``method`` in the filter ``filter`` (a Jacobian policy) on
    the truth of (``noise``, ``run_index``)."""

    noise: str
    run_index: int
    method: str
    filter: str = "standard"


@dataclass(frozen=True)
class ExperimentConfig:
    """``runs`` Monte Carlo runs per noise level of every method (``NAME+ideal`` for the ideal
    EKF) in every filter of ``filters`` (Jacobian policies), from ``seed``;
    ``method_options``: keyword options per method name; ``filter_noise_scale``: the filter
    assumes ``(a Q, b R)`` while the truth is drawn with Q and R (1, 1: the paper's setting;
    what :func:`slam.evaluation.consistency.calibrate_noise` suggests goes here). The ideal EKF
    has no Jacobian policy: its tasks run once, under ``standard``, when that is in
    ``filters``."""

    runs: int = 50
    noises: tuple[str, ...] = ("low", "high")
    methods: tuple[str, ...] = ("known", "nn", "jcbb", "lsda")
    seed: int = 0
    method_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    filters: tuple[str, ...] = JACOBIAN_POLICIES
    filter_noise_scale: tuple[float, float] = (1.0, 1.0)

    def check(self) -> None:
        if self.runs < 1:
            raise ExperimentConfigError(f"runs must be >= 1, got {self.runs}")
        if not self.noises:
            raise ExperimentConfigError("no noise levels given")
        for n in self.noises:
            noise_params(n)
            if n not in NOISE_CODES:
                raise ExperimentConfigError(f"noise level {n!r} has no seed code")
        if not self.methods:
            raise ExperimentConfigError("no methods given")
        for m in self.methods:
            # a missing module: one clear line
            associator_class(split_method(split_window(m)[0])[0])
        if not self.filters:
            raise ExperimentConfigError("no filters given")
        for f in self.filters:
            if f not in JACOBIAN_POLICIES:
                raise ExperimentConfigError(
                    f"unknown filter {f!r} (known: {', '.join(JACOBIAN_POLICIES)})"
                )
        if len(set(self.filters)) != len(self.filters):
            raise ExperimentConfigError(f"a filter is given twice: {self.filters}")
        if not self.cells():
            raise ExperimentConfigError("no cells: the ideal EKF runs only under 'standard'")
        if not all(np.isfinite(v) and v > 0.0 for v in self.filter_noise_scale):
            raise ExperimentConfigError(
                f"filter_noise_scale must be two factors > 0, got {self.filter_noise_scale}"
            )

    def cells(self) -> list[tuple[str, str]]:
        """The (filter, method) pairs that run: every method in every filter, the ideal EKF
        only under ``standard``."""
        return [
            (f, m)
            for f in self.filters
            for m in self.methods
            if f == "standard" or not split_method(m)[1]
        ]

    def tasks(self) -> list[Task]:
        """Every (noise, run, filter, method), the methods interleaved so that the slow ones
        do not all queue at the end."""
        return [
            Task(n, r, m, f) for n in self.noises for r in range(self.runs)
            for f, m in self.cells()
        ]


def run_seed(seed: int, noise: str, run_index: int) -> np.random.SeedSequence:
    """The seed sequence of the truth of (``noise``, ``run_index``)."""
    return np.random.SeedSequence([seed, NOISE_CODES[noise], run_index])


def simulate_task(
    world: World,
    noise: str,
    run_index: int,
    seed: int,
    filter_noise_scale: tuple[float, float] = (1.0, 1.0),
) -> tuple[SimRun, int]:
    """The truth and the noisy inputs of one (noise, run), and the associators' seed; the same
    for every method and filter. In the blind-loop scenario the blind scans are emptied (the
    noise draws stay those of every other scan); with ``filter_noise_scale`` the run tells the
    filter ``(a Q, b R)`` (:func:`assume_noise`)."""
    seq = run_seed(seed, noise, run_index)
    sim = simulate_run(
        world.landmarks, world.route, noise_params(noise), np.random.default_rng(seq),
        world.vehicle, camera=world.camera,
    )
    if world.blind is not None:
        sim = blind_scans(sim, world.blind)
    if tuple(filter_noise_scale) != (1.0, 1.0):
        sim = assume_noise(sim, *filter_noise_scale)
    return sim, int(seq.generate_state(1)[0])


def blind_scans(sim: SimRun, blind: BlindWindow) -> SimRun:
    """``sim`` with no observations in the scans of ``blind``."""
    scans = list(sim.scans)
    for k in range(blind.start_scan, blind.reentry_scan):
        s = scans[k]
        scans[k] = Scan(z=np.zeros((0, 2)), noise_cov=s.noise_cov, true_ids=(),
                        stamp_ns=s.stamp_ns)
    return replace(sim, scans=tuple(scans))


def assume_noise(sim: SimRun, control_cov_scale: float, sensor_cov_scale: float) -> SimRun:
    """``sim`` as a filter that assumes ``control_cov_scale Q`` and ``sensor_cov_scale R``
    sees it (the draws are unchanged): the run's noise parameters and every scan's noise
    covariance scaled; the initial pose covariance is kept."""
    n = sim.noise
    noise = NoiseParams(
        name=n.name,
        initial_pose_cov=n.initial_pose_cov,
        control_cov=n.control_cov * control_cov_scale,
        sensor_cov=n.sensor_cov * sensor_cov_scale,
    )
    scans = tuple(
        replace(s, noise_cov=np.asarray(s.noise_cov) * sensor_cov_scale) for s in sim.scans
    )
    return replace(sim, noise=noise, scans=scans)


def run_task(
    world: World,
    noise: str,
    run_index: int,
    method: str,
    seed: int,
    options: dict[str, Any] | None = None,
    jacobians: JacobianPolicy | None = None,
    filter_noise_scale: tuple[float, float] = (1.0, 1.0),
) -> RunResult:
    """One (noise, run, method) cell in the filter ``jacobians`` (None: the library default,
    :func:`run_method`'s); the truth depends only on (seed, noise, run_index).

    Bit-reproducible for a given BLAS threading. Run it with BLAS on one thread (``hil`` does,
    with threadpoolctl, after numpy and scipy are imported: each has its own BLAS): the
    matrices are small, and on a loaded machine BLAS threads waiting on each other made a run
    several times slower (measured here: ``known`` 4-9 s of CPU instead of 1.6-1.9 s)."""
    sim, assoc_seed = simulate_task(world, noise, run_index, seed, filter_noise_scale)
    name, window = split_window(method)
    base, ideal = split_method(name)
    if world.camera is None and window is None:
        return run_method(
            sim, base, seed=assoc_seed, run_index=run_index, options=options, ideal_ekf=ideal,
            jacobians=jacobians,
        )
    # the camera experiment: landmark management for every method (per scan and windowed),
    # and LSDA verifies a seed of one pairing (a sparse view often holds one mapped landmark)
    if base == "lsda":
        options = {"single_pair": True, **(options or {})}
    result = run_method(
        sim, base, seed=assoc_seed, run_index=run_index, options=options, ideal_ekf=ideal,
        management=LandmarkManagement(), window=window, jacobians=jacobians,
    )
    result.method = method
    return result


def run_one(world: World, cfg: ExperimentConfig, task: Task) -> RunResult:
    """:func:`run_task` of one of ``cfg.tasks()``, with the configuration's options."""
    return run_task(
        world, task.noise, task.run_index, task.method, cfg.seed,
        cfg.method_options.get(task.method), cast(JacobianPolicy, task.filter),
        cfg.filter_noise_scale,
    )


#: the window of the camera experiment's ``NAME+window`` (docs/slam.md, "Windows of poses")
CAMERA_WINDOW = Window(points=4)
#: method suffixes: windows of poses with stochastic cloning / odometry compensation
WINDOW_SUFFIXES = {"+window": CAMERA_WINDOW,
                   "+odometry": dataclasses.replace(CAMERA_WINDOW, compensation="odometry")}


def split_window(name: str) -> tuple[str, Window | None]:
    """``"lsda+window"`` -> ``("lsda", CAMERA_WINDOW)``; ``"lsda+odometry"`` -> the same
    window with odometry compensation; ``"lsda"`` -> ``("lsda", None)``."""
    for suffix, window in WINDOW_SUFFIXES.items():
        if name.endswith(suffix):
            return name[: -len(suffix)], window
    return name, None


# ---- aggregation -----------------------------------------------------------------------
#: a cell of the experiment: (filter, noise, method)
Cell = tuple[str, str, str]


@dataclass(frozen=True)
class ExperimentSummary:
    """Per (filter, noise, method): the summary of its runs and its run 0 (for the map
    figure); the failed runs, one line each."""

    summaries: dict[Cell, MethodSummary]
    example_runs: dict[Cell, RunResult]
    failures: list[str]


def aggregate(
    cfg: ExperimentConfig, world: World, results: Sequence[RunResult]
) -> ExperimentSummary:
    """Group the results of :meth:`ExperimentConfig.tasks` (in any order) by (filter, noise,
    method), in the configuration's order, each sorted by run index."""
    grouped: dict[Cell, list[RunResult]] = {}
    for r in results:
        grouped.setdefault((r.jacobians, r.noise, r.method), []).append(r)
    summaries: dict[Cell, MethodSummary] = {}
    examples: dict[Cell, RunResult] = {}
    failures: list[str] = []
    dt_scan = world.vehicle.observe_dt_s
    cells = cfg.cells()
    for key in [(f, n, m) for f in cfg.filters for n in cfg.noises for g, m in cells if g == f]:
        f, n, m = key
        runs = sorted(grouped.get(key, []), key=lambda r: r.run_index)
        if len(runs) != cfg.runs:
            raise ExperimentConfigError(f"{f}/{n}/{m}: {len(runs)} results for {cfg.runs} runs")
        summaries[key] = summarize(runs, world.landmarks, scan_dt_s=dt_scan, blind=world.blind)
        examples[key] = runs[0]
        failures += [
            f"{f}/{n}/{m}/run {r.run_index}: {r.failure}" for r in runs if r.failure is not None
        ]
    return ExperimentSummary(summaries, examples, failures)
