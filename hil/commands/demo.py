"""``hil demo``: the main job on built-in data, start to end, in about two minutes.

1. record the simulated robot's devices live to MCAP (encoder board behind an SLCAN adapter on
   a pseudo-terminal, rangefinder on a pseudo-terminal) through the real drivers;
2. replay that log through the unchanged encoder driver (python-can interface ``mcap``) and
   check that it decodes to the same odometry that was recorded;
3. one simulated EKF-SLAM run with LSDA to an MCAP with a Foxglove layout;
4. a short Monte Carlo of the paper's consistency experiment (known, nn, jcbb, lsda; low and
   high noise) with its plots and report.

Every argument and every output file is checked before step 1; the files follow
:mod:`hil.outputs` (refused if they exist unless ``--force``; temporary name, then renamed).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from hil.argtypes import positive_int, positive_seconds
from hil.commands.eval import paper_output_names
from hil.outputs import (
    add_force_argument,
    atomic_output,
    check_output_dir,
    part_path,
    staged_directory,
)

if TYPE_CHECKING:
    from slam.evaluation import RunResult

#: what ``hil demo -o DIR`` writes (the experiment's files go to DIR/eval)
DEVICES, SLAM = "devices.mcap", "slam_lsda.mcap"
EVAL_DIR = "eval"
NOISES = ("low", "high")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("demo", help="run the main job on built-in data")
    p.add_argument("-o", "--out", default="out/demo", help="output directory")
    p.add_argument("--runs", type=positive_int, default=4,
                   help="Monte Carlo runs of the experiment (>= 1)")
    p.add_argument("--record-s", type=positive_seconds, default=4.0,
                   help="seconds of device recording (> 0)")
    add_force_argument(p)
    p.set_defaults(func=run)


def record_devices(out: Path, seconds: float, *, force: bool = False) -> Path:
    import time

    from hil.commands.record import DEFAULT_CONFIG
    from hil.config import load_config
    from hil.runtime import RecordPlan, RecordSession

    path = out / DEVICES
    plan = RecordPlan.from_config(load_config(DEFAULT_CONFIG))
    with atomic_output(path, force=force, tmp=part_path(path)) as part, \
            RecordSession(plan, part) as session:
        time.sleep(seconds)
    c = session.counts
    print(f"[1/4] recorded {path}: {c['odometry']} odometry events, {c['ranges']} ranges, "
          f"{c['write_errors']} write errors")
    return path


def replay_encoders(path: Path) -> tuple[int, int, int]:
    """Replay ``path``'s raw CAN frames through the encoder driver: (events, recorded, same)."""
    from typing import cast

    import can

    from drivers.encoders import EncoderDriver, EncoderDriverConfig, OdometryEvent
    from hil.commands.record import DEFAULT_CONFIG
    from hil.config import load_config
    from hil.runtime import RecordPlan
    from hil_base.clock import ManualClock
    from hil_mocks.can_replay import McapReplayBus
    from logs import read_messages

    recorded = [r.decode() for r in read_messages([path], topics=["/odometry/wheels"])]
    plan = RecordPlan.from_config(load_config(DEFAULT_CONFIG))
    config = EncoderDriverConfig.from_config((plan.encoders or {}).get("driver", {}))
    events: list[OdometryEvent] = []
    with (
        can.Bus(interface="mcap", channel=str(path)) as bus,
        EncoderDriver(bus, ManualClock(0), config, on_event=events.append) as driver,
    ):
        replay = cast(McapReplayBus, bus)  # opened by name, as any python-can interface
        while replay.frames_delivered < replay.frames_total:
            driver.poll(0.0)
        driver.poll(0.0)
    same = sum(
        1 for a, b in zip(recorded, events)
        if (a.left_ticks, a.right_ticks) == (b.left_raw, b.right_raw)
    )
    return len(events), len(recorded), same


def _simulate(out: Path, force: bool) -> tuple[Path, RunResult]:
    from hil.eval_run import LAYOUT, simulate_to_mcap
    from hil.outputs import StagedFiles

    slam_path = out / SLAM
    with StagedFiles(force=force) as staged:
        tmp, tmp_layout = staged.add(slam_path), staged.add(out / LAYOUT.name)
        res = simulate_to_mcap(tmp, method="lsda", noise="low", layout_path=tmp_layout)
    return slam_path, res


def run(args: argparse.Namespace) -> int:
    from hil.eval_paper import PaperConfig, run_paper, write_outputs
    from hil.eval_run import LAYOUT
    from slam.ekf import DEFAULT_JACOBIANS

    out = Path(args.out)
    cfg = PaperConfig(runs=args.runs, noises=NOISES, filters=(DEFAULT_JACOBIANS,))
    cfg.check()
    check_output_dir(out, [DEVICES, part_path(DEVICES).name, SLAM, LAYOUT.name],
                     force=args.force)
    check_output_dir(out / EVAL_DIR, paper_output_names(cfg.noises, cfg.filters),
                     force=args.force)
    devices = record_devices(out, args.record_s, force=args.force)
    n_events, n_recorded, same = replay_encoders(devices)
    print(f"[2/4] replayed {devices} through the encoder driver: {n_events} odometry events, "
          f"{same} of {n_recorded} recorded ones identical in ticks")
    slam_path, res = _simulate(out, args.force)
    print(f"[3/4] SLAM run (lsda, low noise): {res.scans_done} scans, {res.duplicates} duplicate "
          f"landmarks -> {slam_path} (+ Foxglove layout beside it)")
    paper = run_paper(cfg)
    with staged_directory(out / EVAL_DIR, force=args.force) as stage:
        written = write_outputs(paper, stage)
    files = [out / EVAL_DIR / f.name for f in written]
    print(f"[4/4] consistency experiment, {args.runs} runs: " + ", ".join(str(f) for f in files))
    print(f"hil demo: done; open {out / EVAL_DIR / 'report.md'} and {slam_path} in Foxglove")
    return 0
