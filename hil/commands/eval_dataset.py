"""``hil eval dataset mrclam DIR [--robots 1,2] -o OUTDIR``: import, replay with every method
and score a real dataset (:mod:`hil.dataset_eval`, docs/datasets.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hil.argtypes import finite_float, non_negative_int
from hil.outputs import add_force_argument, check_output_dir, staged_directory

#: default of --connect-timeout-s (as hil eval paper)
CONNECT_TIMEOUT_S = 5.0


def register_dataset(evsub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``dataset`` to the subcommands of ``hil eval``."""
    from hil.slam_eval import PER_SCAN_METHODS

    p = evsub.add_parser("dataset", help="score every association method on a real dataset "
                         "(import + replay + report)")
    dsub = p.add_subparsers(dest="dataset_command", metavar="DATASET", required=True)
    m = dsub.add_parser(
        "mrclam", help="UTIAS MRCLAM: each robot, each method, against the barcodes and Vicon",
        description="Imports each robot of an MRCLAM dataset directory (as hil import mrclam), "
        "replays it with each method (as hil replay; ids hidden from all but known), one task "
        "per robot and method on Dask, and writes OUTDIR/report.md, results.json, scores.csv, "
        "the imports, the SLAM outputs and the plots (paths, NEES and NIS over time). Bad "
        "lines are skipped and counted (listed in the report) unless --strict.")
    m.add_argument("directory", type=Path, metavar="DIR", help="the dataset directory")
    m.add_argument("--robots", default="all", metavar="N[,N...]",
                   help="robots to evaluate (default all there)")
    m.add_argument("--methods", default=",".join(PER_SCAN_METHODS), metavar="M[,M...]",
                   help=f"method variants (default {','.join(PER_SCAN_METHODS)})")
    m.add_argument("--duration-s", type=finite_float(above=0.0), default=None, metavar="S",
                   help="only the first S seconds of each robot (the noise model is still "
                   "estimated over the whole recording; default all)")
    m.add_argument("--strict", action="store_true",
                   help="a malformed line stops the evaluation (default: skipped, counted)")
    m.add_argument("--max-range-m", type=finite_float(above=0.0), default=None,
                   help="the sensor's range in m (as hil replay; default none)")
    m.add_argument("--fov-deg", type=finite_float(above=0.0, at_most=360.0), default=None,
                   help="field of view in degrees (as hil replay; with --max-range-m)")
    m.add_argument("--manage", action="store_true", help="landmark management (as hil replay)")
    where = m.add_mutually_exclusive_group()
    where.add_argument("--workers", type=non_negative_int, default=2, metavar="N",
                       help="local Dask worker processes (default 2; 0 = in this process)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="an existing Dask scheduler (its workers must see OUTDIR)")
    m.add_argument("--connect-timeout-s", type=finite_float(above=0.0),
                   default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"give up on --scheduler after S seconds (default {CONNECT_TIMEOUT_S:g})")
    m.add_argument("-o", "--out", required=True, type=Path, metavar="OUTDIR")
    add_force_argument(m)
    m.set_defaults(func=run_mrclam_eval)


def run_mrclam_eval(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hil import dataset_eval as de
    from hil_mocks.datasets import mrclam

    available = mrclam.robots_in(args.directory)
    robots = de.parse_robots(args.robots, available)
    methods = tuple(de.parse_methods(args.methods))
    files = [p for r in robots for p in mrclam.find_files(args.directory, r).all]
    common: dict[str, Any] = {}
    for key in ("max_range_m", "fov_deg"):
        if getattr(args, key) is not None:
            common[key] = getattr(args, key)
    if args.manage:
        common["management"] = True
    cfg = de.DatasetEvalConfig(
        directory=args.directory, robots=robots, methods=methods, duration_s=args.duration_s,
        skip_bad_lines=not args.strict, replay_options=common,
        workers=0 if args.scheduler else args.workers, scheduler=args.scheduler,
        connect_timeout_s=args.connect_timeout_s)
    check_output_dir(args.out, de.output_names(robots, methods), force=args.force,
                     inputs=files)
    if args.scheduler:
        from hil.commands.eval import check_scheduler

        check_scheduler(args.scheduler, args.connect_timeout_s)

    def progress(items: Any, total: int) -> Any:
        return tqdm(items, total=total, unit="run", desc="hil eval dataset", file=sys.stderr)

    with staged_directory(args.out, force=args.force, inputs=files) as stage:
        res = de.run_dataset_eval(cfg, stage, progress=progress)
        de.write_outputs(res, stage)
    for line in de.summary_lines(res):
        print(line)
    skipped = sum(len(rep.skipped) for rep in res.imports.values())
    if skipped:
        print(f"hil eval dataset: skipped {skipped} bad line(s) (listed in report.md)",
              file=sys.stderr)
    print(f"hil eval dataset: {len(res.runs)} runs in {res.wall_time_s:.1f} s ({res.where}); "
          f"wrote {args.out / 'report.md'}, results.json, scores.csv, the logs and plots")
    sys.stdout.flush()
    return 0
