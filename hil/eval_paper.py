"""``hil eval paper``: the paper's experiment (:mod:`slam.evaluation.experiment`, defined in
``slam``) run on Dask, with a progress bar, the report, the plots and the numbers.

What lives here is what is not the experiment: reading the map and waypoint files, running the
tasks (in this process or on Dask, every task with BLAS on one thread, so the summation order
and with it every estimate is the same on any worker), measuring the wall time and the cores the
tasks had, and the output files. The association times are measured apart from the estimates.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from slam.association.scoring import OUTCOMES
from slam.errors import MapFileError, SlamError
from slam.evaluation import MethodSummary, RunResult, nees_bounds
from slam.evaluation import experiment as ex
from slam.evaluation.experiment import (
    DEFAULT_DENSITY_PER_KM2,
    DEFAULT_MAP_SEED,
    STRESS_DENSITY_PER_KM2,
    World,
)
from slam.sim import NOISE_LEVELS, parse_points_csv
from slam.sim.camera import CameraSensor, camera_from_mapping
from slam.sim.simulate import visibility_stats

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_DENSITY_PER_KM2",
    "STRESS_DENSITY_PER_KM2",
    "PaperConfig",
    "PaperResult",
    "parse_list",
    "read_points",
    "report_markdown",
    "results_dict",
    "run_paper",
    "world_config",
    "write_outputs",
]


@dataclass(frozen=True)
class PaperConfig:
    """The command line's configuration: the experiment's settings, the files its world comes
    from, and where the tasks run (``workers`` local Dask processes, 0 = in this process; or
    an existing ``scheduler``)."""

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
    #: ``--sensor``: a sensor file (``NAME`` of ``hil/configs/sensors/NAME.toml``, or a path)
    sensor: str | None = None

    def experiment(self) -> ex.ExperimentConfig:
        return ex.ExperimentConfig(
            runs=self.runs, noises=self.noises, methods=self.methods, seed=self.seed,
            method_options=self.method_options,
        )

    def check(self) -> None:
        if self.runs < 1:
            raise SlamError(f"--runs must be >= 1, got {self.runs}")
        self.experiment().check()
        if self.workers < 0:
            raise SlamError(f"--workers must be >= 0, got {self.workers}")


def read_points(path: Path) -> np.ndarray:
    """Points (n, 2) from an ``x,y`` CSV file (:class:`MapFileError` naming the file)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MapFileError(f"{path}: not a text file") from exc
    return parse_points_csv(text, str(path))


def world_config(
    map_file: Path | None = None,
    waypoints_file: Path | None = None,
    route_waypoints: int | None = None,
    density_per_km2: float = DEFAULT_DENSITY_PER_KM2,
    map_seed: int = DEFAULT_MAP_SEED,
) -> ex.WorldConfig:
    """The world of the files: the route from ``waypoints_file``, else from ``FILE_wp.csv``
    next to a ``map_file`` named ``FILE_lm.csv``, else Bailey's; the landmarks from
    ``map_file``, else generated."""
    waypoints = None
    if waypoints_file is not None:
        waypoints = read_points(waypoints_file)
    elif map_file is not None and map_file.name.endswith("_lm.csv"):
        sibling = map_file.with_name(map_file.name[: -len("_lm.csv")] + "_wp.csv")
        waypoints = read_points(sibling) if sibling.is_file() else None
    landmarks = read_points(map_file) if map_file is not None else None
    return ex.WorldConfig(
        landmarks=landmarks, map_source=str(map_file), waypoints=waypoints,
        route_waypoints=route_waypoints, density_per_km2=density_per_km2, map_seed=map_seed,
    )


SENSOR_DIR = Path(__file__).resolve().parent / "configs" / "sensors"


def read_sensor(name: str) -> CameraSensor:
    """The camera of a sensor file: ``NAME`` (``hil/configs/sensors/NAME.toml``, shipped) or a
    path to a ``.toml`` file with a ``[camera]`` table (:class:`SlamError` naming the file)."""
    path = Path(name) if name.endswith(".toml") else SENSOR_DIR / f"{name}.toml"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        known = ", ".join(sorted(p.stem for p in SENSOR_DIR.glob("*.toml")))
        raise SlamError(f"--sensor {name}: cannot read {path} (shipped: {known})") from exc
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SlamError(f"{path}: not a TOML sensor file: {exc}") from exc
    table = data.get("camera")
    if not isinstance(table, dict):
        raise SlamError(f"{path}: no [camera] table")
    return camera_from_mapping(table, str(path))


