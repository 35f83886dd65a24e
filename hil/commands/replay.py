"""``hil replay LOG.mcap``: EKF-SLAM over the odometry and landmark observations of a log.

A log that holds the decoded topics of the SLAM stream (:mod:`hil.stream`: an imported
dataset, a log ``hil perceive`` wrote) is read as it is. A field log (raw CAN frames, PTZ
serial bytes, JPEG frames: ``hil simulate``, ``hil record``) goes through the replay stages
first (:class:`hil.pipeline.stages.FieldReplay`: the unchanged drivers on the MCAP replay
backends, then perception), in memory, message by message, into the SLAM stage
(:class:`hil.pipeline.slam_stage.SlamStage`). A log with neither is refused with one line
naming what is missing (exit 2). The output MCAP (``-o``) holds the estimated pose and its
covariance, the path, the map (ellipses and points), every association decision, ``/tf``, the
observations, the camera frames with the detections drawn and ``/diagnostics`` (the stages'
fault counts, the stream's), written in the recorder's offline mode: the same log and options
give the same bytes. ``--report DIR`` writes the report (:mod:`hil.replay_report`: markdown,
PNGs and ``results.json``). Every output follows :mod:`hil.outputs` (refused if it exists
unless ``--force``; written under a temporary name and renamed at the end).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import shutil
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.argtypes import finite_float
from hil.config import ConfigFileError
from hil.outputs import StagedFiles, add_force_argument, check_output, check_output_dir
from slam.errors import SlamError
from slam.policy import DEFAULT_JACOBIANS, JACOBIAN_POLICIES

if TYPE_CHECKING:
    from slam.evaluation.scoring import RunScore
    from slam.runner import RunLog, Window

METHODS = ("lsda", "jcbb", "nn", "known")


#: zstd level of OUT's chunks. OUT is mostly the copied JPEG frames, which zstd cannot shrink:
#: on the demo's OUT, level 1 compresses the frames at 297 MB/s to 0.962 of their size and the
#: rest at 622 MB/s to 0.081, level 3 (the recorder's default) at 113 MB/s to 0.953 and at
#: 348 MB/s to 0.077: level 1 saves about 0.2 s of a replay; the demo's OUT is 36.3 MB against
#: 35.7 MB (1.8 % larger), with the same messages
OUT_COMPRESSION_LEVEL = 1

def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "replay", help="EKF-SLAM over the odometry and landmark topics of a log",
        description="Runs EKF-SLAM over /odometry/wheels (pose increments with covariance) and "
        "/perception/landmarks (range-bearing observations with covariance) of LOG and writes "
        "the estimate, path, map, associations, camera frames with the detections drawn and "
        "diagnostics to OUT.mcap. A field log without those topics (raw CAN frames, PTZ serial "
        "bytes, JPEG frames) goes through the replay stages first, in memory (the drivers on "
        "the recorded bytes, then perception). /groundtruth/pose, when the log has it, is used "
        "for scoring and for the initial pose. The output is byte-reproducible.",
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
                   help="also write the report to DIR: report.md, map.png, consistency.png, "
                   "associations.png, results.json and the Foxglove layout")
    p.add_argument("--max-range-m", type=finite_float(above=0.0), default=None,
                   help="the sensor's range in m (default: no field of view: every map "
                   "landmark is predicted, and none is removed for not being seen)")
    p.add_argument("--fov-deg", type=finite_float(above=0.0, at_most=360.0), default=360.0,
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
    p.add_argument("--window", metavar="RULE=V[,RULE=V]", default=None,
                   help="associate over windows of poses (docs/slam.md, \"Windows of poses\"): "
                   "a window is decided when it holds points=K distinct points, "
                   "observations=K observations or spans seconds=T s (default: per scan)")
    p.add_argument("--window-compensation", choices=("clone", "odometry"), default="clone",
                   help="how a window's poses are related: stochastic cloning (the default) "
                   "or odometry compensation; used with --window")
    p.add_argument("--no-frames", action="store_true",
                   help="leave the camera frames and their calibration out of OUT.mcap (a "
                   "much smaller file; /slam/detections is still written but has no image "
                   "to be drawn on)")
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


#: the replay's stages and what they sum (FieldReplay's stage times, SlamStage's)
STAGE_GROUPS = {
    "decode": ("odometry", "ptz", "camera_read", "jpeg_decode", "read"),
    "perception": ("markers", "blobs", "robot_frame"),
    "association": ("association",),
    "ekf": ("ekf",),
    "write": ("write", "convert"),
}


def replay_plan(log: Path) -> tuple[dict[str, int], bool]:
    """The log's topics and whether the replay stages must run: False when it holds the
    decoded topics (odometry and landmark observations), True when it holds a raw source of
    each it lacks (``/can/rx`` for odometry, ``/camera/image`` for landmarks).
    :class:`hil.stream.StreamTopicsError` (one line) when neither."""
    from hil.pipeline.stages import IMAGE_TOPIC, RAW_CAN
    from hil.stream import LANDMARKS_TOPIC, ODOMETRY_TOPIC, StreamTopicsError, log_topics

    topics = log_topics(log)
    if ODOMETRY_TOPIC in topics and LANDMARKS_TOPIC in topics:
        return topics, False
    missing = [f"{decoded} (or {raw} to {verb})" for decoded, raw, verb in
               ((ODOMETRY_TOPIC, RAW_CAN, "decode"), (LANDMARKS_TOPIC, IMAGE_TOPIC, "perceive"))
               if decoded not in topics and raw not in topics]
    if missing:
        have = ", ".join(sorted(topics)) or "none"
        raise StreamTopicsError(f"{log}: no {' and no '.join(missing)} topic; the SLAM stream "
                                f"needs both (topics: {have})")
    return topics, True


def _decoded_records(log: Path, topics: Sequence[str]) -> Iterator[Any]:
    """A decoded log's records as :class:`Decoded` (a record that does not decode: its bytes)."""
    from hil.pipeline.stages import Decoded
    from hil.stream import LANDMARKS_TOPIC, ODOMETRY_TOPIC, StreamTopicsError
    from logs import RawFallback, read_messages
    from logs.topics import TOPICS

    fallback = RawFallback()
    # the SLAM's inputs must carry their schema (another tool's log may use the same names)
    expected = {t: TOPICS[t].schema_name for t in (ODOMETRY_TOPIC, LANDMARKS_TOPIC)}
    with read_messages(log, topics=topics) as stream:
        for rec in stream:
            want = expected.get(rec.topic)
            if want is not None and rec.schema_name != want:
                have = rec.schema_name or "no schema"
                raise StreamTopicsError(f"{log}: {rec.topic} carries {have}, not {want}")
            yield Decoded(rec.topic, rec.decode(fallback=fallback), rec.log_time_ns,
                          rec.publish_time_ns)


