"""``hil run --config robot.toml -o LOG.mcap``: the pipeline live (docs/pipeline.md, "hil run").

The devices of the config as ``hil record`` opens them (every raw byte and frame logged), the
head's sweep, the perception and the SLAM, all written to one MCAP while it runs. The log is
``OUT.part`` until the run ends cleanly (the duration, Ctrl-C: exit 0, SIGTERM: 143, SIGHUP:
129), then renamed; a killed run leaves ``OUT.part`` for ``hil log recover``. A device missing
at start: exit 2 with one line (``optional = true`` in its table: retried with back-off). A
device that disappears during the run is counted on ``/diagnostics`` and in the summary; the
run goes on.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.argtypes import positive_seconds
from hil.commands._live import check_duration, run_live
from hil.config import load_config
from hil.live_view import add_live_view_argument
from hil.outputs import add_force_argument, check_live_output

if TYPE_CHECKING:
    from hil.pipeline.live import LiveSession

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "run_sim.toml"
TICK_S = 0.01  #: the sweep and the device watch run this often


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "run", help="the pipeline live: devices -> perception -> SLAM to one MCAP",
        description="Runs the devices of the config (as hil record), sweeps the PTZ head, "
        "perceives the landmarks in the camera frames and runs EKF-SLAM on them live; raw, "
        "decoded and SLAM topics go to one MCAP as they come. The default config runs the "
        "yard world's robot on the simulators in real time (no hardware).")
    p.add_argument("--config", default=str(DEFAULT_CONFIG),
                   help="TOML/JSON config (default: the built-in simulated field, "
                   "hil/configs/run_sim.toml)")
    p.add_argument("-o", "--out", required=True, help="output .mcap file")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                   help="seconds to run (default: the config's [record] duration_s, else "
                   "until Ctrl-C)")
    add_live_view_argument(p)
    add_force_argument(p, help="replace OUT (and a leftover OUT.part of a killed run)")
    p.set_defaults(func=run)


def _ms(part: dict[str, Any], key: str) -> str:
    return f"{part[key]:.1f}" if key in part else "-"


def latency_line(summary: dict[str, Any]) -> str:
    """``frame -> pose latency p50 X ms, p99 Y ms (n decisions; pointing wait ..., ...)``."""
    t = summary.get("total", {})
    if not t.get("n"):
        return "frame -> pose latency: no decision from a frame"
    parts = ", ".join(f"{name} {_ms(summary[name], 'p50_ms')}" for name in
                      ("pointing", "perception", "order", "slam"))
    return (f"frame -> pose latency p50 {_ms(t, 'p50_ms')} ms, p99 {_ms(t, 'p99_ms')} ms, "
            f"max {_ms(t, 'max_ms')} ms over {t['n']} decisions (p50 of its parts, ms: {parts})")


def _progress(session: LiveSession, elapsed_s: float, duration_s: float | None) -> str:
    total = f"/{duration_s:.1f}" if duration_s is not None else ""
    p = session.pipeline
    c = p.counts if p is not None else {}
    lost = session.watch.lost_count() if session.watch is not None else 0
    return (f"hil run: {elapsed_s:5.1f}{total} s  frames {c.get('frames', 0)}  decisions "
            f"{c.get('decisions', 0)}  landmarks {c.get('landmarks', 0)}  devices lost {lost}")


def run(args: argparse.Namespace) -> int:
    from hil.pipeline.live import LiveSession, RunPlan

    out = Path(args.out)
    part = check_live_output(out, force=args.force, inputs=[args.config])
    plan = RunPlan.from_config(load_config(args.config))
    duration = check_duration(
        args.duration if args.duration is not None else plan.record.duration_s)
    done = run_live(lambda: LiveSession(plan, part), part, out, name="hil run",
                    force=args.force, duration_s=duration,
                    diagnostics_interval_s=plan.record.diagnostics_interval_s,
                    progress_interval_s=plan.record.progress_interval_s,
                    progress=lambda session, elapsed_s: _progress(session, elapsed_s, duration),
                    tick_s=TICK_S, live_view=args.live_view)
    print(done.final)
    for line in summary_lines(done.session):
        print(line)
    view_line = done.live_view_line("hil run")
    if view_line is not None:
        print(view_line)
    print(f"hil run: wrote {out}{done.how()}")
    sys.stdout.flush()
    return done.exit_code()


def summary_lines(session: LiveSession) -> list[str]:
    """The summary: what was written, the SLAM, the devices lost, the faults, the latency."""
    h = session.health()
    p = h.get("pipeline", {})
    pc, per, stream = p.get("pipeline", {}), p.get("perception", {}), p.get("stream", {})
    tap = h.get("tap", {})
    lines = [
        f"hil run: raw {tap.get('frames', 0)} CAN frames, {tap.get('chunks', 0)} serial "
        f"chunks; decoded {', '.join(f'{n} {k}' for k, n in session.counts.items())}",
        f"hil run: SLAM ({session.run_plan.slam.da}) {pc.get('decisions', 0)} decisions, "
        f"{pc.get('landmarks', 0)} landmarks, {pc.get('steps', 0)} steps "
        f"({pc.get('late_steps', 0)} late, left out), {pc.get('dead_reckoned_poses', 0)} "
        f"dead-reckoned poses; sets left out where the pose was not known: "
        f"{pc.get('sets_in_odometry_gap', 0)} in an odometry gap, "
        f"{pc.get('sets_without_odometry', 0)} without odometry; "
        f"perceived {per.get('frames', 0)} of {pc.get('frames', 0)} frames, "
        f"{per.get('observations', 0)} observations",
    ]
    lost = {k: v for k, v in h.get("devices_lost", {}).items() if v["lost"]}
    lines.append("hil run: devices lost during the run: " + (", ".join(
        f"{k} {v['lost']}x ({v['lost_s']:.1f} s, {'back' if v['present'] else 'still gone'})"
        for k, v in lost.items()) if lost else "none"))
    faults = {key: drv.health().fault_count() for key, drv in session.devices.items()}
    left_out = {k: v for k, v in per.items() if k.startswith("frames_") and v}
    lines.append(f"hil run: device faults {faults}; frames left out {left_out or 'none'}; "
                 f"stream left out {stream.get('dropped') or 'nothing'}")
    if "error" in p:
        lines.append(f"hil run: pipeline error (counted, the run went on): {p['error']}")
    lines.append("hil run: " + latency_line(p.get("latency", {})))
    return lines
