"""``hil import mrclam DIR --robot N -o LOG.mcap``: a dataset recorded by others -> an MCAP log
of the project's topics (docs/datasets.md)."""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path

from hil.argtypes import finite_float, positive_int
from hil.outputs import add_force_argument, atomic_output, check_output

#: skipped lines printed one by one (all are counted, and listed in the log's metadata)
PRINTED_SKIPS = 20


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("import", help="import a dataset recorded by others into an MCAP log")
    isub = p.add_subparsers(dest="import_command", metavar="DATASET", required=True)
    m = isub.add_parser(
        "mrclam",
        help="UTIAS MRCLAM: odometry, range-bearing measurements, Vicon truth",
        description="Converts robot N of an MRCLAM dataset directory (RobotN_Odometry.dat, "
        "RobotN_Measurement.dat, RobotN_Groundtruth.dat, Landmark_Groundtruth.dat, "
        "Barcodes.dat) into /odometry/wheels, /perception/landmarks, /groundtruth/pose, "
        "/groundtruth/landmarks and /groundtruth/landmarks/points, with the range, bearing and "
        "odometry noise estimated from the residuals against the truth. Every line is "
        "checked: a bad one is one error line naming file and line (exit 2), unless "
        "--skip-bad-lines. Measurements of robots (subjects 1-5) are kept, flagged moving.",
    )
    m.add_argument("directory", type=Path, metavar="DIR", help="the dataset directory")
    m.add_argument("--robot", type=positive_int, required=True, metavar="N",
                   help="robot number (1 to 5)")
    m.add_argument("-o", "--output", type=Path, required=True, metavar="LOG.mcap")
    m.add_argument("--skip-bad-lines", action="store_true",
                   help="skip malformed lines of the odometry, measurement and ground-truth "
                   "files instead of stopping; they are counted in the log's metadata and "
                   "printed")
    m.add_argument("--odometry-window-s", type=finite_float(above=0.0), metavar="S",
                   default=None, help="window of the odometry noise estimate (default 1 s)")
    add_force_argument(m)
    m.set_defaults(func=run_mrclam)


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")


def run_mrclam(args: argparse.Namespace) -> int:
    from hil_mocks.datasets import mrclam

    files = mrclam.find_files(args.directory, args.robot)
    check_output(args.output, force=args.force, inputs=files.all)
    window = args.odometry_window_s or mrclam.DEFAULT_ODOMETRY_WINDOW_S
    with atomic_output(args.output, force=args.force, inputs=files.all) as tmp:
        rep = mrclam.import_mrclam(args.directory, args.robot, tmp,
                                   skip_bad_lines=args.skip_bad_lines, odometry_window_s=window)
    size = args.output.stat().st_size
    out = sys.stdout
    out.write(f"hil import mrclam: {rep.dataset} robot {rep.robot} -> {args.output} "
              f"({size / 1e6:.1f} MB)\n")
    landmark_obs = rep.observations - rep.moving
    notes = {
        "/groundtruth/landmarks": f"{rep.landmarks} landmarks",
        "/odometry/wheels": "one per odometry line after the first",
        "/perception/landmarks": f"{rep.observations} observations: {landmark_obs} of landmarks, "
        f"{rep.moving} moving ("
        + (", ".join(f"robot {s}: {n}" for s, n in rep.moving_by_subject.items()) or "none")
        + ")",
    }
    for topic, n in rep.counts.items():
        note = f"  {notes[topic]}" if topic in notes else ""
        out.write(f"  {topic:<32} {n:>7}{note}\n")
    out.write(f"time:  {_iso(rep.start_ns)} .. {_iso(rep.end_ns)} "
              f"({(rep.end_ns - rep.start_ns) / 1e9:.3f} s); ground truth from "
              f"+{(rep.truth_start_ns - rep.start_ns) / 1e9:.3f} s to "
              f"+{(rep.truth_end_ns - rep.start_ns) / 1e9:.3f} s\n")
    mn, on = rep.measurement_noise, rep.odometry_noise
    out.write(f"noise: {mn.range_m.n} landmark measurements with truth ({mn.no_truth} "
              "without); sigma = 1.4826 MAD, outliers beyond 3 sigma\n")
    for name, s, unit in (("range", mn.range_m, "m"), ("bearing", mn.bearing_rad, "rad")):
        out.write(f"  {name:<8} sigma {s.sigma:.4g} {unit}  median {s.median:+.4g} {unit}  "
                  f"std {s.std:.4g} {unit}  outliers {s.outliers} "
                  f"({100 * s.outlier_fraction:.1f} %)\n")
    out.write(f"odometry noise: {on.windows} windows of {on.window_s:g} s\n")
    for (name, s, unit), q in zip((("along", on.x_m, "m"), ("across", on.y_m, "m"),
                                   ("heading", on.theta_rad, "rad")), on.rates, strict=True):
        out.write(f"  {name:<8} sigma {s.sigma:.4g} {unit}  median {s.median:+.4g} {unit}  "
                  f"q {q:.3g} {unit}^2/s  outliers {s.outliers} "
                  f"({100 * s.outlier_fraction:.1f} %)\n")
    if rep.skipped:
        out.write(f"skipped {len(rep.skipped)} bad line(s) (counted in the log's metadata):\n")
        for line in rep.skipped[:PRINTED_SKIPS]:
            out.write(f"  {line}\n")
        if len(rep.skipped) > PRINTED_SKIPS:
            out.write(f"  ... and {len(rep.skipped) - PRINTED_SKIPS} more\n")
    out.flush()
    return 0
