"""``hil record``: drivers live to MCAP (raw and decoded topics), simulators by default.

The log is written to ``OUT.part`` (fsynced as it is written) and renamed to ``OUT`` when the
recording ends cleanly: the duration is reached, Ctrl-C (exit 0), SIGTERM (exit 143) or SIGHUP
(exit 129); each closes a complete, indexed log. A SIGKILL or power cut leaves ``OUT.part``:
``hil log recover OUT.part -o OUT`` makes the complete file. See :mod:`hil.outputs`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from hil.argtypes import positive_seconds
from hil.commands._live import check_duration, run_live
from hil.config import load_config
from hil.live_view import add_live_view_argument
from hil.outputs import add_force_argument, check_live_output

if TYPE_CHECKING:
    from hil.runtime import RecordSession

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "record_sim.toml"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("record", help="record the drivers live to MCAP (simulators by default)")
    p.add_argument("--config", default=str(DEFAULT_CONFIG),
                   help="TOML/JSON config (default: the built-in simulator config)")
    p.add_argument("-o", "--out", required=True, help="output .mcap file")
    p.add_argument("--duration", type=positive_seconds, default=None,
                   help="seconds to record (default: the config's, else until Ctrl-C)")
    add_live_view_argument(p)
    add_force_argument(p, help="replace OUT (and a leftover OUT.part of a killed recording)")
    p.set_defaults(func=run)


def _progress(session: RecordSession, elapsed_s: float, duration_s: float | None) -> str:
    h = session.health()
    tap = h.get("tap", {})
    total = f"/{duration_s:.1f}" if duration_s is not None else ""
    counts = "  ".join(f"{label} {n}" for label, n in session.counts.items()
                       if label not in ("diagnostics", "write_errors"))
    faults = " ".join(f"{key} {drv.health().fault_count()}"
                      for key, drv in session.devices.items())
    return (f"hil record: {elapsed_s:5.1f}{total} s  raw frames {tap.get('frames', 0)} "
            f"chunks {tap.get('chunks', 0)}  {counts}  faults {faults}")


def run(args: argparse.Namespace) -> int:
    from hil.runtime import RecordPlan, RecordSession

    out = Path(args.out)
    part = check_live_output(out, force=args.force, inputs=[args.config])
    plan = RecordPlan.from_config(load_config(args.config))
    duration = check_duration(args.duration if args.duration is not None else plan.duration_s)
    done = run_live(lambda: RecordSession(plan, part), part, out, name="hil record",
                    force=args.force, duration_s=duration,
                    diagnostics_interval_s=plan.diagnostics_interval_s,
                    progress_interval_s=plan.progress_interval_s,
                    progress=lambda session, elapsed_s: _progress(session, elapsed_s, duration),
                    live_view=args.live_view)
    written = ", ".join(f"{n} {label.replace('_', ' ')}"
                        for label, n in done.session.counts.items())
    print(f"{done.final}\nhil record: wrote {out} ({written}){done.how()}")
    line = done.live_view_line("hil record")
    if line is not None:
        print(line)
    return done.exit_code()
