"""``hil batch info|replay|score PATTERN... -o OUTDIR``: one task per log, on Dask
(docs/batch.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hil.argtypes import finite_float, non_negative_int
from hil.outputs import add_force_argument

#: default of --connect-timeout-s (the same bound as ``hil eval paper``)
CONNECT_TIMEOUT_S = 5.0

_PATTERNS_HELP = ("logs: globs (quote them; ** recursive), directories (their *.mcap) or "
                  "files")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("patterns", nargs="+", metavar="GLOB", help=_PATTERNS_HELP)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=non_negative_int, default=2, metavar="N",
                       help="local Dask worker processes (default 2; 0 = in this process)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="use an existing Dask scheduler (its workers must see the logs at "
                       "the same paths)")
    p.add_argument("--connect-timeout-s", type=finite_float(above=0.0),
                   default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"give up on --scheduler after S seconds (default {CONNECT_TIMEOUT_S:g})")
    p.add_argument("-o", "--out", required=True, type=Path, metavar="OUTDIR")
    add_force_argument(p, help="redo every log, also those whose results are up to date; "
                       "write into an OUTDIR that holds other files")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "batch", help="run one task per log over many logs, on Dask",
        description="Runs one task per log matching the patterns, on Dask (a LocalCluster by "
        "default), with a progress bar; writes OUTDIR/<task>/<log>-<hash>.json per log and "
        "OUTDIR/<task>_summary.csv and .md. A log that fails is listed with its reason and "
        "does not stop the batch; a rerun reuses the results that are up to date (same "
        "input size, mtime and options). Exit 0 when every log is ok, 2 otherwise.")
    bsub = p.add_subparsers(dest="batch_command", metavar="TASK", required=True)
    info = bsub.add_parser("info", help="what `hil log info` reports, for every log")
    _common(info)
    info.add_argument("--require", metavar="TOPIC[,TOPIC...]", default="",
                      help="topics every log must have messages on (else it failed)")
    info.set_defaults(func=run_batch_command)
    for name, text in (("replay", "replay every log through SLAM (hil replay), per --da "
                                  "method; keeps each output MCAP"),
                       ("score", "score every log's SLAM run against its truth, per --da "
                                 "method (a log without truth fails)")):
        q = bsub.add_parser(name, help=text, description=text + ". One row per log and "
                            "method in the summary.")
        _common(q)
        q.add_argument("--da", metavar="METHOD[,METHOD...]", default="lsda",
                       help="association method variants, run one after the other per log "
                       "(known, nn, jcbb, lsda; default lsda)")
        q.add_argument("--max-range-m", type=finite_float(above=0.0), default=None,
                       help="the sensor's range in m (as hil replay; default none)")
        q.add_argument("--fov-deg", type=finite_float(above=0.0, at_most=360.0), default=None,
                       help="the sensor's field of view in degrees (as hil replay; default "
                       "360)")
        q.add_argument("--manage", action="store_true",
                       help="landmark management (as hil replay; default off)")
        q.add_argument("--reorder-window-s", type=finite_float(at_least=0.0), default=None,
                       help="stamp reorder window (as hil replay; default 1 s)")
        q.set_defaults(func=run_batch_command)


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def task_options(args: argparse.Namespace) -> dict[str, Any]:
    if args.batch_command == "info":
        return {"require": _split(args.require)}
    from hil.slam_eval import parse_methods

    opts: dict[str, Any] = {"da": parse_methods(args.da)}
    for key in ("max_range_m", "fov_deg", "reorder_window_s"):
        if getattr(args, key) is not None:
            opts[key] = getattr(args, key)
    if args.manage:
        opts["management"] = True
    return opts


def run_batch_command(args: argparse.Namespace) -> int:
    from hil import batch

    batch.task_kind(args.batch_command)  # an unavailable kind: one line, before any work
    options = task_options(args)  # an unknown method: one line, before any work
    if args.scheduler:
        from hil.commands.eval import check_scheduler

        check_scheduler(args.scheduler, args.connect_timeout_s)
    rep = batch.run_batch(args.batch_command, args.patterns, args.out,
                          options=options, workers=args.workers,
                          scheduler=args.scheduler, connect_timeout_s=args.connect_timeout_s,
                          force=args.force)
    c = rep.counts
    print(f"hil batch {rep.kind}: {len(rep.logs)} logs, {c[batch.OK]} ok, "
          f"{c[batch.FAILED]} failed, {c[batch.ERROR]} error; ran {rep.ran} "
          f"({rep.workers}, {rep.wall_time_s:.1f} s), reused {rep.reused} up-to-date "
          "result(s)")
    for o in rep.logs:
        if o.outcome != batch.OK:
            print(f"  {o.outcome}: {o.log}: {o.reason}")
    print(f"wrote {rep.summary_csv}, {rep.summary_csv.with_suffix('.json')}, {rep.summary_md}")
    sys.stdout.flush()
    if rep.failed:
        print(f"hil: error: {rep.failed} of {len(rep.logs)} logs did not succeed (see "
              f"{rep.summary_md})", file=sys.stderr)
        return 2
    return 0