def _timed(source: Iterator[Any], times: dict[str, float], cpu: dict[str, float],
           key: str) -> Iterator[Any]:
    """``source``'s items, the time spent producing them added under ``key``."""
    while True:
        w0, c0 = time.perf_counter(), time.thread_time()
        item = next(source, None)
        times[key] += time.perf_counter() - w0
        cpu[key] += time.thread_time() - c0
        if item is None:
            return
        yield item


def replay(
    log: Path,
    out: Path,
    *,
    da: str = "lsda",
    progress: Callable[[], None] | None = None,
    **kw: Any,
) -> dict[str, Any]:
    """Run SLAM over ``log`` and write ``out`` (replacing it: the command applies
    :mod:`hil.outputs`): :func:`replay_runs` with one run. Returns its results
    (``results.json``'s content) and, under the keys ``"_log"``, ``"_score"``, ``"_truth"``,
    ``"_true_landmarks"``, ``"_window_true_ids"`` and ``"_measured"``, the run's
    :class:`RunLog`, :class:`RunScore`, the true trajectory and landmarks, the true ids of each
    window decision's observations (:attr:`SlamStage.window_true_ids`) and the measured times
    (not in ``results.json``)."""
    return replay_runs(log, [(da, out)], progress=progress, **kw)[0]


#: the cyclic collector's first threshold while the replay runs (Python's default is 700): the
#: loop makes and drops many small containers (protobuf and numpy wrappers, tuples of the
#: steps); at 700 the collector ran 280 times on the demo's log for 0.10 s of CPU, at 10000
#: 18 times for 0.06 s (the same peak memory, 200 MB)
REPLAY_GC_THRESHOLD = 10_000


@contextmanager
def _fewer_collections(threshold: int = REPLAY_GC_THRESHOLD) -> Iterator[None]:
    """Raise the collector's first-generation threshold to at least ``threshold`` for the
    block, then put the thresholds back (the collector's work only: nothing else changes). A
    threshold of 0 (automatic collection off) stays 0."""
    old = gc.get_threshold()
    if old[0]:
        gc.set_threshold(max(threshold, old[0]), *old[1:])
    try:
        yield
    finally:
        gc.set_threshold(*old)


