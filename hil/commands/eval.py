"""``hil eval paper``: the paper's Monte Carlo experiment on Dask, with report and plots;
``hil eval run``: one run of it to MCAP (:mod:`hil.eval_run`); ``hil eval calibrate``: the
noise scales that make one run's innovations consistent."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
from pathlib import Path
from typing import Any

from hil.argtypes import UsageError, finite_float, non_negative_int, positive_int
from hil.outputs import add_force_argument, check_output_dir, staged_directory
from slam.policy import DEFAULT_JACOBIANS, JACOBIAN_POLICIES

#: default of --connect-timeout-s: a scheduler on the LAN answers in milliseconds; this bounds
#: the wait on an address where nothing (or something that is not a scheduler) listens
CONNECT_TIMEOUT_S = 5.0


def paper_output_names(
    noises: tuple[str, ...], filters: tuple[str, ...] = ("standard", "fej")
) -> list[str]:
    """The files :func:`hil.eval_paper.write_outputs` writes into the output directory."""
    from hil.eval_paper import output_names

    return output_names(noises, filters)


def read_noise_config(path: Path) -> tuple[float, float]:
    """``(control_cov_scale, sensor_cov_scale)`` from the ``[filter_noise]`` table of a TOML or
    JSON file (what ``hil eval calibrate -o`` writes); a missing key is 1."""
    from hil.config import ConfigFileError, load_config

    table = load_config(path).get("filter_noise")
    if not isinstance(table, dict):
        raise ConfigFileError(f"{path}: no [filter_noise] table")
    unknown = sorted(set(table) - {"control_cov_scale", "sensor_cov_scale"})
    if unknown:
        raise ConfigFileError(f"{path}: unknown key {unknown[0]!r} in [filter_noise] "
                              "(known: control_cov_scale, sensor_cov_scale)")
    out = []
    for key in ("control_cov_scale", "sensor_cov_scale"):
        v = table.get(key, 1.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
            math.isfinite(v) and v > 0
        ):
            raise ConfigFileError(f"{path}: filter_noise.{key} must be a number > 0, got {v!r}")
        out.append(float(v))
    return out[0], out[1]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("eval", help="evaluate SLAM association methods")
    evsub = p.add_subparsers(dest="eval_command", metavar="SUBCOMMAND", required=True)
    paper = evsub.add_parser(
        "paper",
        help="the LSDA paper's NEES experiment (Monte Carlo on Dask)",
        description="Runs N Monte Carlo EKF-SLAM runs per noise level and method and writes "
        "DIR/report.md, DIR/results.json, DIR/nees_<filter>_<noise>.png, "
        "DIR/nis_<filter>_<noise>.png, DIR/map_<filter>.png, DIR/nees_filters.png (with two "
        "filters) and DIR/map_lm.csv. "
        "Arguments, the scheduler and the output files are checked before the first run; "
        "existing files in DIR are replaced only with --force.",
    )
    paper.add_argument("--runs", type=int, default=50, help="runs per noise level (default 50)")
    paper.add_argument("--noise", default="low,high", help="noise levels (default low,high)")
    paper.add_argument(
        "--methods",
        default="known,nn,jcbb,lsda",
        help="association methods (default known,nn,jcbb,lsda; also lsda-literal; NAME+ideal "
        "runs NAME in the ideal EKF, Jacobians at the truth: a diagnostic)",
    )
    paper.add_argument(
        "--filter",
        default="standard,fej",
        help="Jacobian policies of the filter (default standard,fej: both, on the same runs)",
    )
    paper.add_argument(
        "--scenario",
        default="paper",
        choices=["paper", "blind-loop"],
        help="paper (default): the paper's setting; blind-loop: the route continued round to "
        "its start, the sensor blind for --blind-s seconds before the re-entry",
    )
    paper.add_argument("--blind-s", type=finite_float(above=0.0), default=40.0, metavar="S",
                       help="blind-loop: seconds without observations (default 40)")
    paper.add_argument("--noise-config", type=Path, metavar="FILE",
                       help="TOML with [filter_noise] control_cov_scale, sensor_cov_scale: the "
                       "filters assume those multiples of Q and R (hil eval calibrate -o)")
    paper.add_argument(
        "--map",
        type=Path,
        metavar="FILE",
        help="landmark CSV (x,y); default: a map generated along Bailey's route",
    )
    paper.add_argument(
        "--waypoints",
        type=Path,
        metavar="FILE",
        help="waypoint CSV (x,y); "
        "default: FILE_wp.csv next to --map FILE_lm.csv, else Bailey's route",
    )
    paper.add_argument(
        "--route-waypoints",
        type=positive_int,
        metavar="N",
        help="drive only the first N >= 1 waypoints (a short route)",
    )
    dens = paper.add_mutually_exclusive_group()
    dens.add_argument(
        "--density",
        type=finite_float(above=0.0),
        metavar="PER_KM2",
        help="landmark density of the generated map (default 9000: 8-20 visible)",
    )
    dens.add_argument(
        "--stress",
        action="store_true",
        help="the stress map: density 30000 per km^2, 30 or more visible per scan",
    )
    paper.add_argument("--map-seed", type=non_negative_int, default=1,
                       help="seed of the generated map")
    where = paper.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=non_negative_int,
        default=2,
        help="local Dask worker processes (default 2; 0 = in this process)",
    )
    where.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="use an existing Dask scheduler"
    )
    paper.add_argument("--connect-timeout-s", type=finite_float(above=0.0),
                       default=CONNECT_TIMEOUT_S, metavar="S",
                       help="give up on --scheduler after S seconds "
                       f"(default {CONNECT_TIMEOUT_S:g})")
    paper.add_argument(
        "--sensor", metavar="NAME|FILE.toml", default=None,
        help="a camera on a sweeping head instead of the 30 m sensor: a sensor file "
        "(hil/configs/sensors/NAME.toml, e.g. camera); methods NAME+window / NAME+odometry "
        "associate over windows of poses (docs/results.md, 'The camera sensor')",
    )
    paper.add_argument("--seed", type=non_negative_int, default=0,
                       help="experiment seed (default 0)")
    paper.add_argument("-o", "--out", required=True, type=Path, metavar="DIR")
    add_force_argument(paper)
    paper.set_defaults(func=run_paper_command)
    run = evsub.add_parser(
        "run",
        help="one simulated SLAM run of the paper's experiment to MCAP (+ Foxglove layout)",
        description="One EKF-SLAM run of the paper's point-sensor experiment (its world, noise "
        "levels and seeding) to an MCAP with the estimate, the truth, the map, the "
        "observations and every association decision; the Foxglove layout is written beside "
        "it. (The field simulator, sensor-level logs, is hil simulate.)",
    )
    run.add_argument("--method", default="lsda", help="associator (known, nn, jcbb, lsda, ...)")
    run.add_argument("--noise", default="low", choices=["low", "high"])
    run.add_argument("--run", type=non_negative_int, default=0,
                     help="run index >= 0 (selects the noise draw)")
    run.add_argument("--seed", type=non_negative_int, default=0, help="experiment seed >= 0")
    run.add_argument("--map", default=None, help="landmark CSV (default: the generated map)")
    run.add_argument("--waypoints", type=positive_int, default=None, metavar="N",
                     help="use only the first N >= 1 waypoints")
    run.add_argument("--filter", default=DEFAULT_JACOBIANS, choices=list(JACOBIAN_POLICIES),
                     help=f"Jacobian policy of the filter (default {DEFAULT_JACOBIANS})")
    run.add_argument("-o", "--out", required=True,
                     help="output .mcap file (the Foxglove layout is written beside it)")
    add_force_argument(run)
    run.set_defaults(func=run_run_command)
    from hil.commands.eval_dataset import register_dataset

    register_dataset(evsub)

    cal = evsub.add_parser(
        "calibrate",
        help="noise scales of Q and R from one run's innovations (maximum likelihood)",
        description="Runs one seeded run of the experiment (as hil eval run), then re-runs its "
        "filter with the association decisions held fixed to find the scale factors of Q and "
        "R that maximise the likelihood of the innovations; prints them with 95 % intervals "
        "and writes them as a [filter_noise] table (-o) that --noise-config takes.",
    )
    cal.add_argument("--method", default="known", help="associator of the run (default known)")
    cal.add_argument("--noise", default="low", choices=["low", "high"])
    cal.add_argument("--run", type=non_negative_int, default=0, help="run index (noise draw)")
    cal.add_argument("--seed", type=non_negative_int, default=0, help="experiment seed")
    cal.add_argument("--filter", default=DEFAULT_JACOBIANS, choices=list(JACOBIAN_POLICIES),
                     help=f"Jacobian policy (default {DEFAULT_JACOBIANS})")
    cal.add_argument("--route-waypoints", type=positive_int, metavar="N",
                     help="drive only the first N >= 1 waypoints (a short log)")
    cal.add_argument("--noise-config", type=Path, metavar="FILE",
                     help="start from a [filter_noise] table: the run's filter assumes it")
    cal.add_argument("-o", "--out", type=Path, metavar="FILE.toml",
                     help="write the suggestion as a [filter_noise] table")
    add_force_argument(cal)
    cal.set_defaults(func=run_calibrate_command)


def run_run_command(args: argparse.Namespace) -> int:
    import numpy as np

    from hil.config import ConfigFileError
    from hil.eval_run import LAYOUT, simulate_to_mcap
    from hil.outputs import StagedFiles, check_output

    out = Path(args.out)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    map_file = Path(args.map) if args.map else None
    inputs = [map_file] if map_file is not None else []
    layout = out.with_name(LAYOUT.name)
    for path in (out, layout):
        check_output(path, force=args.force, inputs=inputs)
    with StagedFiles(force=args.force, inputs=inputs) as staged:
        tmp_out, tmp_layout = staged.add(out), staged.add(layout)
        res = simulate_to_mcap(tmp_out, method=args.method, noise=args.noise,
                               run_index=args.run, seed=args.seed, map_file=map_file,
                               route_waypoints=args.waypoints, layout_path=tmp_layout,
                               jacobians=args.filter)
    totals: dict[str, Any] = res.totals()
    nees = res.nees[: res.scans_done]
    print(f"hil eval run: {args.method}/{args.noise} run {args.run} ({args.filter} filter): "
          f"{res.scans_done} scans, "
          f"mean pose NEES {float(np.nanmean(nees)):.2f}, associations {totals}, "
          f"{res.duplicates} duplicate landmarks" + (f", FAILED: {res.failure}" if res.failure
                                                     else ""))
    times_ms = 1e3 * res.assoc_time_s[: res.scans_done]
    if times_ms.size:  # measured, so reported here and kept out of the file
        print(f"hil eval run: association time per scan (measured, not in the file): median "
              f"{float(np.median(times_ms)):.3f} ms, max {float(times_ms.max()):.3f} ms")
    print(f"hil eval run: wrote {out} and {layout} (Foxglove: open the file, then import the "
          "layout)")
    return 0


def run_paper_command(args: argparse.Namespace) -> int:
    from hil import eval_paper as ep
    from slam.sim import NOISE_LEVELS

    if args.stress:
        density = ep.STRESS_DENSITY_PER_KM2
    elif args.density is not None:
        density = args.density
    else:
        density = ep.DEFAULT_DENSITY_PER_KM2
    scale = (1.0, 1.0) if args.noise_config is None else read_noise_config(args.noise_config)
    cfg = ep.PaperConfig(
        runs=args.runs,
        noises=ep.parse_list(args.noise, list(NOISE_LEVELS), "noise level"),
        methods=ep.parse_list(args.methods, what="method"),
        filters=ep.parse_list(args.filter, list(JACOBIAN_POLICIES), "filter"),
        scenario=args.scenario,
        blind_s=args.blind_s,
        filter_noise_scale=scale,
        seed=args.seed,
        map_file=args.map,
        waypoints_file=args.waypoints,
        route_waypoints=args.route_waypoints,
        density_per_km2=density,
        map_seed=args.map_seed,
        workers=0 if args.scheduler else args.workers,
        scheduler=args.scheduler,
        sensor=args.sensor,
    )
    cfg.check()
    inputs = [p for p in (args.map, args.waypoints, args.noise_config) if p is not None]
    check_output_dir(args.out, paper_output_names(cfg.noises, cfg.filters), force=args.force,
                     inputs=inputs)
    if args.scheduler:
        check_scheduler(args.scheduler, args.connect_timeout_s)
    with _connect_timeout(args.connect_timeout_s, dask=bool(args.scheduler or args.workers)):
        res = ep.run_paper(cfg)
    with staged_directory(args.out, force=args.force, inputs=inputs) as stage:
        written = [args.out / p.name for p in ep.write_outputs(res, stage)]
    v = res.world.visibility
    print(f"{res.world.description}; visible per scan min {v.min} mean {v.mean:.1f} max {v.max}")
    for (filt, noise, method), s in res.summaries.items():
        f = s.fractions
        print(
            f"{filt:8s} {noise:4s} {method:12s} NEES inside {f.inside:.3f} above {f.above:.3f} "
            f"below {f.below:.3f}  FP rate {s.rate('fp'):.4f}  "
            f"{s.time_per_scan_ms_mean:.2f} ms/scan"
        )
    for w in ep.nis_warnings(res):
        print(f"warning: {w}")
    print(f"wall time {res.wall_time_s:.1f} s; wrote {', '.join(str(p) for p in written)}")
    sys.stdout.flush()
    return 0


def run_calibrate_command(args: argparse.Namespace) -> int:
    from threadpoolctl import threadpool_limits

    from hil.eval_paper import world_config
    from hil.outputs import StagedFiles, check_output
    from slam.evaluation.consistency import calibrate_noise, replay_innovations
    from slam.evaluation.experiment import ExperimentConfig, build_world, simulate_task
    from slam.evaluation.runner import run_method

    start = (1.0, 1.0) if args.noise_config is None else read_noise_config(args.noise_config)
    ExperimentConfig(runs=1, noises=(args.noise,), methods=(args.method,), seed=args.seed,
                     filters=(args.filter,), filter_noise_scale=start).check()
    inputs = [args.noise_config] if args.noise_config is not None else []
    if args.out is not None:
        check_output(args.out, force=args.force, inputs=inputs)
    world = build_world(world_config(route_waypoints=args.route_waypoints))
    with threadpool_limits(limits=1, user_api="blas"):
        sim, assoc_seed = simulate_task(world, args.noise, args.run, args.seed, start)
        decisions: list[Any] = []
        run = run_method(sim, args.method, seed=assoc_seed, run_index=args.run,
                         jacobians=args.filter,
                         on_scan=lambda k, ekf, scan, result: decisions.append(result))
        if run.failure is not None:
            raise UsageError(f"the run failed, nothing to calibrate from: {run.failure}")
        cal = calibrate_noise(lambda a, b: replay_innovations(
            sim, decisions, jacobians=args.filter, control_cov_scale=a, sensor_cov_scale=b))
    q = start[0] * cal.control_cov_scale
    r = start[1] * cal.sensor_cov_scale
    qi = tuple(start[0] * v for v in cal.control_cov_interval)
    ri = tuple(start[1] * v for v in cal.sensor_cov_interval)
    print(f"hil eval calibrate: {args.method}/{args.noise} run {args.run}, {args.filter} filter, "
          f"{run.scans_done} scans, {cal.dof} innovation degrees of freedom, "
          f"{cal.evaluations} replays")
    print(f"  NIS per dof {cal.nis_per_dof_before:.3f} with the filter's noise "
          f"({start[0]:g} Q, {start[1]:g} R), {cal.nis_per_dof_after:.3f} with the suggestion")
    print(f"  suggested: control_cov_scale = {q:.4g} (95 % [{qi[0]:.4g}, {qi[1]:.4g}]), "
          f"sensor_cov_scale = {r:.4g} (95 % [{ri[0]:.4g}, {ri[1]:.4g}]); "
          f"correlation {cal.correlation:+.2f}")
    text = (
        f"# hil eval calibrate --method {args.method} --noise {args.noise} --run {args.run} "
        f"--filter {args.filter}: maximum likelihood over {cal.dof} innovation degrees of "
        "freedom, the association held fixed\n"
        "[filter_noise]\n"
        f"control_cov_scale = {q:.4g}  # 95 % interval [{qi[0]:.4g}, {qi[1]:.4g}]\n"
        f"sensor_cov_scale = {r:.4g}  # 95 % interval [{ri[0]:.4g}, {ri[1]:.4g}]\n"
    )
    if args.out is not None:
        with StagedFiles(force=args.force, inputs=inputs) as staged:
            staged.add(args.out).write_text(text, encoding="utf-8")
        print(f"  wrote {args.out} (use it with --noise-config)")
    else:
        print(text, end="")
    sys.stdout.flush()
    return 0


def _connect_timeout(timeout_s: float, *, dask: bool) -> Any:
    if not dask:
        return contextlib.nullcontext()
    import dask as dask_mod
    import distributed  # noqa: F401  (loads its config defaults first: see below)

    # dask.config.set removes on exit every key that did not exist on entry: if distributed's
    # defaults were first loaded inside the block, the whole "distributed" section would go
    return dask_mod.config.set({"distributed.comm.timeouts.connect": f"{timeout_s}s"})


async def _identity(address: str, timeout_s: float) -> Any:
    from distributed.comm import connect

    comm = await connect(address, timeout=timeout_s)
    try:
        await comm.write({"op": "identity", "reply": True})
        return await comm.read()
    finally:
        comm.abort()


def check_scheduler(address: str, timeout_s: float) -> None:
    """A Dask scheduler answers at ``address`` within ``timeout_s``, else one clear error.

    Checked before any work: a malformed address, nothing listening, a timeout, or a server
    that answers with something other than a scheduler's identity (garbage there once made
    distributed try to allocate exabytes) are :class:`UsageError`.
    """
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address, strict=True)
        if scheme in ("tcp", "tls"):
            parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise UsageError(f"--scheduler {address!r}: not a scheduler address "
                         f"(expected tcp://HOST:PORT): {exc}") from None
    if scheme == "inproc":  # a scheduler in this process (tests): nothing to probe
        return
    try:
        reply = asyncio.run(asyncio.wait_for(_identity(address, timeout_s), timeout_s * 2))
    except TimeoutError:
        raise UsageError(f"--scheduler {address}: no answer within {timeout_s:g} s") from None
    except OSError as exc:
        raise UsageError(f"--scheduler {address}: cannot connect: {_first_line(exc)}") from None
    except Exception as exc:  # garbage makes the protocol raise MemoryError, ValueError, ...
        raise UsageError(f"--scheduler {address}: the server there does not speak the Dask "
                         f"protocol ({type(exc).__name__}: {_first_line(exc)})") from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise UsageError(f"--scheduler {address}: the server there is not a Dask scheduler")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
