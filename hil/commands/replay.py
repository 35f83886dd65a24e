"""``hil replay LOG.mcap``: EKF-SLAM over the odometry and landmark observations of a log.

The log must already hold the decoded topics of the SLAM stream (:mod:`hil.stream`: an
imported dataset, or a log whose perception already ran); a log with raw device topics only is
refused with one line naming the missing topics (exit 2). The output MCAP (``-o``) holds the
estimated pose and its covariance, the map, every association decision, ``/tf`` and the
observations, written in the recorder's offline mode: the same log and options give the same
bytes. ``--report DIR`` writes ``report.md`` and ``results.json`` (the run's scores:
association confusion with true ids, NEES and ATE with a true trajectory, NIS always). Every
output follows :mod:`hil.outputs` (refused if it exists unless ``--force``; written under a
temporary name and renamed at the end).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.argtypes import finite_float
from hil.config import ConfigFileError
from hil.outputs import StagedFiles, add_force_argument, check_output, check_output_dir
from slam.policy import DEFAULT_JACOBIANS, JACOBIAN_POLICIES

if TYPE_CHECKING:
    from slam.evaluation.scoring import RunScore
    from slam.runner import RunLog, Step

METHODS = ("lsda", "jcbb", "nn", "known")
REPORT_NAMES = ("report.md", "results.json")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "replay", help="EKF-SLAM over the odometry and landmark topics of a log",
        description="Runs EKF-SLAM over /odometry/wheels (pose increments with covariance) and "
        "/perception/landmarks (range-bearing observations with covariance) of LOG and writes "
        "the estimate, map and associations to OUT.mcap; /groundtruth/pose, when the log has "
        "it, is used for scoring and for the initial pose. The output is byte-reproducible.",
    )
    p.add_argument("log", type=Path, metavar="LOG.mcap", help="input log (never modified)")
    p.add_argument("--da", choices=METHODS, default="lsda",
                   help="data association method (default lsda; known needs true ids)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=finite_float(above=0.0), metavar="K", default=None,
                      help="pace the replay at K times the log's speed")
    pace.add_argument("--fast", action="store_true",
                      help="as fast as possible (the default)")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="OUT.mcap",
                   help="output MCAP")
    p.add_argument("--report", type=Path, metavar="DIR", default=None,
                   help="also write DIR/report.md and DIR/results.json")
    p.add_argument("--max-range-m", type=finite_float(above=0.0), default=None,
                   help="the sensor's range in m (default: no field of view: every map "
                   "landmark is predicted, and none is removed for not being seen)")
    p.add_argument("--fov-deg", type=finite_float(above=0.0), default=360.0,
                   help="the sensor's field of view in degrees, centred ahead (default 360; "
                   "used with --max-range-m)")
    p.add_argument("--manage", action="store_true",
                   help="landmark management (slam.runner.LandmarkManagement defaults: new "
                   "landmarks tentative until seen twice within 5 decisions, removal of "
                   "landmarks in view and not seen 5 times; needs --max-range-m for the "
                   "removal); default off: on the MRCLAM data it lost rarely seen landmarks")
    p.add_argument("--filter", choices=JACOBIAN_POLICIES, default=DEFAULT_JACOBIANS,
                   help=f"the filter's Jacobian policy (default {DEFAULT_JACOBIANS}; docs/slam.md)")
    p.add_argument("--reorder-window-s", type=finite_float(at_least=0.0), default=1.0,
                   help="messages are put in stamp order within this window (default 1 s); "
                   "an older one is dropped and counted")
    add_force_argument(p)
    p.set_defaults(func=run)


class Pacer:
    """Sleeps so that step stamps pass at ``rate`` times real time (``rate=None``: never)."""

    def __init__(self, rate: float | None, monotonic_ns: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.rate, self._now, self._sleep = rate, monotonic_ns, sleep
        self._origin: tuple[int, int] | None = None

    def wait(self, stamp_ns: int) -> None:
        if self.rate is None:
            return
        now = self._now()
        if self._origin is None:
            self._origin = (stamp_ns, now)
            return
        due = self._origin[1] + (stamp_ns - self._origin[0]) / self.rate
        if due > now:
            self._sleep((due - now) / 1e9)


def _paced(steps: Iterable[Step], pacer: Pacer) -> Iterator[Step]:
    for s in steps:
        pacer.wait(s.stamp_ns)
        yield s


def replay(
    log: Path,
    out: Path,
    *,
    da: str = "lsda",
    rate: float | None = None,
    max_range_m: float | None = None,
    fov_deg: float = 360.0,
    management: bool = False,
    reorder_window_s: float = 1.0,
    progress: Callable[[], None] | None = None,
    jacobians: str = DEFAULT_JACOBIANS,
) -> dict[str, Any]:
    """Run SLAM over ``log`` and write ``out`` (replacing it: the command applies
    :mod:`hil.outputs`). Returns the results (``results.json``'s content) and, under the
    keys ``"_log"`` and ``"_score"``, the run's :class:`RunLog` and :class:`RunScore`.
    ``progress()`` is called after each decision."""
    import numpy as np

    from hil.slam_mcap import SlamRunWriter
    from hil.stream import (
        StreamCounts,
        check_stream_topics,
        read_steps,
        read_truth,
    )
    from logs import Recorder
    from slam import OdometryIncrementModel, RangeBearingModel, SectorFov
    from slam.association.prediction import CHI2_2_GATE
    from slam.evaluation.scoring import score_run
    from slam.evaluation.trajectory import DEFAULT_MAX_DIFF_NS, associate_by_time
    from slam.runner import Decision, LandmarkManagement, SlamRunner

    topics = check_stream_topics(log)
    counts = StreamCounts()
    truth = read_truth(log, counts) if "/groundtruth/pose" in topics else None
    steps = read_steps(log, counts, reorder_window_ns=int(round(reorder_window_s * 1e9)))
    first = next(steps, None)
    if first is None:
        raise ConfigFileError(f"{log}: no usable odometry or landmark message")
    initial = np.zeros(3)
    initial_from = "origin"
    if truth is not None:
        i = int(np.argmin(np.abs(truth.stamps_ns - first.stamp_ns)))
        initial = truth.poses[i].copy()
        gap_s = (truth.stamps_ns[i] - first.stamp_ns) / 1e9
        initial_from = f"true pose at {truth.stamps_ns[i]} ns ({gap_s:+.3f} s from the first step)"
    fov = None
    if max_range_m is not None:
        fov = SectorFov(max_range_m, math.radians(min(fov_deg, 360.0)) / 2.0)
    mgmt = LandmarkManagement() if management else None

    def true_pose_at(stamp_ns: int) -> Any:
        if truth is None:
            return None
        i_est, i_ref = associate_by_time(np.array([stamp_ns]), truth.stamps_ns,
                                         DEFAULT_MAX_DIFF_NS)
        return truth.poses[int(i_ref[0])] if i_est.size else None

    with Recorder(out, overwrite=True, mode="offline",
                  metadata={"source": log.name, "method": da, "filter": jacobians,
                            "management": "on" if management else "off"}) as rec:
        writer = SlamRunWriter(rec, da, nis_gate=None if da == "known" else CHI2_2_GATE,
                               jacobians=jacobians)

        def on_decision(d: Decision, ekf: Any) -> None:
            slots = runner.book.confirmed_slots()
            covs = np.array([ekf.landmark_cov(int(j)) for j in slots]).reshape(-1, 2, 2)
            # observations as written (moving ones left out): their index in the scan
            at = {i: k for k, (_, i) in enumerate(d.obs_refs)}
            writer.write_scan(
                d.stamp_ns, est_pose=d.pose, pose_cov=d.pose_cov,
                landmarks_xy=ekf.landmarks[slots], landmark_covs=covs,
                true_pose=true_pose_at(d.stamp_ns), z=d.scan.z, noise_cov=d.scan.noise_cov,
                true_ids=d.scan.true_ids, pairs=[(at[i], lid) for i, lid in d.pairs],
                new=[at[i] for i in d.new], discarded=[at[i] for i in d.discarded],
                joint_nis=d.joint_nis, fallbacks=d.fallbacks,
            )
            writer.write_nis(d.stamp_ns, ekf.last_update if d.joint_dof else None,
                             [lid for _, lid in d.pairs])
            if progress is not None:
                progress()

        runner = SlamRunner(
            OdometryIncrementModel(), RangeBearingModel(), da, initial_pose=initial,
            initial_pose_cov=np.zeros((3, 3)), fov=fov, management=mgmt,
            on_decision=on_decision, filter_options={"jacobians": jacobians},
        )
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        run_log = runner.run(_paced(_chain(first, steps), Pacer(rate)))
        wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    score = score_run(run_log, truth)
    results: dict[str, Any] = {
        "log": log.name,
        "method": da,
        "filter": jacobians,
        "management": mgmt.__dict__ if mgmt is not None else None,
        "field_of_view": None if fov is None else {
            "max_range_m": fov.max_range_m, "fov_deg": math.degrees(2 * fov.half_angle_rad)},
        "initial_pose": {"pose": [float(v) for v in initial], "from": initial_from},
        "stream": counts.as_dict(),
        "motion_steps": run_log.motion_steps,
        "landmarks": int(run_log.landmarks.shape[0]),
        "tentative_at_end": run_log.tentative,
        "fallbacks": run_log.fallbacks,
        "score": _plain(score.as_dict()),
    }
    results["_log"], results["_score"] = run_log, score
    results["_measured"] = {"wall_s": wall_s, "cpu_s": cpu_s,
                            "time_per_decision_ms": _time_per_decision_ms(run_log)}
    return results


def _chain(first: Step, rest: Iterator[Step]) -> Iterator[Step]:
    yield first
    yield from rest


def _time_per_decision_ms(log: RunLog) -> float:
    ds = log.decisions
    return 1e3 * sum(d.time_s for d in ds) / len(ds) if ds else 0.0


def _plain(value: Any) -> Any:
    """JSON-safe: NaN and inf as None, tuples as lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def report_markdown(res: dict[str, Any]) -> str:
    """``report.md``: what was read, what was decided, how it scores."""
    score: RunScore = res["_score"]
    log: RunLog = res["_log"]
    s = res["stream"]
    lines = [
        f"# hil replay: {res['log']}", "",
        f"- association: `{res['method']}`; filter: `{res['filter']}`; landmark management: "
        f"{'on' if res['management'] else 'off'}; field of view: "
        f"{res['field_of_view'] or 'none (every landmark predicted)'}",
        f"- initial pose {res['initial_pose']['pose']} from the {res['initial_pose']['from']}",
        f"- read: {s['odometry']} odometry increments, {s['observation_sets']} observation sets "
        f"({s['observations']} observations), {s['truth']} true poses",
        f"- left out: {s['dropped'] or 'nothing'}; odometry across unbridged gaps: "
        f"{s['odometry_gaps']}; with zero covariance: {s['zero_odometry_cov']}",
        f"- decisions: {score.decisions}; map: {res['landmarks']} landmarks "
        f"({res['tentative_at_end']} tentative at the end); counts: {log.counts}",
        f"- fallbacks: {res['fallbacks'] or 'none'}", "",
        "## Scores", "",
    ]
    if score.association is not None:
        lines.append(f"- association (true ids): {score.association}; decisions all right: "
                     f"{score.right_decisions:.3f}; duplicates at the end: {score.duplicates}")
    else:
        lines.append("- association: no true ids in the log")
    if score.nees_mean is not None and score.ate_aligned is not None:
        a, u = score.ate_aligned, score.ate_unaligned
        assert u is not None
        lines.append(f"- NEES: mean {score.nees_mean:.2f} (3 dof), inside the 95 % chi-square "
                     f"bounds on {score.nees_inside:.3f} of the decisions")
        lines.append(f"- ATE (position RMSE, as evo_ape): {a.rmse_m:.3f} m after SE(2) "
                     f"alignment (rotation {math.degrees(a.rotation_rad):.2f} deg), "
                     f"{u.rmse_m:.3f} m unaligned; {a.n} poses, {a.unmatched} without a true "
                     "pose within 10 ms")
    else:
        lines.append("- NEES / ATE: no true trajectory in the log")
    for name, c in (("joint update", score.nis_joint), ("each pairing", score.nis_pairs)):
        lines.append(f"- NIS of {name}: {c.n} values, mean NIS/dof {c.mean_per_dof:.2f}, "
                     f"inside the 95 % bounds {c.inside:.3f} (above {c.above:.3f}, below "
                     f"{c.below:.3f})")
    m = res["_measured"]
    lines += ["", f"Measured (not in results.json): {m['wall_s']:.1f} s wall, {m['cpu_s']:.1f} s "
              f"CPU, association {m['time_per_decision_ms']:.2f} ms per decision.", ""]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    log, out = Path(args.log), Path(args.out)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    if not log.is_file():
        raise ConfigFileError(f"{log}: no such file")
    from hil.stream import LANDMARKS_TOPIC, check_stream_topics

    topics = check_stream_topics(log)  # before any output is touched
    inputs = [log]
    check_output(out, force=args.force, inputs=inputs)
    if args.report is not None:
        check_output_dir(args.report, REPORT_NAMES, force=args.force, inputs=inputs)
    from tqdm import tqdm

    bar = tqdm(total=topics.get(LANDMARKS_TOPIC) or None, unit="set", desc="hil replay",
               disable=not sys.stderr.isatty(), file=sys.stderr)
    with StagedFiles(force=args.force, inputs=inputs) as staged, bar:
        tmp_out = staged.add(out)
        res = replay(log, tmp_out, da=args.da, rate=args.rate, max_range_m=args.max_range_m,
                     fov_deg=args.fov_deg, management=args.manage,
                     reorder_window_s=args.reorder_window_s, progress=bar.update,
                     jacobians=args.filter)
        if args.report is not None:
            tmp_md = staged.add(args.report / "report.md")
            tmp_json = staged.add(args.report / "results.json")
            tmp_md.write_text(report_markdown(res), encoding="utf-8")
            public = {k: v for k, v in res.items() if not k.startswith("_")}
            tmp_json.write_text(json.dumps(public, indent=2, sort_keys=True) + "\n",
                                encoding="utf-8")
    score: RunScore = res["_score"]
    line = (f"hil replay: {log.name}: {score.decisions} decisions ({res['method']}), "
            f"{res['landmarks']} landmarks")
    if score.association is not None:
        line += f", associations {score.association}, {score.duplicates} duplicates"
    if score.ate_aligned is not None:
        line += f", ATE {score.ate_aligned.rmse_m:.3f} m (SE(2)-aligned)"
    if score.nis_joint.n:
        line += f", joint NIS/dof {score.nis_joint.mean_per_dof:.2f}"
    print(line)
    dropped = res["stream"]["dropped"]
    if dropped:
        print(f"hil replay: left out {dropped}", file=sys.stderr)
    written = [str(out)] + ([str(args.report / n) for n in REPORT_NAMES] if args.report else [])
    print(f"hil replay: wrote {', '.join(written)}")
    sys.stdout.flush()
    return 0
