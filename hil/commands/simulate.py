"""``hil simulate``: the field simulator. A world file's robot drives its route and the log is
written at sensor level through the same devices, drivers and recorder as on the robot
(encoder CAN frames, the PTZ head's serial traffic answering the head sweep's commands, the
rangefinder's bytes, rendered JPEG frames with their calibration) with the truth on
``/groundtruth/*`` (:mod:`hil.pipeline.field`, docs/pipeline.md).

Without ``--realtime`` it runs as fast as it can on a simulated clock, and the same world and
seed give a byte-identical file. The output follows :mod:`hil.outputs` (refused if it exists
unless ``--force``; written under a temporary name, renamed when the run is complete).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.argtypes import non_negative_int, positive_seconds
from hil.config import ConfigFileError
from hil.outputs import add_force_argument, atomic_output, check_output


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "simulate", help="the field simulator: a world's robot to a sensor-level MCAP log",
        description="Simulate the robot of a world file driving its route: encoder CAN frames, "
        "PTZ serial traffic answering the head sweep, rangefinder bytes, rendered camera "
        "frames, and the truth on /groundtruth/*. Offline (default) on a simulated clock, as "
        "fast as possible and byte-reproducible for a seed; --realtime on the wall clock.")
    p.add_argument("--world", default="yard",
                   help="a world file (.toml) or a built-in world: room, yard (default yard)")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                   help="seconds of simulated time (default: the world's duration_s)")
    p.add_argument("--seed", type=non_negative_int, default=None, metavar="N",
                   help="seed of the run's noise and faults (default: the world's seed)")
    p.add_argument("--realtime", action="store_true",
                   help="run on the wall clock, like hil record (not reproducible)")
    p.add_argument("-o", "--out", required=True, help="output .mcap file")
    add_force_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.pipeline.field import FieldSession
    from hil_mocks.sim.field_world import resolve_world

    out = Path(args.out)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    world = resolve_world(args.world)
    inputs = [world.path]
    check_output(out, force=args.force, inputs=inputs)
    duration = args.duration if args.duration is not None else world.duration_s
    seed = args.seed if args.seed is not None else world.seed
    tty = sys.stderr.isatty()

    def progress(t_s: float) -> None:
        line = f"hil simulate: {t_s:6.1f}/{duration:.1f} s simulated"
        print(("\r" + line) if tty else line, end="" if tty else "\n", file=sys.stderr,
              flush=True)

    with atomic_output(out, force=args.force, inputs=inputs) as tmp:
        session = FieldSession(world, tmp, seed=seed, duration_s=duration,
                               realtime=args.realtime)
        summary = session.run(progress=progress)
        lost = session.lost_writes()
        if lost:  # a simulated log with holes is not the run asked for: no file
            from logs.errors import RecorderError

            raise RecorderError(f"{out}: {lost} messages could not be written (the warnings "
                                "above say why); nothing written")
    if tty:
        print(file=sys.stderr)
    c = summary.counts
    h = summary.health
    faults = {k: v for k, v in summary.injected.items()
              if any(n for key, n in v.items() if key not in ("frames_sent", "readings_sent",
                                                             "commands"))}
    print(f"hil simulate: world {world.name}, seed {seed}, {summary.duration_s:.1f} s "
          f"simulated in {summary.wall_s:.1f} s "
          f"({summary.duration_s / max(summary.wall_s, 1e-9):.1f}x real time)"
          f"{' on the wall clock' if args.realtime else ''}")
    can_frames = h.get("encoders", {}).get("frames", 0)
    print(f"hil simulate: {can_frames} CAN frames, {c.get('/camera/image', 0)} camera frames,"
          f" {c.get('/ptz/state', 0)} PTZ positions, {c.get('/ultrasound/range', 0)} "
          f"ranges, {summary.sweep['moves']} head moves ({summary.sweep['failures']} failed), "
          f"{c.get('/groundtruth/pose', 0)} true poses")
    if faults:
        print(f"hil simulate: injected faults {faults}")
    print(f"hil simulate: wrote {out}")
    return 0
