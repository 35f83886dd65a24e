"""``hil eval paper``: the paper's Monte Carlo experiment on Dask, with report and plots."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("eval", help="evaluate SLAM association methods")
    evsub = p.add_subparsers(dest="eval_command", metavar="SUBCOMMAND", required=True)
    paper = evsub.add_parser(
        "paper",
        help="the LSDA paper's NEES experiment (Monte Carlo on Dask)",
        description="Runs N Monte Carlo EKF-SLAM runs per noise level and method and writes "
        "DIR/report.md, DIR/results.json, DIR/nees_<noise>.png, DIR/map.png, DIR/map_lm.csv.",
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
        type=int,
        metavar="N",
        help="drive only the first N waypoints (a short route)",
    )
    dens = paper.add_mutually_exclusive_group()
    dens.add_argument(
        "--density",
        type=float,
        metavar="PER_KM2",
        help="landmark density of the generated map (default 9000: 8-20 visible)",
    )
    dens.add_argument(
        "--stress",
        action="store_true",
        help="the stress map: density 30000 per km^2, 30 or more visible per scan",
    )
    paper.add_argument("--map-seed", type=int, default=1, help="seed of the generated map")
    where = paper.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=2,
        help="local Dask worker processes (default 2; 0 = in this process)",
    )
    where.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="use an existing Dask scheduler"
    )
    paper.add_argument("--seed", type=int, default=0, help="experiment seed (default 0)")
    paper.add_argument("-o", "--out", required=True, type=Path, metavar="DIR")
    paper.set_defaults(func=run_paper_command)


def run_paper_command(args: argparse.Namespace) -> int:
    from hil import eval_paper as ep
    from slam.sim import NOISE_LEVELS

    if args.stress:
        density = ep.STRESS_DENSITY_PER_KM2
    elif args.density is not None:
        density = args.density
    else:
        density = ep.DEFAULT_DENSITY_PER_KM2
    cfg = ep.PaperConfig(
        runs=args.runs,
        noises=ep.parse_list(args.noise, list(NOISE_LEVELS), "noise level"),
        methods=ep.parse_list(args.methods, what="method"),
        seed=args.seed,
        map_file=args.map,
        waypoints_file=args.waypoints,
        route_waypoints=args.route_waypoints,
        density_per_km2=density,
        map_seed=args.map_seed,
        workers=0 if args.scheduler else args.workers,
        scheduler=args.scheduler,
    )
    cfg.check()
    res = ep.run_paper(cfg)
    written = ep.write_outputs(res, args.out)
    v = res.world.visibility
    print(f"{res.world.description}; visible per scan min {v.min} mean {v.mean:.1f} max {v.max}")
    for (noise, method), s in res.summaries.items():
        f = s.fractions
        print(
            f"{noise:4s} {method:12s} NEES inside {f.inside:.3f} above {f.above:.3f} "
            f"below {f.below:.3f}  FP rate {s.rate('fp'):.4f}  "
            f"{s.time_per_scan_ms_mean:.2f} ms/scan"
        )
    print(f"wall time {res.wall_time_s:.1f} s; wrote {', '.join(str(p) for p in written)}")
    sys.stdout.flush()
    return 0
