"""``hil record``: drivers live to MCAP (raw and decoded topics), simulators by default.

The log is written to ``OUT.part`` (fsynced as it is written) and renamed to ``OUT`` when the
recording ends cleanly: the duration is reached, Ctrl-C (exit 0), SIGTERM (exit 143) or SIGHUP
(exit 129); each closes a complete, indexed log. A SIGKILL or power cut leaves ``OUT.part``:
``hil log recover OUT.part -o OUT`` makes the complete file. See :mod:`hil.outputs`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from hil.argtypes import positive_seconds
from hil.config import ConfigFileError, load_config
from hil.outputs import add_force_argument, check_live_output, commit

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


def record_loop(
    session: RecordSession,
    duration_s: float | None,
    *,
    diagnostics_interval_s: float,
    progress_interval_s: float,
    on_progress: Callable[[float], None],
    monotonic: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Until ``duration_s`` (None: until interrupted): ``on_progress(elapsed_s)`` every
    ``progress_interval_s`` from the start, ``session.write_diagnostics()`` every
    ``diagnostics_interval_s`` after it, each on its own fixed-rate schedule (a late tick does
    not shift the next ones; ticks missed while stalled are skipped, not bunched)."""
    start = monotonic()
    next_progress = start
    next_diag = start + diagnostics_interval_s
    end = None if duration_s is None else start + duration_s
    while True:
        now = monotonic()
        if end is not None and now >= end:
            return
        if now >= next_progress:
            on_progress(now - start)
            next_progress = _next_tick(next_progress, progress_interval_s, now)
        if now >= next_diag:
            session.write_diagnostics()
            next_diag = _next_tick(next_diag, diagnostics_interval_s, now)
        wake = min(next_progress, next_diag) if end is None else min(next_progress, next_diag,
                                                                      end)
        sleep(max(0.0, wake - monotonic()))


def _next_tick(tick: float, interval: float, now: float) -> float:
    tick += interval
    if tick <= now:  # stalled past whole intervals: resume on the schedule, skip the missed
        tick += ((now - tick) // interval + 1) * interval
    return tick


def run(args: argparse.Namespace) -> int:
    from hil.runtime import RecordPlan, RecordSession
    from hil.signals import StopSignal, shielded

    out = Path(args.out)
    part = check_live_output(out, force=args.force, inputs=[args.config])
    plan = RecordPlan.from_config(load_config(args.config))
    duration = args.duration if args.duration is not None else plan.duration_s
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigFileError(f"duration must be a finite number > 0 s, got {duration}")
    tty = sys.stderr.isatty()
    interrupted: KeyboardInterrupt | None = None
    started = False
    try:
        with RecordSession(plan, part) as session:
            started = True
            start = time.monotonic()

            def show(elapsed_s: float) -> None:
                line = _progress(session, elapsed_s, duration)
                print(("\r" + line) if tty else line, end="" if tty else "\n",
                      file=sys.stderr, flush=True)

            try:
                record_loop(session, duration,
                            diagnostics_interval_s=plan.diagnostics_interval_s,
                            progress_interval_s=plan.progress_interval_s, on_progress=show)
            except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM / SIGHUP (hil.signals)
                interrupted = exc
            with shielded():  # a second signal must not cut the log short
                final = _progress(session, time.monotonic() - start, duration)
                session.close()
    except BaseException:
        if not started:  # failed while opening: nothing was recorded
            part.unlink(missing_ok=True)
        raise
    commit(part, out, force=args.force)
    if tty:
        print(file=sys.stderr)
    c = session.counts
    written = ", ".join(f"{n} {label.replace('_', ' ')}" for label, n in c.items())
    how = ""
    if interrupted is not None:
        by = interrupted.name if isinstance(interrupted, StopSignal) else "Ctrl-C"
        how = f" - stopped by {by}, log complete"
    print(f"{final}\nhil record: wrote {out} ({written}){how}")
    if isinstance(interrupted, StopSignal):
        return interrupted.exit_code
    return 0
