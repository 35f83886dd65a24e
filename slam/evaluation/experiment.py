"""The paper's experiment (docs/slam_association.md section 7), defined in one place: its world
(Bailey's route through a map generated along it, or a given one), its configuration, its
seeding, one task (one method on one noise draw) and the aggregation of the tasks.

One run is one (noise, run index) truth shared by every method (a paired comparison): its noise
is drawn from ``SeedSequence([seed, noise code, run index])`` inside the task, so whoever runs
the task gets the same run. Everything here is pure (no files, no clock, no parallelism):
``hil eval paper`` reads the files, runs :func:`run_task` on Dask with BLAS on one thread (so
that the summation order, and with it every estimate, is the same on any worker), shows the
progress and writes the report; ``hil eval run`` logs one task to MCAP.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slam.association import associator_class
from slam.errors import SlamError
from slam.evaluation.runner import RunResult, run_method
from slam.evaluation.summary import MethodSummary, summarize
from slam.runner.management import LandmarkManagement
from slam.runner.window import Window
from slam.sim import (
    SimRun,
    VehicleParams,
    VisibilityStats,
    generate_map,
    noise_params,
    simulate_run,
    visibility_stats,
)
from slam.sim.camera import CameraSensor
from slam.sim.simulate import Route, drive_route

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


class ExperimentConfigError(SlamError, ValueError):
    """A setting of the experiment that cannot run."""


# ---- the world -------------------------------------------------------------------------
@dataclass(frozen=True)
class World:
    """The map and the route every run of the experiment uses."""

    landmarks: np.ndarray
    route: Route
    vehicle: VehicleParams
    description: str
    visibility: VisibilityStats
    #: the camera on its sweeping head instead of Bailey's sensor (``hil eval paper --sensor``)
    camera: CameraSensor | None = None


@dataclass(frozen=True)
class WorldConfig:
    """How the world is made. ``landmarks`` (N, 2): a given map (``map_source`` names it in the
    description), else a map generated along the route at ``density_per_km2`` within
    ``DEFAULT_CORRIDOR_M`` of it from ``default_rng(map_seed)``. ``waypoints`` (W, 2): the route
    (default Bailey's); ``route_waypoints``: drive only the first N of them."""

    landmarks: np.ndarray | None = None
    map_source: str = "given"
    waypoints: np.ndarray | None = None
    route_waypoints: int | None = None
    density_per_km2: float = DEFAULT_DENSITY_PER_KM2
    map_seed: int = DEFAULT_MAP_SEED

    def check(self) -> None:
        for name, pts in (("landmarks", self.landmarks), ("waypoints", self.waypoints)):
            if pts is None:
                continue
            a = np.asarray(pts)
            if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] == 0:
                raise ExperimentConfigError(f"{name} must be (n >= 1, 2), got shape {a.shape}")
            if not np.all(np.isfinite(a)):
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
    vis = visibility_stats(landmarks, route, vehicle)
    return World(landmarks, route, vehicle, description, vis)


# ---- the configuration and the tasks ----------------------------------------------------
def split_method(name: str) -> tuple[str, bool]:
    """``"known+ideal"`` -> ``("known", True)``; ``"nn"`` -> ``("nn", False)``."""
    if name.endswith(IDEAL_SUFFIX):
        return name[: -len(IDEAL_SUFFIX)], True
    return name, False


@dataclass(frozen=True)
class Task:
    """One cell of the experiment: ``method`` on the truth of (``noise``, ``run_index``)."""

    noise: str
    run_index: int
    method: str


