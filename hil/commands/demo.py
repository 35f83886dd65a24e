"""``hil demo``: the main job on built-in data, start to end, in about two minutes.

1. the field simulator (:mod:`hil.pipeline.field`): a seeded run of the yard world (90 s: one
   lap of its loop) through the real devices and drivers to a sensor-level log, ``field.mcap``
   (encoder CAN frames, the PTZ head's serial traffic, rendered JPEG frames, the truth);
2. ``hil replay`` of that log with LSDA and with NN in one pass: the replay stages decode the
   recorded bytes through the unchanged drivers (checked: the same odometry as recorded live)
   and perceive the frames once, and one SLAM stage per method writes ``slam_<method>.mcap``;
3. the report (``report/``: markdown, map, NEES/NIS and association PNGs, ``results.json``) and
   the Foxglove layout beside the MCAPs;
4. the comparison table: pose RMSE, association precision and recall, landmarks mapped against
   true, time per stage.

Every argument and every output file is checked before step 1; the files follow
:mod:`hil.outputs` (refused if they exist unless ``--force``; temporary name, then renamed).
``record_devices`` and ``replay_encoders`` (the live recording of ``hil record``'s default
rig and its replay through the encoder driver) are kept for the tests and for use from Python.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from hil.argtypes import non_negative_int, positive_seconds
from hil.outputs import (
    StagedFiles,
    add_force_argument,
    atomic_output,
    check_output_dir,
    part_path,
)
from hil.replay_report import LAYOUT

#: what ``hil demo -o DIR`` writes (the report's files go to DIR/report)
FIELD = "field.mcap"
DEVICES = "devices.mcap"
METHODS = ("lsda", "nn")
REPORT_DIR = "report"
#: the demo's run: one lap of the yard's 44 m loop at 0.5 m/s (88 s)
DEFAULT_WORLD, DEFAULT_DURATION_S, DEFAULT_SEED = "yard", 90.0, 1


def slam_name(method: str) -> str:
    return f"slam_{method}.mcap"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "demo", help="run the main job on built-in data",
        description="Simulate a seeded field log of the yard world, replay it through the "
        "drivers, perception and EKF-SLAM with LSDA and with NN, print the comparison and "
        "write the report and the SLAM MCAPs with a Foxglove layout.")
    p.add_argument("-o", "--out", default="out/demo", help="output directory")
    p.add_argument("--world", default=DEFAULT_WORLD,
                   help=f"a world file or a built-in world (default {DEFAULT_WORLD})")
    p.add_argument("--duration", type=positive_seconds, default=DEFAULT_DURATION_S,
                   metavar="S", help=f"seconds simulated (default {DEFAULT_DURATION_S:g}: one "
                   "lap of the yard)")
    p.add_argument("--seed", type=non_negative_int, default=DEFAULT_SEED, metavar="N",
                   help=f"the simulation's seed (default {DEFAULT_SEED})")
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


def _odometry_check(field: Path) -> tuple[list[Any], Any]:
    """(the odometry the field log recorded live, a tap that collects the replayed one)."""
    from logs import read_messages

    recorded = [r.decode() for r in read_messages([field], topics=["/odometry/wheels"])]
    replayed: list[Any] = []

    def tap(d: Any) -> None:
        if d.topic == "/odometry/wheels":
            replayed.append(d.message)

    tap.replayed = replayed  # type: ignore[attr-defined]
    return recorded, tap


def run(args: argparse.Namespace) -> int:
    from hil.commands.replay import replay_runs
    from hil.pipeline.field import FieldSession
    from hil.replay_report import comparison_rows, report_names, text_table, write_report
    from hil_mocks.sim.field_world import resolve_world

    out = Path(args.out)
    world = resolve_world(args.world)
    names = [FIELD, part_path(FIELD).name, LAYOUT.name] + [slam_name(m) for m in METHODS]
    check_output_dir(out, names, force=args.force, inputs=[world.path])
    check_output_dir(out / REPORT_DIR, report_names(), force=args.force, inputs=[world.path])
    t_start = time.monotonic()
    field = out / FIELD
    with atomic_output(field, force=args.force, inputs=[world.path]) as tmp:
        summary = FieldSession(world, tmp, seed=args.seed, duration_s=args.duration).run()
    c = summary.counts
    print(f"[1/4] simulated {summary.duration_s:.0f} s of the {world.name} world (seed "
          f"{args.seed}) in {summary.wall_s:.1f} s: "
          f"{summary.health.get('encoders', {}).get('frames', 0)} CAN frames, "
          f"{c.get('/camera/image', 0)} camera frames, {c.get('/ptz/state', 0)} PTZ positions "
          f"-> {field}")
    sys.stdout.flush()
    recorded, tap = _odometry_check(field)
    with StagedFiles(force=args.force, inputs=[field]) as staged:
        runs = [(m, staged.add(out / slam_name(m))) for m in METHODS]
        results = replay_runs(field, runs, tap=tap)
        same = sum(1 for a, b in zip(recorded, tap.replayed) if a == b)
        m0 = results[0]["_measured"]
        print(f"[2/4] replayed {field.name} through the drivers, perception and EKF-SLAM "
              f"({', '.join(METHODS)}) in {m0['wall_s']:.1f} s: odometry decoded from the "
              f"recorded CAN frames {same} of {len(recorded)} identical to the live one; "
              f"faults {results[0].get('faults', {})}")
        shutil.copyfile(LAYOUT, staged.add(out / LAYOUT.name))
        write_report(results, {n: staged.add(out / REPORT_DIR / n) for n in report_names()})
    print(f"[3/4] wrote {', '.join(str(out / slam_name(m)) for m in METHODS)}, "
          f"{out / LAYOUT.name} and the report {out / REPORT_DIR / 'report.md'}")
    print("[4/4] comparison (the same log, the same stages; time per stage in wall s):")
    print(text_table(comparison_rows(results)))
    report, slam0 = out / REPORT_DIR / "report.md", out / slam_name(METHODS[0])
    print(f"hil demo: done in {time.monotonic() - t_start:.0f} s; open {report}, and {slam0} "
          f"in Foxglove (layout {out / LAYOUT.name}) or Rerun (rerun {slam0})")
    return 0