def _world(cfg: PaperConfig) -> World:
    world = ex.build_world(
        world_config(
            cfg.map_file, cfg.waypoints_file, cfg.route_waypoints, cfg.density_per_km2,
            cfg.map_seed,
        )
    )
    if cfg.sensor is None:
        return world
    cam = read_sensor(cfg.sensor)
    return dataclasses.replace(
        world, camera=cam,
        visibility=visibility_stats(world.landmarks, world.route, world.vehicle, cam),
        description=f"{world.description}; sensor {cam.name}: {cam.max_range_m:g} m, "
        f"{math.degrees(2 * cam.half_fov_rad):g} deg view on a head sweeping "
        f"+-{math.degrees(cam.pan_limit_rad):g} deg at {math.degrees(cam.pan_speed_radps):g} "
        "deg/s",
    )


def camera_table(results: list[RunResult]) -> dict[str, dict[str, dict[str, float]]]:
    """Per noise and method, the camera experiment's figures over its runs: observations,
    false pairings, false new, discarded (totals and per observation), duplicates at the end
    per run, mean NEES, NIS / dof, decisions, time per decision (ms), and the fraction of
    decisions with observations that ran the method itself (no fallback)."""
    cells: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        cells.setdefault((r.noise, r.method), []).append(r)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for (noise, method), runs in sorted(cells.items()):
        tot = {k: sum(r.totals()[k] for r in runs) for k in OUTCOMES}
        obs = sum(tot.values())
        dec = sum(r.counts.get("decisions", 0) for r in runs)
        with_obs = sum(r.counts.get("decisions_with_observations", 0) for r in runs)
        own = sum(r.counts.get("decisions_own_method", 0) for r in runs)
        # time per decision that had observations (a decision's figures are at its last scan)
        times = np.concatenate([r.assoc_time_s[r.outcomes.sum(axis=1) > 0] for r in runs])
        upd = sum(r.counts.get("update_time_us", 0) for r in runs) / 1e3
        dof = sum(r.nis_dof for r in runs)
        out.setdefault(noise, {})[method] = {
            "runs": len(runs), "failed": sum(r.failure is not None for r in runs),
            "observations": obs, "fp": tot["fp"], "false_new": tot["false_new"],
            "discarded": tot["discarded"],
            "grouped_wrong": sum(r.counts.get("window_grouped_wrong", 0) for r in runs),
            "fp_rate": tot["fp"] / obs if obs else math.nan,
            "false_new_rate": tot["false_new"] / obs if obs else math.nan,
            "duplicates_per_run": float(np.mean([r.duplicates for r in runs])),
            "nees_mean": float(np.nanmean(np.concatenate([r.nees for r in runs]))),
            "nis_per_dof": sum(r.nis_sum for r in runs) / dof if dof else math.nan,
            "decisions": dec, "decisions_with_observations": with_obs,
            "own_method_fraction": own / with_obs if with_obs else math.nan,
            "time_per_decision_ms": 1e3 * float(times.mean()) if times.size else math.nan,
            "update_ms_per_decision": upd / dec if dec and upd else 0.0,
        }
    return out


def _pct(v: float) -> str:
    return "-" if math.isnan(v) else f"{100 * v:.1f} %"