def replay_runs(
    log: Path,
    runs: list[tuple[str, Path]],
    *,
    rate: float | None = None,
    max_range_m: float | None = None,
    fov_deg: float = 360.0,
    management: bool = False,
    reorder_window_s: float = 1.0,
    progress: Callable[[], None] | None = None,
    stages: bool | None = None,
    blobs: bool | None = None,
    overrides: dict[str, Any] | None = None,
    map_period_s: float | None = None,
    tap: Callable[[Any], None] | None = None,
    jacobians: str = DEFAULT_JACOBIANS,
    window: str | Window | None = None,
    window_compensation: str = "clone",
    associator_options: dict[str, Any] | None = None,
    frames: bool = True,
) -> list[dict[str, Any]]:
    """SLAM over ``log`` once per ``(method, out)`` of ``runs``, from one pass over the log:
    the stages (or the decoded topics) feed one :class:`SlamStage` per run. A log without the
    decoded topics goes through the replay stages (:class:`hil.pipeline.stages.FieldReplay`,
    in memory) first; ``stages`` forces it (True) or refuses it (False); ``blobs`` and
    ``overrides`` are the stages' (``hil perceive``'s ``--no-blobs`` and ``--config``).
    ``progress()`` is called after each decision of the first run; ``tap(decoded)`` with every
    message the stages (or the log) give, before the SLAM stages see it. The time of the shared
    stages (decode, perception) is each run's; their sum is not the wall time. ``jacobians``:
    the filter's Jacobian policy (``slam.policy``). ``window``: association over windows of
    poses, a :class:`slam.runner.Window` or its ``--window`` text (with
    ``window_compensation``), None: per scan. ``associator_options``: keyword arguments of the
    associator (``slam.association.make_associator``), for every run. ``frames`` False:
    the camera frames and their calibration are not copied to the outputs."""
    from hil.pipeline.slam_stage import (
        DEFAULT_MAP_PERIOD_NS,
        SlamOptions,
        SlamStage,
        parse_window,
        window_spec,
    )
    from hil.pipeline.stages import FieldReplay, PipelineError
    from hil.stream import LANDMARKS_TOPIC, ODOMETRY_TOPIC, StreamCounts, read_truth
    from logs import Recorder
    from slam.evaluation.scoring import score_run

    win = parse_window(window, window_compensation) if isinstance(window, str) else window
    topics, need_stages = replay_plan(log)
    use_stages = need_stages if stages is None else stages
    if need_stages and not use_stages:
        raise ConfigFileError(f"{log}: has no decoded odometry and landmark topics: the stages "
                              "must run")
    truth_counts = StreamCounts()
    truth = read_truth(log, truth_counts) if "/groundtruth/pose" in topics else None
    period_ns = (DEFAULT_MAP_PERIOD_NS if map_period_s is None
                 else int(round(map_period_s * 1e9)))
    base = SlamOptions(max_range_m=max_range_m, fov_deg=fov_deg, management=management,
                       reorder_window_ns=int(round(reorder_window_s * 1e9)),
                       map_period_ns=period_ns, jacobians=jacobians, window=win,
                       associator_options=associator_options)
    if not frames:
        base = replace(base, copy_topics=tuple(t for t in base.copy_topics if t not in (
            "/camera/image", "/camera/calibration")))
    field: FieldReplay | None = None
    times: dict[str, float] = defaultdict(float)
    cpu: dict[str, float] = defaultdict(float)
    if use_stages:
        # the frames and their calibration copied from the stages' own read of them, as
        # recorded (no second read of the log, no decode and encode of the messages)
        copy_frames = "/camera/image" in base.copy_topics
        try:
            field = FieldReplay(log, overrides=overrides, blobs=blobs, copy_frames=copy_frames)
        except PipelineError as exc:
            raise ConfigFileError(str(exc)) from exc
        source: Iterator[Any] = field.messages()
    else:
        wanted = [ODOMETRY_TOPIC, LANDMARKS_TOPIC] + [
            t for t in base.copy_topics if t in topics]
        source = _timed(_decoded_records(log, wanted), times, cpu, "read")
    from threadpoolctl import threadpool_limits

    # one BLAS thread: the filter's matrices are small (more threads only contend), and the
    # sums are then the same on any machine
    limits = threadpool_limits(limits=1, user_api="blas")
    slam_stages: list[SlamStage] = []
    t0, cpu0 = time.perf_counter(), time.process_time()
    with limits, _fewer_collections(), ExitStack() as files:
        for i, (da, out) in enumerate(runs):
            rec = files.enter_context(Recorder(
                out, overwrite=True, mode="offline", compression_level=OUT_COMPRESSION_LEVEL,
                metadata={"source": log.name, "method": da, "filter": jacobians,
                          "management": "on" if management else "off",
                          "window": window_spec(win),
                          "associator_options": json.dumps(associator_options or {},
                                                           sort_keys=True),
                          "stages": "on" if use_stages else "off"}))
            counts = StreamCounts(truth=truth_counts.truth, dropped=truth_counts.dropped.copy())
            slam_stages.append(SlamStage(
                rec, replace(base, da=da), truth=truth, counts=counts,
                pace=Pacer(rate).wait if rate is not None and i == 0 else None,
                progress=progress if i == 0 else None))
        for d in source:
            if tap is not None:
                tap(d)
            for st in slam_stages:
                st.feed(d)
        logs = []
        for st in slam_stages:
            try:
                logs.append(st.finish())
            except SlamError as exc:
                raise ConfigFileError(f"{log}: {exc}") from exc
    wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    if field is not None:
        for k, v in field.times_s.items():
            times[k] += v
        for k, v in field.cpu_s.items():
            cpu[k] += v
    if "/groundtruth/landmarks" not in topics:
        true_lms: dict[int, tuple[float, float]] = {}
    elif field is not None:  # the stages read them on their pass
        true_lms = field.true_landmarks_xy
    else:
        true_lms = _true_landmarks(log)
    out_results = []
    for (da, _), st, run_log in zip(runs, slam_stages, logs):
        score = score_run(run_log, truth)
        fov = st.options.fov()
        mgmt = st.management
        results: dict[str, Any] = {
            "log": log.name,
            "method": da,
            "filter": jacobians,
            "stages": use_stages,
            "management": mgmt.__dict__ if mgmt is not None else None,
            "window": None if win is None else {**dataclasses.asdict(win),
                                                "spec": window_spec(win)},
            "associator_options": dict(associator_options or {}),
            "field_of_view": None if fov is None else {
                "max_range_m": fov.max_range_m,
                "fov_deg": math.degrees(2 * fov.half_angle_rad)},
            "initial_pose": {"pose": [float(v) for v in (
                st.initial_pose if st.initial_pose is not None else (0.0, 0.0, 0.0))],
                "from": st.initial_from},
            "stream": st.counts.as_dict(),
            "motion_steps": run_log.motion_steps,
            "landmarks": int(run_log.landmarks.shape[0]),
            "true_landmarks": len(true_lms) or None,
            "tentative_at_end": run_log.tentative,
            "fallbacks": run_log.fallbacks,
            "copied": dict(sorted(st.copied.items())),
            "detections_drawn": st.detections_drawn,
            "score": _plain(score.as_dict()),
        }
        if field is not None:
            results["faults"] = field.fault_counts()
            results["stage_faults"] = _plain(field.faults)
            results["decoded"] = {k: int(v) for k, v in sorted(field.counts.items())}
        t_run, c_run = defaultdict(float, times), defaultdict(float, cpu)
        for k, v in st.times_s.items():
            t_run[k] += v
        for k, v in st.cpu_s.items():
            c_run[k] += v
        span_s = ((st.last_ns - st.first_ns) / 1e9
                  if st.first_ns is not None and st.last_ns is not None else 0.0)
        if field is not None:
            span_s = max(span_s, field.duration_s)
        by_stage = {g: (sum(t_run.get(k, 0.0) for k in keys), sum(c_run.get(k, 0.0)
                                                                   for k in keys))
                    for g, keys in STAGE_GROUPS.items()}
        if len(runs) == 1:
            by_stage["other"] = (max(0.0, wall_s - sum(w for w, _ in by_stage.values())),
                                 max(0.0, cpu_s - sum(c for _, c in by_stage.values())))
        results["_log"], results["_score"] = run_log, score
        results["_truth"], results["_true_landmarks"] = truth, true_lms
        results["_window_true_ids"] = st.window_true_ids
        results["_measured"] = {
            "wall_s": wall_s, "cpu_s": cpu_s, "log_s": span_s, "runs_together": len(runs),
            "time_per_decision_ms": _time_per_decision_ms(run_log), "stages": by_stage,
            "detail_s": dict(sorted(t_run.items()))}
        out_results.append(results)
    return out_results


