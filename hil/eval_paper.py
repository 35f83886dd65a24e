"""The paper's experiment (LSDA.md section 5): Monte Carlo EKF-SLAM runs of several
association methods at two noise levels, on Dask, with the report, the plots and the numbers.

One run is one (noise, run index) truth shared by every method (a paired comparison): its
noise is drawn from ``SeedSequence([seed, noise code, run index])`` inside the task, so any
worker produces the same run. Estimates are bit-reproducible for a seed (every task runs BLAS
on one thread, so the summation order does not depend on the worker); the association times
are measured apart from them.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from slam.association import associator_class
from slam.errors import MapFileError, SlamError
from slam.evaluation import MethodSummary, RunResult, nees_bounds, run_method, summarize
from slam.sim import (
    NOISE_LEVELS,
    VehicleParams,
    VisibilityStats,
    generate_map,
    noise_params,
    parse_points_csv,
    visibility_stats,
)
from slam.sim.simulate import Route, drive_route

log = logging.getLogger(__name__)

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
NOISE_CODES = {"low": 0, "high": 1}


@dataclass(frozen=True)
class World:
    """The map and the route every run of the experiment uses."""

    landmarks: np.ndarray
    route: Route
    vehicle: VehicleParams
    description: str
    visibility: VisibilityStats


@dataclass(frozen=True)
class PaperConfig:
    runs: int = 50
    noises: tuple[str, ...] = ("low", "high")
    methods: tuple[str, ...] = ("known", "nn", "jcbb", "lsda")
    seed: int = 0
    map_file: Path | None = None
    waypoints_file: Path | None = None
    route_waypoints: int | None = None  # use only the first N waypoints (short routes)
    density_per_km2: float = DEFAULT_DENSITY_PER_KM2
    map_seed: int = DEFAULT_MAP_SEED
    workers: int = 2  # 0: in this process, no Dask
    scheduler: str | None = None
    method_options: dict[str, dict[str, Any]] = field(default_factory=dict)

    def check(self) -> None:
        if self.runs < 1:
            raise SlamError(f"--runs must be >= 1, got {self.runs}")
        for n in self.noises:
            noise_params(n)
        if not self.methods:
            raise SlamError("no methods given")
        for m in self.methods:
            associator_class(split_method(m)[0])  # a missing module: one clear line
        if self.workers < 0:
            raise SlamError(f"--workers must be >= 0, got {self.workers}")


#: a method name with this suffix runs that associator in the ideal EKF (Jacobians at the
#: truth, :mod:`slam.evaluation.ideal`): the diagnostic of linearisation inconsistency
IDEAL_SUFFIX = "+ideal"


def split_method(name: str) -> tuple[str, bool]:
    """``"known+ideal"`` -> ``("known", True)``; ``"nn"`` -> ``("nn", False)``."""
    if name.endswith(IDEAL_SUFFIX):
        return name[: -len(IDEAL_SUFFIX)], True
    return name, False


def _read_points(path: Path) -> np.ndarray:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MapFileError(f"{path}: not a text file") from exc
    return parse_points_csv(text, str(path))


def build_world(cfg: PaperConfig) -> World:
    """The landmarks (from ``map_file`` or generated along the route) and the route."""
    vehicle = VehicleParams()
    if cfg.waypoints_file is not None:
        waypoints = _read_points(cfg.waypoints_file)
    elif cfg.map_file is not None and cfg.map_file.name.endswith("_lm.csv"):
        sibling = cfg.map_file.with_name(cfg.map_file.name[: -len("_lm.csv")] + "_wp.csv")
        waypoints = _read_points(sibling) if sibling.is_file() else BAILEY_WAYPOINTS
    else:
        waypoints = BAILEY_WAYPOINTS
    if cfg.route_waypoints is not None:
        waypoints = waypoints[: max(1, cfg.route_waypoints)]
    route = drive_route(waypoints, vehicle)
    if cfg.map_file is not None:
        landmarks = _read_points(cfg.map_file)
        description = f"map {cfg.map_file} ({landmarks.shape[0]} landmarks)"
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


def run_seed(seed: int, noise: str, run_index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, NOISE_CODES[noise], run_index])


def run_task(
    world: World,
    noise: str,
    run_index: int,
    method: str,
    seed: int,
    options: dict[str, Any] | None = None,
) -> RunResult:
    """One (noise, run, method) cell; the truth depends only on (seed, noise, run_index).

    BLAS runs on one thread here whatever the worker's environment: the same numbers on any
    worker, and no oversubscription of the cores by BLAS threads.
    """
    from threadpoolctl import threadpool_limits

    from slam.sim import simulate_run

    seq = run_seed(seed, noise, run_index)
    with threadpool_limits(limits=1, user_api="blas"):
        sim = simulate_run(
            world.landmarks,
            world.route,
            noise_params(noise),
            np.random.default_rng(seq),
            world.vehicle,
        )
        assoc_seed = int(seq.generate_state(1)[0])
        base, ideal = split_method(method)
        return run_method(
            sim, base, seed=assoc_seed, run_index=run_index, options=options, ideal_ekf=ideal
        )


@dataclass
class PaperResult:
    config: PaperConfig
    world: World
    summaries: dict[tuple[str, str], MethodSummary]
    example_runs: dict[tuple[str, str], RunResult]  # run 0 of each (noise, method)
    failures: list[str]
    wall_time_s: float
    cpu_time_s: float


def _tasks(cfg: PaperConfig) -> list[tuple[str, int, str]]:
    # interleave methods so that the slow ones do not all queue at the end
    return [(n, r, m) for n in cfg.noises for r in range(cfg.runs) for m in cfg.methods]


def _run_local(
    world: World, cfg: PaperConfig, progress: Callable[[Iterable[Any], int], Iterable[Any]]
) -> list[RunResult]:
    tasks = _tasks(cfg)
    gen = (run_task(world, n, r, m, cfg.seed, cfg.method_options.get(m)) for n, r, m in tasks)
    return list(progress(gen, len(tasks)))


def _run_dask(
    world: World, cfg: PaperConfig, progress: Callable[[Iterable[Any], int], Iterable[Any]]
) -> list[RunResult]:
    from distributed import Client, LocalCluster, as_completed

    dlog = logging.getLogger("distributed")
    if logging.getLogger().getEffectiveLevel() > logging.INFO:
        dlog.setLevel(logging.WARNING)  # the scheduler's INFO chatter only with -v
    if cfg.scheduler:
        client = Client(cfg.scheduler)
        cluster = None
    else:
        cluster = LocalCluster(
            n_workers=cfg.workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
    try:
        world_f = client.scatter(world, broadcast=True)
        futures = [
            client.submit(
                run_task, world_f, n, r, m, cfg.seed, cfg.method_options.get(m), pure=False
            )
            for n, r, m in _tasks(cfg)
        ]
        out = [f.result() for f in progress(as_completed(futures), len(futures))]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return out


def tqdm_progress(items: Iterable[Any], total: int) -> Iterable[Any]:
    from tqdm import tqdm

    return tqdm(items, total=total, file=sys.stderr, unit="run", desc="hil eval paper")


def run_paper(
    cfg: PaperConfig,
    progress: Callable[[Iterable[Any], int], Iterable[Any]] = tqdm_progress,
) -> PaperResult:
    """Run the whole experiment and summarise it (no files written)."""
    cfg.check()
    world = build_world(cfg)
    t0 = time.perf_counter()
    c0 = time.process_time()
    runner = _run_local if cfg.workers == 0 and not cfg.scheduler else _run_dask
    results = runner(world, cfg, progress)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    grouped: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        grouped.setdefault((r.noise, r.method), []).append(r)
    summaries: dict[tuple[str, str], MethodSummary] = {}
    examples: dict[tuple[str, str], RunResult] = {}
    failures: list[str] = []
    for n in cfg.noises:
        for m in cfg.methods:
            runs = sorted(grouped[(n, m)], key=lambda r: r.run_index)
            summaries[(n, m)] = summarize(runs, world.landmarks)
            examples[(n, m)] = runs[0]
            failures += [
                f"{n}/{m}/run {r.run_index}: {r.failure}" for r in runs if r.failure is not None
            ]
    return PaperResult(cfg, world, summaries, examples, failures, wall, cpu)


# ---- files -------------------------------------------------------------------------------
def _fmt(v: float, digits: int = 3) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def results_dict(res: PaperResult) -> dict[str, Any]:
    cfg, world = res.config, res.world
    lo, hi = nees_bounds(cfg.runs)
    return {
        "config": {
            "runs": cfg.runs,
            "noises": list(cfg.noises),
            "methods": list(cfg.methods),
            "seed": cfg.seed,
            "map": world.description,
            "map_file": str(cfg.map_file) if cfg.map_file else None,
            "map_seed": cfg.map_seed,
            "density_per_km2": cfg.density_per_km2 if cfg.map_file is None else None,
            "workers": cfg.workers,
            "scheduler": cfg.scheduler,
        },
        "world": {
            "landmarks": int(world.landmarks.shape[0]),
            "route_length_m": world.route.length_m(),
            "control_steps": world.route.n_steps,
            "scans": int(world.visibility.counts.size),
            "visible_per_scan": {
                "min": world.visibility.min,
                "mean": world.visibility.mean,
                "max": world.visibility.max,
                "fraction_8_to_20": world.visibility.fraction_between(8, 20),
                "fraction_30_or_more": float(np.mean(world.visibility.counts >= 30)),
            },
            "vehicle": world.vehicle.__dict__,
        },
        "nees_bounds": {"lower": lo, "upper": hi, "confidence": 0.95, "dof": 3},
        "noise": {
            n: {
                "initial_pose_cov": NOISE_LEVELS[n].initial_pose_cov.tolist(),
                "control_cov": NOISE_LEVELS[n].control_cov.tolist(),
                "sensor_cov": NOISE_LEVELS[n].sensor_cov.tolist(),
            }
            for n in cfg.noises
        },
        "results": {f"{n}/{m}": s.to_dict() for (n, m), s in res.summaries.items()},
        "failures": res.failures,
        "wall_time_s": res.wall_time_s,
        "runs_cpu_time_s": sum(s.cpu_time_s_total for s in res.summaries.values()),
        "driver_cpu_time_s": res.cpu_time_s,
    }


def report_markdown(res: PaperResult) -> str:
    cfg, world = res.config, res.world
    lo, hi = nees_bounds(cfg.runs)
    v = world.visibility
    lines = [
        "# The paper's experiment: NEES consistency of data association methods",
        "",
        f"- {cfg.runs} Monte Carlo runs per noise level, seed {cfg.seed}; methods: "
        f"{', '.join(cfg.methods)}; every method sees the same truth in run i (paired).",
        f"- {world.description}; route {world.route.length_m():.0f} m, "
        f"{world.route.n_steps} control steps of {world.vehicle.control_dt_s} s, "
        f"{v.counts.size} scans every {world.vehicle.observe_dt_s:g} s.",
        f"- Landmarks visible per scan: min {v.min}, mean {v.mean:.1f}, max {v.max} "
        f"({100 * v.fraction_between(8, 20):.1f} % of scans with 8 to 20).",
        f"- Pose NEES averaged over the N = {cfg.runs} runs at each scan step; 95 % bounds "
        f"chi2.ppf([0.025, 0.975], {3 * cfg.runs}) / {cfg.runs} = [{lo:.4f}, {hi:.4f}].",
        "- *Above* the bounds = optimistic (over-confident), *below* = conservative: the "
        "standard meanings. The paper uses these two words the other way round.",
        f"- Wall time {res.wall_time_s:.1f} s "
        + (f"on {cfg.workers} worker processes." if cfg.workers else "in one process."),
        "",
        "## NEES: fraction of steps inside / above / below the bounds",
        "",
        "| noise | method | inside | above (optimistic) | below (conservative) "
        "| median NEES | failed runs |",
        "|---|---|---|---|---|---|---|",
    ]
    for (n, m), s in res.summaries.items():
        f = s.fractions
        med = s.median_nees
        lines.append(
            f"| {n} | {m} | {f.inside:.3f} | {f.above:.3f} | {f.below:.3f} | {_fmt(med, 2)} "
            f"| {s.n_failed} |"
        )
    lines += [
        "",
        "## Association, per observation (rates) and per scan",
        "",
        "TP right landmark; FP wrong landmark (or a landmark for a new one); false new = a "
        "mapped landmark added again (duplicate); discarded = between the gates; TN = new and "
        "added. Right scans: every observation TP or TN.",
        "",
        "| noise | method | observations | TP | FP | false new | discarded | TN "
        "| right scans | duplicates at end |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (n, m), s in res.summaries.items():
        lines.append(
            f"| {n} | {m} | {s.observations} | {s.rate('tp'):.4f} | {s.rate('fp'):.4f} "
            f"| {s.rate('false_new'):.4f} | {s.rate('discarded'):.4f} | {s.rate('tn'):.4f} "
            f"| {s.right_scan_fraction:.3f} | {s.duplicates_mean:.2f} |"
        )
    lines += [
        "",
        "## Accuracy",
        "",
        "| noise | method | position RMSE (m) | heading RMSE (deg) | mean map error (m) |",
        "|---|---|---|---|---|",
    ]
    for (n, m), s in res.summaries.items():
        lines.append(
            f"| {n} | {m} | {s.position_rmse_m:.3f} | {s.heading_rmse_deg:.3f} "
            f"| {s.map_error_mean_m:.3f} |"
        )
    lines += [
        "",
        "## Time per scan of associate() (measured, not reproducible bit for bit)",
        "",
        "| noise | method | mean (ms) | median (ms) | p95 (ms) | CPU of all runs (s) | fallbacks |",
        "|---|---|---|---|---|---|---|",
    ]
    for (n, m), s in res.summaries.items():
        fb = ", ".join(f"{k}: {v}" for k, v in sorted(s.fallbacks.items())) or "-"
        lines.append(
            f"| {n} | {m} | {s.time_per_scan_ms_mean:.3f} | {s.time_per_scan_ms_median:.3f} "
            f"| {s.time_per_scan_ms_p95:.3f} | {s.cpu_time_s_total:.1f} | {fb} |"
        )
    total_cpu = sum(s.cpu_time_s_total for s in res.summaries.values())
    lines += [
        "",
        f"CPU time of all runs: {total_cpu:.0f} s, i.e. {total_cpu / 2:.0f} s of wall time on "
        "2 fully available cores (the wall time above depends on what else ran).",
    ]
    if res.failures:
        lines += ["", "## Failed runs", ""] + [f"- {f}" for f in res.failures]
    lines += [
        "",
        "Plots: `nees_low.png`, `nees_high.png` (NEES per step, log scale, bounds dashed), "
        "`map.png` (run 0: estimated map and path against the truth). Every number: "
        "`results.json`.",
        "",
    ]
    return "\n".join(lines)


def write_outputs(res: PaperResult, out_dir: Path) -> list[Path]:
    """Write report.md, results.json, nees_<noise>.png, map.png and map_lm.csv."""
    from hil import plots

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    p = out_dir / "results.json"
    p.write_text(json.dumps(_finite(results_dict(res)), indent=1, allow_nan=False))
    written.append(p)
    p = out_dir / "report.md"
    p.write_text(report_markdown(res), encoding="utf-8")
    written.append(p)
    lo, hi = nees_bounds(res.config.runs)
    dt_scan = res.world.vehicle.observe_dt_s
    for n in res.config.noises:
        curves = {m: res.summaries[(n, m)].mean_nees for m in res.config.methods}
        p = out_dir / f"nees_{n}.png"
        plots.plot_nees(curves, lo, hi, dt_scan, f"{n} noise, N = {res.config.runs}", p)
        written.append(p)
    noise = "high" if "high" in res.config.noises else res.config.noises[0]
    p = out_dir / "map.png"
    plots.plot_maps(
        {m: res.example_runs[(noise, m)] for m in res.config.methods},
        res.world.landmarks,
        res.world.route.poses,
        f"run 0, {noise} noise",
        p,
    )
    written.append(p)
    p = out_dir / "map_lm.csv"
    p.write_text("x,y\n" + "".join(f"{x:.6f},{y:.6f}\n" for x, y in res.world.landmarks))
    written.append(p)
    return written


def _finite(obj: Any) -> Any:
    """JSON-ready: arrays to lists, numpy scalars to Python, NaN and inf to None."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def parse_list(
    text: str, known: Sequence[str] | None = None, what: str = "item"
) -> tuple[str, ...]:
    """``"a,b"`` -> ``("a", "b")``; every item must be in ``known`` when given."""
    items = tuple(t.strip() for t in text.split(",") if t.strip())
    if not items:
        raise SlamError(f"no {what} given")
    if known is not None:
        bad = [t for t in items if t not in known]
        if bad:
            raise SlamError(f"unknown {what} {bad[0]!r} (known: {', '.join(known)})")
    return items