def camera_markdown(table: dict[str, dict[str, dict[str, float]]]) -> list[str]:
    lines = [
        "", "## Camera sensor: per scan and windowed association", "",
        f"`NAME+window`: windows of {ex.CAMERA_WINDOW.points} distinct points, stochastic "
        "cloning; `NAME+odometry`: the same windows with odometry compensation; landmark "
        "management on for every method. FP / false new per observation; own = decisions "
        "with an individually compatible pair that ran the method itself (no fallback); "
        "time = association per decision with observations (+ the window's update, per "
        "decision); grouped wrong: observations a window grouped with another landmark's "
        "(counted in FP).", "",
        "| noise | method | obs | FP (grouped wrong) | FP rate | false new | disc | dup / run | "
        "NEES mean | NIS / dof | decisions | own | ms / decision (+ update) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for noise, rows in table.items():
        for method, c in rows.items():
            lines.append(
                f"| {noise} | {method} | {c['observations']:.0f} | {c['fp']:.0f} "
                f"({c['grouped_wrong']:.0f}) | "
                f"{100 * c['fp_rate']:.2f} % | {c['false_new']:.0f} | {c['discarded']:.0f} | "
                f"{c['duplicates_per_run']:.2f} | {c['nees_mean']:.2f} | "
                f"{c['nis_per_dof']:.2f} | {c['decisions']:.0f} | "
                f"{_pct(c['own_method_fraction'])} | {c['time_per_decision_ms']:.2f} "
                f"(+{c['update_ms_per_decision']:.2f}) |"
            )
    return lines


def run_task_one_thread(
    world: World,
    noise: str,
    run_index: int,
    method: str,
    seed: int,
    options: dict[str, Any] | None = None,
) -> RunResult:
    """:func:`slam.evaluation.experiment.run_task` with BLAS on one thread whatever the
    worker's environment: the same numbers on any worker, and no oversubscription of the
    cores by BLAS threads."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return ex.run_task(world, noise, run_index, method, seed, options)


@dataclass(frozen=True)
class Parallelism:
    """What the tasks ran on, measured: ``task_threads`` = the threads that ran tasks (the sum
    of the Dask workers' reported ``nthreads``, 1 in this process); ``cores_available`` = the
    cores this process may use (``os.sched_getaffinity``); ``where`` says which."""

    task_threads: int
    cores_available: int
    where: str  # e.g. "in this process", "on 2 local Dask worker process(es)"
    local: bool  # the task threads share this machine's cores

    @property
    def parallel(self) -> int:
        """How many tasks could run at once: the threads, at most the cores when local."""
        return min(self.task_threads, self.cores_available) if self.local else self.task_threads


def cores_available() -> int:
    """The cores this process may run on (its CPU affinity), else ``os.cpu_count()``."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on every platform
        return os.cpu_count() or 1


@dataclass
class PaperResult:
    config: PaperConfig
    world: World
    summaries: dict[tuple[str, str], MethodSummary]
    example_runs: dict[tuple[str, str], RunResult]  # run 0 of each (noise, method)
    failures: list[str]
    wall_time_s: float
    cpu_time_s: float
    parallelism: Parallelism
    #: the camera experiment's table (:func:`camera_table`; None without ``--sensor``)
    camera: dict[str, dict[str, dict[str, float]]] | None = None


Progress = Callable[[Iterable[Any], int], Iterable[Any]]


def _run_local(
    world: World, cfg: PaperConfig, progress: Progress
) -> tuple[list[RunResult], Parallelism]:
    tasks = cfg.experiment().tasks()
    gen = (
        run_task_one_thread(
            world, t.noise, t.run_index, t.method, cfg.seed, cfg.method_options.get(t.method)
        )
        for t in tasks
    )
    used = Parallelism(1, cores_available(), "in this process", local=True)
    return list(progress(gen, len(tasks))), used


def _run_dask(
    world: World, cfg: PaperConfig, progress: Progress
) -> tuple[list[RunResult], Parallelism]:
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
        workers = client.scheduler_info().get("workers", {})
        threads = sum(int(w.get("nthreads", 0)) for w in workers.values())
        where = (
            f"on {len(workers)} Dask worker(s) of {cfg.scheduler}"
            if cfg.scheduler
            else f"on {len(workers)} local Dask worker process(es)"
        )
        used = Parallelism(max(threads, 1), cores_available(), where, local=not cfg.scheduler)
        world_f = client.scatter(world, broadcast=True)
        futures = [
            client.submit(
                run_task_one_thread, world_f, t.noise, t.run_index, t.method, cfg.seed,
                cfg.method_options.get(t.method), pure=False,
            )
            for t in cfg.experiment().tasks()
        ]
        out = [f.result() for f in progress(as_completed(futures), len(futures))]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return out, used


def tqdm_progress(items: Iterable[Any], total: int) -> Iterable[Any]:
    from tqdm import tqdm

    return tqdm(items, total=total, file=sys.stderr, unit="run", desc="hil eval paper")


def run_paper(cfg: PaperConfig, progress: Progress = tqdm_progress) -> PaperResult:
    """Run the whole experiment and summarise it (no files written)."""
    cfg.check()
    world = _world(cfg)
    t0 = time.perf_counter()
    c0 = time.process_time()
    runner = _run_local if cfg.workers == 0 and not cfg.scheduler else _run_dask
    results, used = runner(world, cfg, progress)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    agg = ex.aggregate(cfg.experiment(), world, results)
    return PaperResult(
        cfg, world, agg.summaries, agg.example_runs, agg.failures, wall, cpu, used,
        camera_table(list(results)) if cfg.sensor is not None else None,
    )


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
        "parallelism": {
            "task_threads": res.parallelism.task_threads,
            "cores_available": res.parallelism.cores_available,
            "where": res.parallelism.where,
        },
        "runs_cpu_time_s": sum(s.cpu_time_s_total for s in res.summaries.values()),
        "driver_cpu_time_s": res.cpu_time_s,
        "sensor": cfg.sensor,
        "camera": res.camera,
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
        f"- Wall time {res.wall_time_s:.1f} s; the tasks ran {res.parallelism.where} "
        f"({res.parallelism.task_threads} thread(s)).",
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
    par = res.parallelism
    lines += [
        "",
        f"CPU time of all runs: {total_cpu:.0f} s. Measured: the tasks ran on "
        f"{par.task_threads} thread(s) {par.where}; this process may use "
        f"{par.cores_available} core(s) (os.sched_getaffinity). With {par.parallel} task(s) at "
        f"a time on fully available cores that is {total_cpu / par.parallel:.0f} s of wall "
        f"time; the measured wall time was {res.wall_time_s:.0f} s (it depends on what else "
        "ran).",
    ]
    if res.camera is not None:
        lines += camera_markdown(res.camera)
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
