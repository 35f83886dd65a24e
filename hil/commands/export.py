"""``hil export tum LOG.mcap --topic /slam/pose -o traj.txt``: a pose topic as a TUM
trajectory file that evo reads (``evo_ape tum truth.txt estimate.txt``;
:mod:`hil.pipeline.tum`). The output follows :mod:`hil.outputs`."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from hil.outputs import add_force_argument, atomic_output, check_output


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("export", help="export a trajectory (TUM) from a log")
    ex = p.add_subparsers(dest="export_command", metavar="FORMAT", required=True)
    tum = ex.add_parser(
        "tum", help="a foxglove.PoseInFrame topic as a TUM trajectory (evo's format)",
        description="Write the poses of TOPIC as 'timestamp tx ty tz qx qy qz qw' lines "
        "(seconds with nine decimals, numbers at full precision, one '#' header line), the "
        "format evo_ape / evo_traj read as 'tum'.")
    tum.add_argument("log", help="input .mcap")
    tum.add_argument("--topic", default="/slam/pose",
                     help="a foxglove.PoseInFrame topic (default /slam/pose; the truth: "
                     "/groundtruth/pose)")
    tum.add_argument("-o", "--out", required=True, help="output .txt")
    add_force_argument(tum)
    tum.set_defaults(func=run_tum)


def run_tum(args: argparse.Namespace) -> int:
    from hil.pipeline.tum import TumExportError, format_tum, poses_from_log

    out = Path(args.out)
    check_output(out, force=args.force, inputs=[args.log])
    n = 0
    left_out: Counter[str] = Counter()
    with atomic_output(out, force=args.force, inputs=[args.log]) as tmp, \
            open(tmp, "w", encoding="ascii") as f:
        for line in format_tum(poses_from_log(args.log, args.topic, left_out)):
            f.write(line)
            n += 1
        if n == 1:
            raise TumExportError(f"{args.log}: no pose on {args.topic} evo could use "
                                 f"({_reasons(left_out)})")
    print(f"hil export tum: {n - 1} poses of {args.topic} -> {out}")
    if left_out:
        print(f"hil export tum: warning: left out {sum(left_out.values())} poses: "
              f"{_reasons(left_out)}", file=sys.stderr)
    return 0


def _reasons(counts: Counter[str]) -> str:
    return ", ".join(f"{n} {why}" for why, n in counts.most_common())
