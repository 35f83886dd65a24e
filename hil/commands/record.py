"""``hil record``: drivers live to MCAP (raw and decoded topics), simulators by default."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.config import ConfigFileError, load_config
from hil.runtime import RecordPlan, RecordSession

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "record_sim.toml"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("record", help="record the drivers live to MCAP (simulators by default)")
    p.add_argument("--config", default=str(DEFAULT_CONFIG),
                   help="TOML/JSON config (default: the built-in simulator config)")
    p.add_argument("-o", "--out", required=True, help="output .mcap file")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to record (default: the config's, else until Ctrl-C)")
    p.set_defaults(func=run)


def _progress(session: RecordSession, elapsed_s: float, duration_s: float | None) -> str:
    h = session.health()
    tap = h.get("tap", {})
    enc = h.get("encoders", {})
    us = h.get("rangefinder", {})
    total = f"/{duration_s:.1f}" if duration_s is not None else ""
    return (f"hil record: {elapsed_s:5.1f}{total} s  raw frames {tap.get('frames', 0)} "
            f"chunks {tap.get('chunks', 0)}  odometry {session.counts['odometry']}  "
            f"ranges {session.counts['ranges']}  faults enc "
            f"{enc.get('checksum_failures', 0) + enc.get('counter_gaps', 0)} us "
            f"{us.get('junk_bytes', 0) + us.get('invalid', 0)}")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() != ".mcap":
        raise ConfigFileError(f"{out}: output must be a .mcap file")
    plan = RecordPlan.from_config(load_config(args.config))
    duration = args.duration if args.duration is not None else plan.duration_s
    if duration is not None and duration <= 0:
        raise ConfigFileError(f"--duration must be > 0, got {duration}")
    tty = sys.stderr.isatty()
    interrupted = False
    with RecordSession(plan, out) as session:
        start = time.monotonic()
        next_diag = start + plan.diagnostics_interval_s
        try:
            while True:
                elapsed = time.monotonic() - start
                if duration is not None and elapsed >= duration:
                    break
                line = _progress(session, elapsed, duration)
                print(("\r" + line) if tty else line, end="" if tty else "\n",
                      file=sys.stderr, flush=True)
                now = time.monotonic()
                if now >= next_diag:
                    session.write_diagnostics()
                    next_diag = now + plan.diagnostics_interval_s
                wait = plan.progress_interval_s
                if duration is not None:
                    wait = min(wait, max(0.0, duration - elapsed))
                time.sleep(wait)
        except KeyboardInterrupt:
            interrupted = True
        final = _progress(session, time.monotonic() - start, duration)
    if tty:
        print(file=sys.stderr)
    c = session.counts
    print(f"{final}\nhil record: wrote {out} ({c['odometry']} odometry, {c['ranges']} ranges, "
          f"{c['diagnostics']} diagnostics, {c['write_errors']} write errors)"
          + (" - stopped by Ctrl-C, log complete" if interrupted else ""))
    return 0
