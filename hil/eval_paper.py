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
from typing import Any, cast

import numpy as np

from hil.dask_local import FALLBACK, LocalClusterError
from slam.association.scoring import OUTCOMES
from slam.ekf import DEFAULT_JACOBIANS, JACOBIAN_POLICIES, JacobianPolicy
from slam.errors import MapFileError, SlamError
from slam.evaluation import MethodSummary, RunResult, nees_bounds
from slam.evaluation import experiment as ex
from slam.evaluation.consistency import PAIR_NIS_HIGH
from slam.evaluation.experiment import (
    DEFAULT_BLIND_S,
    DEFAULT_DENSITY_PER_KM2,
    DEFAULT_MAP_SEED,
    STRESS_DENSITY_PER_KM2,
    Cell,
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
    "output_names",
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
    filters: tuple[str, ...] = JACOBIAN_POLICIES
    scenario: str = "paper"
    blind_s: float = DEFAULT_BLIND_S
    filter_noise_scale: tuple[float, float] = (1.0, 1.0)
    #: ``--sensor``: a sensor file (``NAME`` of ``hil/configs/sensors/NAME.toml``, or a path)
    sensor: str | None = None

    def experiment(self) -> ex.ExperimentConfig:
        return ex.ExperimentConfig(
            runs=self.runs, noises=self.noises, methods=self.methods, seed=self.seed,
            method_options=self.method_options, filters=self.filters,
            filter_noise_scale=self.filter_noise_scale,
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
    scenario: str = "paper",
    blind_s: float = DEFAULT_BLIND_S,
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
        scenario=scenario, blind_s=blind_s,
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
            cfg.map_seed, cfg.scenario, cfg.blind_s,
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
        # the library's default filter under the method's name, another as "method (filter)"
        name = r.method if r.jacobians == DEFAULT_JACOBIANS else f"{r.method} ({r.jacobians})"
        cells.setdefault((r.noise, name), []).append(r)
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
        dof = sum(int(np.sum(r.nis_dof)) for r in runs)
        nis_sum = sum(float(np.sum(r.nis[r.nis_dof > 0])) for r in runs)
        out.setdefault(noise, {})[method] = {
            "runs": len(runs), "failed": sum(r.failure is not None for r in runs),
            "observations": obs, "fp": tot["fp"], "false_new": tot["false_new"],
            "discarded": tot["discarded"],
            "grouped_wrong": sum(r.counts.get("window_grouped_wrong", 0) for r in runs),
            "fp_rate": tot["fp"] / obs if obs else math.nan,
            "false_new_rate": tot["false_new"] / obs if obs else math.nan,
            "duplicates_per_run": float(np.mean([r.duplicates for r in runs])),
            "nees_mean": float(np.nanmean(np.concatenate([r.nees for r in runs]))),
            "nis_per_dof": nis_sum / dof if dof else math.nan,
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
    jacobians: JacobianPolicy | None = None,
    filter_noise_scale: tuple[float, float] = (1.0, 1.0),
) -> RunResult:
    """:func:`slam.evaluation.experiment.run_task` with BLAS on one thread whatever the
    worker's environment: the same numbers on any worker, and no oversubscription of the
    cores by BLAS threads."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return ex.run_task(
            world, noise, run_index, method, seed, options, jacobians, filter_noise_scale
        )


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
    summaries: dict[Cell, MethodSummary]  # per (filter, noise, method)
    example_runs: dict[Cell, RunResult]  # run 0 of each (filter, noise, method)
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
            world, t.noise, t.run_index, t.method, cfg.seed, cfg.method_options.get(t.method),
            _policy(t.filter), cfg.filter_noise_scale,
        )
        for t in tasks
    )
    used = Parallelism(1, cores_available(), "in this process", local=True)
    return list(progress(gen, len(tasks))), used


def _run_dask(
    world: World, cfg: PaperConfig, progress: Progress
) -> tuple[list[RunResult], Parallelism]:
    from distributed import Client, as_completed

    from hil.dask_local import local_cluster

    dlog = logging.getLogger("distributed")
    if logging.getLogger().getEffectiveLevel() > logging.INFO:
        dlog.setLevel(logging.WARNING)  # the scheduler's INFO chatter only with -v
    if cfg.scheduler:
        client = Client(cfg.scheduler)
        cluster = None
    else:
        cluster = local_cluster(cfg.workers, silence_logs=logging.ERROR)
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
                cfg.method_options.get(t.method), _policy(t.filter), cfg.filter_noise_scale,
                pure=False,
            )
            for t in cfg.experiment().tasks()
        ]
        out = [f.result() for f in progress(as_completed(futures), len(futures))]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return out, used


def _policy(name: str) -> JacobianPolicy:
    if name not in JACOBIAN_POLICIES:
        raise SlamError(f"unknown filter {name!r} (known: {', '.join(JACOBIAN_POLICIES)})")
    return cast(JacobianPolicy, name)


def tqdm_progress(items: Iterable[Any], total: int) -> Iterable[Any]:
    from tqdm import tqdm

    return tqdm(items, total=total, file=sys.stderr, unit="run", desc="hil eval paper")


def run_paper(cfg: PaperConfig, progress: Progress = tqdm_progress) -> PaperResult:
    """Run the whole experiment and summarise it (no files written)."""
    cfg.check()
    world = _world(cfg)
    t0 = time.perf_counter()
    c0 = time.process_time()
    if cfg.workers == 0 and not cfg.scheduler:
        results, used = _run_local(world, cfg, progress)
    else:
        try:
            results, used = _run_dask(world, cfg, progress)
        except LocalClusterError as exc:  # no worker processes here: one process
            log.warning("%s; %s", exc, FALLBACK)
            results, used = _run_local(world, cfg, progress)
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


def output_names(noises: Sequence[str], filters: Sequence[str]) -> list[str]:
    """The files :func:`write_outputs` writes for these noise levels and filters."""
    names = ["results.json", "report.md"]
    for f in filters:
        names += [f"nees_{f}_{n}.png" for n in noises]
        names += [f"nis_{f}_{n}.png" for n in noises]
        names.append(f"map_{f}.png")
    if len(filters) > 1:
        names.append("nees_filters.png")
    names.append("map_lm.csv")
    return names


def time_windows(world: World) -> list[tuple[float, float, str]]:
    """The report's time windows (start, end, label), in route time: the paper's (the first
    30 s, to 100 s, to 208 s, and back near the start), or around the blind-loop's blind
    stretch and re-entry."""
    end = world.visibility.counts.size * world.vehicle.observe_dt_s
    if world.blind is None:
        cuts = [(0.0, 30.0, ""), (30.0, 100.0, ""), (100.0, 208.0, ""),
                (208.0, end, " (back near the start)")]
    else:
        b = world.blind
        cuts = [(0.0, 30.0, ""), (30.0, b.start_s, ""), (b.start_s, b.reentry_s, " (blind)"),
                (b.reentry_s, b.reentry_s + 10.0, " (re-entry)"), (b.reentry_s + 10.0, end, "")]
    out = []
    for lo, hi, note in cuts:
        hi = min(hi, end)
        if hi > lo:
            out.append((lo, hi, f"{lo:.0f}-{hi:.0f} s{note}"))
    return out


def window_table(s: MethodSummary, lo: float, hi: float, dt_scan: float,
                 windows: list[tuple[float, float, str]]) -> list[tuple[float, float]]:
    """(inside fraction, median) of the run-averaged NEES in each window."""
    t = dt_scan * np.arange(1, s.mean_nees.size + 1)
    out = []
    for a, b, _ in windows:
        m = s.mean_nees[(t > a) & (t <= b + 1e-9)]
        m = m[~np.isnan(m)]
        if m.size == 0:
            out.append((math.nan, math.nan))
        else:
            out.append((float(np.mean((m >= lo) & (m <= hi))), float(np.median(m))))
    return out


def results_dict(res: PaperResult) -> dict[str, Any]:
    cfg, world = res.config, res.world
    lo, hi = nees_bounds(cfg.runs)
    dt_scan = world.vehicle.observe_dt_s
    windows = time_windows(world)
    blind = world.blind
    return {
        "config": {
            "runs": cfg.runs,
            "noises": list(cfg.noises),
            "methods": list(cfg.methods),
            "filters": list(cfg.filters),
            "scenario": cfg.scenario,
            "blind_s": cfg.blind_s if cfg.scenario == "blind-loop" else None,
            "filter_noise_scale": list(cfg.filter_noise_scale),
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
            "blind": None if blind is None else blind.__dict__,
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
        "results": {
            f"{f}/{n}/{m}": {
                **s.to_dict(),
                "time_windows": [
                    {"label": w[2], "start_s": w[0], "end_s": w[1], "inside": a, "median": b}
                    for w, (a, b) in zip(windows, window_table(s, lo, hi, dt_scan, windows))
                ],
            }
            for (f, n, m), s in res.summaries.items()
        },
        "failures": res.failures,
        "wall_time_s": res.wall_time_s,
        "parallelism": {
            "task_threads": res.parallelism.task_threads,
            "cores_available": res.parallelism.cores_available,
            "where": res.parallelism.where,
        },
        "runs_cpu_time_s": sum(s.cpu_time_s_total for s in res.summaries.values()),
        "cpu_time_s_per_filter": {
            f: sum(s.cpu_time_s_total for (g, _, _), s in res.summaries.items() if g == f)
            for f in cfg.filters
        },
        "driver_cpu_time_s": res.cpu_time_s,
        "sensor": cfg.sensor,
        "camera": res.camera,
    }


def nis_warnings(res: PaperResult) -> list[str]:
    """One line per cell whose NIS (no truth used) says the filter is not consistent."""
    out = []
    for (f, n, m), s in res.summaries.items():
        v = s.nis_verdict
        if v is not None and v.warning is not None:
            out.append(f"{f}/{n}/{m}: {v.warning}")
    return out


def report_markdown(res: PaperResult) -> str:
    cfg, world = res.config, res.world
    lo, hi = nees_bounds(cfg.runs)
    v = world.visibility
    dt_scan = world.vehicle.observe_dt_s
    lines = [
        "# The paper's experiment: NEES consistency of data association methods",
        "",
        f"- {cfg.runs} Monte Carlo runs per noise level, seed {cfg.seed}; methods: "
        f"{', '.join(cfg.methods)}; filters: {', '.join(cfg.filters)}; every method and filter "
        "sees the same truth in run i (paired).",
        f"- Scenario {cfg.scenario}: {world.description}; route {world.route.length_m():.0f} m, "
        f"{world.route.n_steps} control steps of {world.vehicle.control_dt_s} s, "
        f"{v.counts.size} scans every {world.vehicle.observe_dt_s:g} s.",
        f"- Landmarks visible per scan: min {v.min}, mean {v.mean:.1f}, max {v.max} "
        f"({100 * v.fraction_between(8, 20):.1f} % of scans with 8 to 20).",
        f"- Pose NEES averaged over the N = {cfg.runs} runs at each scan step; 95 % bounds "
        f"chi2.ppf([0.025, 0.975], {3 * cfg.runs}) / {cfg.runs} = [{lo:.4f}, {hi:.4f}].",
        "- Filters: `standard` linearises at the estimate; `fej` is the First-Estimates-"
        "Jacobian EKF (docs/slam.md). `NAME+ideal` (the Jacobians at the truth) runs under "
        "`standard` only.",
        "- *Above* the bounds = optimistic (over-confident), *below* = conservative: the "
        "standard meanings. The paper uses these two words the other way round.",
        f"- Wall time {res.wall_time_s:.1f} s; the tasks ran {res.parallelism.where} "
        f"({res.parallelism.task_threads} thread(s)).",
    ]
    if cfg.filter_noise_scale != (1.0, 1.0):
        a, b = cfg.filter_noise_scale
        lines.append(f"- The filters assume {a:g} Q and {b:g} R (the truth: Q and R).")
    warnings = nis_warnings(res)
    lines += ["", "## Warnings from the NIS (no truth used)", ""]
    lines += [f"- {w}" for w in warnings] or ["- none: every cell's NIS is consistent"]
    lines += [
        "",
        "## NEES: fraction of steps inside / above / below the bounds",
        "",
        "vs known: the inside fraction minus `known`'s in the same filter and noise level "
        "(points).",
        "",
        "| filter | noise | method | inside | above (optimistic) | below (conservative) "
        "| median NEES | vs known | failed runs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (f, n, m), s in res.summaries.items():
        fr = s.fractions
        known = res.summaries.get((f, n, "known"))
        vs = "" if known is None else f"{100 * (fr.inside - known.fractions.inside):+.1f}"
        lines.append(
            f"| {f} | {n} | {m} | {fr.inside:.3f} | {fr.above:.3f} | {fr.below:.3f} "
            f"| {_fmt(s.median_nees, 2)} | {vs} | {s.n_failed} |"
        )
    windows = time_windows(world)
    lines += [
        "",
        "## NEES over time windows: inside fraction / median",
        "",
        "| filter | noise | method | " + " | ".join(w[2] for w in windows) + " |",
        "|---|---|---|" + "---|" * len(windows),
    ]
    for (f, n, m), s in res.summaries.items():
        cells = window_table(s, lo, hi, dt_scan, windows)
        lines.append(
            f"| {f} | {n} | {m} | "
            + " | ".join(f"{_fmt(a, 2)} / {_fmt(b, 1)}" for a, b in cells) + " |"
        )
    lines += [
        "",
        "## NIS: consistency without the truth",
        "",
        "Joint NIS of every update (2k degrees of freedom for k pairings). NIS/dof: all updates "
        "of all runs (consistent: 1 for `known`; 0.953 for gated pairings, a chi-square "
        "truncated at chi2(2, 0.99)). MC inside: fraction of the scan steps whose NIS summed "
        f"over the runs is inside its 95 % bounds. Windows: each run's "
        f"{_first(res).nis_window_s:g} s windows inside / above / below their bounds (2.5 % "
        "above and below expected). Pairings: each pairing's own NIS, its mean (2 or 1.907 "
        f"gated), the fraction above chi2(2, 0.975) = {PAIR_NIS_HIGH:.2f} (0.025, or 0.015 "
        "gated), above the pairing gate chi2(2, 0.99) and above the new-landmark gate "
        "chi2(2, 0.999) (for `known`, whose pairings are all the true matches: 0.01 and "
        "0.001 of a consistent filter).",
        "",
        "| filter | noise | method | NIS/dof (consistent) | MC inside | windows in / above / below "
        "| pairing NIS mean | > 97.5 % | > gate | > new gate | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (f, n, m), s in res.summaries.items():
        vd = s.nis_verdict
        if vd is None:
            continue
        mc = s.mc_nis_fractions()
        lines.append(
            f"| {f} | {n} | {m} | {_fmt(vd.per_dof)} ({vd.expected:.3f}) | {_fmt(mc.inside, 2)} "
            f"| {_fmt(vd.windows_inside, 2)} / {_fmt(vd.windows_above, 2)} / "
            f"{_fmt(vd.windows_below, 2)} | {_fmt(s.pair_nis_mean, 2)} "
            f"| {_fmt(s.pair_nis_high, 4)} | {_fmt(s.pair_over_gate, 4)} "
            f"| {_fmt(s.pair_over_augment, 5)} | {vd.verdict} |"
        )
    lines += [
        "",
        "## Association, per observation (rates) and per scan",
        "",
        "TP right landmark; FP wrong landmark (or a landmark for a new one); false new = a "
        "mapped landmark added again (duplicate); discarded = between the gates; TN = new and "
        "added. Right scans: every observation TP or TN.",
        "",
        "| filter | noise | method | observations | TP | FP | false new | discarded | TN "
        "| right scans | duplicates at end |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (f, n, m), s in res.summaries.items():
        lines.append(
            f"| {f} | {n} | {m} | {s.observations} | {s.rate('tp'):.4f} | {s.rate('fp'):.4f} "
            f"| {s.rate('false_new'):.4f} | {s.rate('discarded'):.4f} | {s.rate('tn'):.4f} "
            f"| {s.right_scan_fraction:.3f} | {s.duplicates_mean:.2f} |"
        )
    if world.blind is not None:
        bw = world.blind
        lines += [
            "",
            f"## Re-entry after the blind stretch ({bw.start_s:.1f}-{bw.reentry_s:.1f} s)",
            "",
            "Pose error at the re-entry (median / 90th percentile over the runs); FP and false "
            "new per run in the 20 s after it; runs with a wrong pairing there; recovery: the "
            "time after the re-entry from which the run-averaged NEES stays inside the bounds "
            "for 5 s ('never': not before the end); median NEES in the 10 s before the blind "
            "stretch and in the last 10 s.",
            "",
            "| filter | noise | method | position error (m) | heading error (deg) | FP per run "
            "| false new per run | runs with FP | recovery (s) | NEES before / end "
            "| duplicates | map error (m) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for (f, n, m), s in res.summaries.items():
            r = s.reentry
            if r is None:
                continue
            rec = "never" if r.recovery_s is None else f"{r.recovery_s:.1f}"
            lines.append(
                f"| {f} | {n} | {m} | {_fmt(r.position_error_median_m, 1)} / "
                f"{_fmt(r.position_error_p90_m, 1)} | {_fmt(r.heading_error_median_deg, 1)} / "
                f"{_fmt(r.heading_error_p90_deg, 1)} | {r.fp_per_run:.1f} "
                f"| {r.false_new_per_run:.1f} | {r.runs_with_fp} of {s.n_runs} | {rec} "
                f"| {_fmt(r.median_nees_before, 1)} / {_fmt(r.median_nees_end, 1)} "
                f"| {s.duplicates_mean:.1f} | {s.map_error_mean_m:.2f} |"
            )
    lines += [
        "",
        "## Accuracy",
        "",
        "| filter | noise | method | position RMSE (m) | heading RMSE (deg) | mean map error (m) |",
        "|---|---|---|---|---|---|",
    ]
    for (f, n, m), s in res.summaries.items():
        lines.append(
            f"| {f} | {n} | {m} | {s.position_rmse_m:.3f} | {s.heading_rmse_deg:.3f} "
            f"| {s.map_error_mean_m:.3f} |"
        )
    lines += [
        "",
        "## Time per scan of associate() (measured, not reproducible bit for bit)",
        "",
        "| filter | noise | method | mean (ms) | median (ms) | p95 (ms) | CPU of all runs (s) "
        "| fallbacks |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (f, n, m), s in res.summaries.items():
        fb = ", ".join(f"{k}: {v}" for k, v in sorted(s.fallbacks.items())) or "-"
        lines.append(
            f"| {f} | {n} | {m} | {s.time_per_scan_ms_mean:.3f} "
            f"| {s.time_per_scan_ms_median:.3f} | {s.time_per_scan_ms_p95:.3f} "
            f"| {s.cpu_time_s_total:.1f} | {fb} |"
        )
    total_cpu = sum(s.cpu_time_s_total for s in res.summaries.values())
    par = res.parallelism
    per_filter = ", ".join(
        f"{f} {sum(s.cpu_time_s_total for (g, _, _), s in res.summaries.items() if g == f):.0f} s"
        for f in cfg.filters
    )
    lines += [
        "",
        f"CPU time of all runs: {total_cpu:.0f} s ({per_filter}). Measured: the tasks ran on "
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
        "Plots: `nees_<filter>_<noise>.png` (NEES per step, log scale, bounds dashed), "
        "`nis_<filter>_<noise>.png` (NIS per dof summed over the runs, with its bounds), "
        "`map_<filter>.png` (run 0: estimated map and path against the truth)"
        + (", `nees_filters.png` (the filters side by side)" if len(cfg.filters) > 1 else "")
        + ". Every number: `results.json`.",
        "",
    ]
    return "\n".join(lines)


def _first(res: PaperResult) -> MethodSummary:
    return next(iter(res.summaries.values()))


def write_outputs(res: PaperResult, out_dir: Path) -> list[Path]:
    """Write the files of :func:`output_names`."""
    from hil import plots

    cfg = res.config
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    p = out_dir / "results.json"
    p.write_text(json.dumps(_finite(results_dict(res)), indent=1, allow_nan=False))
    written.append(p)
    p = out_dir / "report.md"
    p.write_text(report_markdown(res), encoding="utf-8")
    written.append(p)
    lo, hi = nees_bounds(cfg.runs)
    dt_scan = res.world.vehicle.observe_dt_s
    blind = res.world.blind
    marks = None if blind is None else (blind.start_s, blind.reentry_s)
    map_noise = "high" if "high" in cfg.noises else cfg.noises[0]
    for f in cfg.filters:
        methods = [m for g, m in cfg.experiment().cells() if g == f]
        for n in cfg.noises:
            curves = {m: res.summaries[(f, n, m)].mean_nees for m in methods}
            p = out_dir / f"nees_{f}_{n}.png"
            plots.plot_nees(curves, lo, hi, dt_scan, f"{f} filter, {n} noise, N = {cfg.runs}",
                            p, marks=marks)
            written.append(p)
            p = out_dir / f"nis_{f}_{n}.png"
            plots.plot_nis(
                {m: res.summaries[(f, n, m)] for m in methods}, dt_scan,
                f"{f} filter, {n} noise, N = {cfg.runs}", p, marks=marks,
            )
            written.append(p)
        p = out_dir / f"map_{f}.png"
        plots.plot_maps(
            {m: res.example_runs[(f, map_noise, m)] for m in methods},
            res.world.landmarks,
            res.world.route.poses,
            f"{f} filter, run 0, {map_noise} noise",
            p,
        )
        written.append(p)
    if len(cfg.filters) > 1:
        p = out_dir / "nees_filters.png"
        plots.plot_nees_filters(
            {(f, n, m): s.mean_nees for (f, n, m), s in res.summaries.items()},
            cfg.noises, lo, hi, dt_scan, f"N = {cfg.runs}", p, marks=marks,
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