@dataclass(frozen=True)
class ExperimentConfig:
    """``runs`` Monte Carlo runs per noise level of every method (``NAME+ideal`` for the ideal
    EKF), from ``seed``; ``method_options``: keyword options per method name."""

    runs: int = 50
    noises: tuple[str, ...] = ("low", "high")
    methods: tuple[str, ...] = ("known", "nn", "jcbb", "lsda")
    seed: int = 0
    method_options: dict[str, dict[str, Any]] = field(default_factory=dict)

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

    def tasks(self) -> list[Task]:
        """Every (noise, run, method), the methods interleaved so that the slow ones do not
        all queue at the end."""
        return [
            Task(n, r, m) for n in self.noises for r in range(self.runs) for m in self.methods
        ]


def run_seed(seed: int, noise: str, run_index: int) -> np.random.SeedSequence:
    """The seed sequence of the truth of (``noise``, ``run_index``)."""
    return np.random.SeedSequence([seed, NOISE_CODES[noise], run_index])


def simulate_task(world: World, noise: str, run_index: int, seed: int) -> tuple[SimRun, int]:
    """The truth and the noisy inputs of one (noise, run), and the associators' seed; the same
    for every method."""
    seq = run_seed(seed, noise, run_index)
    sim = simulate_run(
        world.landmarks, world.route, noise_params(noise), np.random.default_rng(seq),
        world.vehicle, camera=world.camera,
    )
    return sim, int(seq.generate_state(1)[0])


def run_task(
    world: World,
    noise: str,
    run_index: int,
    method: str,
    seed: int,
    options: dict[str, Any] | None = None,
) -> RunResult:
    """One (noise, run, method) cell; the truth depends only on (seed, noise, run_index).

    Bit-reproducible for a given BLAS threading. Run it with BLAS on one thread (``hil`` does,
    with threadpoolctl, after numpy and scipy are imported: each has its own BLAS): the
    matrices are small, and on a loaded machine BLAS threads waiting on each other made a run
    several times slower (measured here: ``known`` 4-9 s of CPU instead of 1.6-1.9 s)."""
    sim, assoc_seed = simulate_task(world, noise, run_index, seed)
    name, window = split_window(method)
    base, ideal = split_method(name)
    if world.camera is None and window is None:
        return run_method(
            sim, base, seed=assoc_seed, run_index=run_index, options=options, ideal_ekf=ideal
        )
    # the camera experiment: landmark management for every method (per scan and windowed),
    # and LSDA verifies a seed of one pairing (a sparse view often holds one mapped landmark)
    if base == "lsda":
        options = {"single_pair": True, **(options or {})}
    result = run_method(
        sim, base, seed=assoc_seed, run_index=run_index, options=options, ideal_ekf=ideal,
        management=LandmarkManagement(), window=window,
    )
    result.method = method
    return result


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
@dataclass(frozen=True)
class ExperimentSummary:
    """Per (noise, method): the summary of its runs and its run 0 (for the map figure); the
    failed runs, one line each."""

    summaries: dict[tuple[str, str], MethodSummary]
    example_runs: dict[tuple[str, str], RunResult]
    failures: list[str]


def aggregate(
    cfg: ExperimentConfig, world: World, results: Sequence[RunResult]
) -> ExperimentSummary:
    """Group the results of :meth:`ExperimentConfig.tasks` (in any order) by (noise, method),
    in the configuration's order, each sorted by run index."""
    grouped: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        grouped.setdefault((r.noise, r.method), []).append(r)
    summaries: dict[tuple[str, str], MethodSummary] = {}
    examples: dict[tuple[str, str], RunResult] = {}
    failures: list[str] = []
    for n in cfg.noises:
        for m in cfg.methods:
            runs = sorted(grouped.get((n, m), []), key=lambda r: r.run_index)
            if len(runs) != cfg.runs:
                raise ExperimentConfigError(f"{n}/{m}: {len(runs)} results for {cfg.runs} runs")
            summaries[(n, m)] = summarize(runs, world.landmarks)
            examples[(n, m)] = runs[0]
            failures += [
                f"{n}/{m}/run {r.run_index}: {r.failure}" for r in runs if r.failure is not None
            ]
    return ExperimentSummary(summaries, examples, failures)