def _true_landmarks(log: Path) -> dict[int, tuple[float, float]]:
    """The true landmarks of a field log's ``/groundtruth/landmarks`` (id -> x, y); empty
    when that topic is not the field simulator's."""
    from hil.pipeline import truth
    from logs import RawFallback, read_messages

    out: dict[int, tuple[float, float]] = {}
    fallback = RawFallback()
    with read_messages(log, topics=["/groundtruth/landmarks"]) as stream:
        for rec in stream:
            msg = rec.decode(fallback=fallback)
            if isinstance(msg, bytes | bytearray):
                continue
            try:
                parsed = truth.parse_landmarks(msg)
            except (KeyError, ValueError, AttributeError):
                continue
            out.update({k: (v.x_m, v.y_m) for k, v in parsed.items()})
    return out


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


def run(args: argparse.Namespace) -> int:
    from hil.replay_report import LAYOUT, report_names, write_report

    log, out = Path(args.log), Path(args.out)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    from logs.reader import open_checked

    open_checked(log)  # a missing file, a directory, an empty or non-MCAP file: one line
    from hil.pipeline.slam_stage import parse_window
    from hil.stream import LANDMARKS_TOPIC

    window = (None if args.window is None
              else parse_window(args.window, args.window_compensation))
    topics, stages = replay_plan(log)  # before any output is touched
    inputs = [log]
    check_output(out, force=args.force, inputs=inputs)
    if args.report is not None:
        check_output_dir(args.report, [*report_names(), "replay.foxglove-layout.json"],
                         force=args.force, inputs=inputs)
    from tqdm import tqdm

    total = topics.get("/camera/image" if stages else LANDMARKS_TOPIC)
    bar = tqdm(total=total or None, unit="set", desc="hil replay",
               disable=not sys.stderr.isatty(), file=sys.stderr)
    with StagedFiles(force=args.force, inputs=inputs) as staged, bar:
        tmp_out = staged.add(out)
        res = replay(log, tmp_out, da=args.da, rate=args.rate, max_range_m=args.max_range_m,
                     fov_deg=args.fov_deg, management=args.manage,
                     reorder_window_s=args.reorder_window_s, progress=bar.update,
                     jacobians=args.filter, window=window, frames=not args.no_frames)
        if args.report is not None:
            write_report([res], {n: staged.add(args.report / n) for n in report_names()})
            shutil.copyfile(LAYOUT, staged.add(args.report / LAYOUT.name))
    score: RunScore = res["_score"]
    wtext = f", window {res['window']['spec']}" if res["window"] else ""
    line = (f"hil replay: {log.name}: {score.decisions} decisions ({res['method']}{wtext}), "
            f"{res['landmarks']} landmarks")
    if res["true_landmarks"]:
        line += f" ({res['true_landmarks']} true)"
    if score.association is not None:
        line += f", associations {score.association}, {score.duplicates} duplicates"
    if score.ate_aligned is not None:
        line += f", ATE {score.ate_aligned.rmse_m:.3f} m (SE(2)-aligned)"
    if score.rpe is not None:
        line += f", RPE {score.rpe.trans_rmse_m:.3f} m per {score.rpe.delta_m:g} m"
    if score.nis_joint.n:
        line += f", joint NIS/dof {score.nis_joint.mean_per_dof:.2f}"
    print(line)
    m = res["_measured"]
    rt = f"{m['log_s'] / m['wall_s']:.1f}x real time" if m["wall_s"] > 0 else ""
    print(f"hil replay: {m['log_s']:.1f} s of log in {m['wall_s']:.1f} s ({rt}); time per stage "
          "(wall s, not in the files): " + ", ".join(
              f"{k} {w:.2f}" for k, (w, _) in m["stages"].items()))
    if "faults" in res:
        print(f"hil replay: faults {json.dumps(res['faults'])}")
    dropped = res["stream"]["dropped"]
    if dropped:
        print(f"hil replay: left out {dropped}", file=sys.stderr)
    written = [str(out)] + ([str(args.report / n) for n in report_names()]
                            + [str(args.report / LAYOUT.name)] if args.report else [])
    print(f"hil replay: wrote {', '.join(written)}")
    sys.stdout.flush()
    return 0
