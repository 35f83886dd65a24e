"""The skeleton ``hil record`` and ``hil run`` share: a session on ``OUT.part``, a fixed-rate
loop (progress, diagnostics, an optional tick), Ctrl-C / SIGTERM / SIGHUP ending it cleanly, a
shielded close, then the rename to ``OUT`` (:mod:`hil.outputs`).

A session is a context manager with ``write_diagnostics()`` and ``close()``; ``tick()`` is
called every ``tick_s`` when given (``hil run``: the head's sweep and the device watch).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from hil.config import ConfigFileError
from hil.live_view import FoxgloveLiveView, open_live_view
from hil.outputs import OutputError, commit


class LoopSession(Protocol):
    """What :func:`session_loop` needs of a session."""

    def write_diagnostics(self) -> None: ...

    def close(self) -> None: ...


def check_duration(duration_s: float | None) -> float | None:
    """``duration_s`` if None or a finite number > 0; else :class:`ConfigFileError`."""
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigFileError(f"duration must be a finite number > 0 s, got {duration_s}")
    return duration_s


def next_tick(tick: float, interval: float, now: float) -> float:
    """The next tick of a fixed-rate schedule after ``tick``; ticks missed while stalled are
    skipped (resumed on the schedule), not bunched."""
    tick += interval
    if tick <= now:
        tick += ((now - tick) // interval + 1) * interval
    return tick


def session_loop(
    session: LoopSession,
    duration_s: float | None,
    *,
    diagnostics_interval_s: float,
    progress_interval_s: float,
    on_progress: Callable[[float], None],
    tick: Callable[[], None] | None = None,
    tick_s: float = 0.01,
    monotonic: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Until ``duration_s`` (None: until interrupted): ``tick()`` every pass (at most
    ``tick_s`` apart) when given, ``on_progress(elapsed_s)`` every ``progress_interval_s`` from
    the start, ``session.write_diagnostics()`` every ``diagnostics_interval_s`` after it, each
    on its own fixed-rate schedule (a late tick does not shift the next ones). A session with
    a ``check_output()`` has it called every pass: it raises (OSError) when the output can no
    longer be written, which ends the loop at once rather than at the end of the duration."""
    check = getattr(session, "check_output", None)
    start = monotonic()
    next_progress = start
    next_diag = start + diagnostics_interval_s
    end = None if duration_s is None else start + duration_s
    while True:
        now = monotonic()
        if end is not None and now >= end:
            return
        if check is not None:
            check()
        if tick is not None:
            tick()
        if now >= next_progress:
            on_progress(now - start)
            next_progress = next_tick(next_progress, progress_interval_s, now)
        if now >= next_diag:
            session.write_diagnostics()
            next_diag = next_tick(next_diag, diagnostics_interval_s, now)
        wake = min(next_progress, next_diag)
        if tick is not None:
            wake = min(wake, now + tick_s)
        if end is not None:
            wake = min(wake, end)
        sleep(max(0.0, wake - monotonic()))


@dataclass
class LiveOutcome:
    """What :func:`run_live` returns: the closed session, the last progress line and the
    interrupt that ended it (None: the duration)."""

    session: Any
    final: str
    interrupted: KeyboardInterrupt | None
    #: :meth:`hil.live_view.FoxgloveLiveView.report` with ``--live-view``, else None
    live_view: dict[str, Any] | None = None

    def live_view_line(self, name: str) -> str | None:
        """The summary line of the live view (None without one)."""
        r = self.live_view
        if r is None:
            return None
        return (f"{name}: live view {r['url']}: {r['messages']} messages on {r['channels']} "
                f"topics sent, {r['errors']} failed")

    def how(self) -> str:
        """`` - stopped by SIGTERM, log complete`` or empty."""
        from hil.signals import StopSignal

        if self.interrupted is None:
            return ""
        by = self.interrupted.name if isinstance(self.interrupted, StopSignal) else "Ctrl-C"
        return f" - stopped by {by}, log complete"

    def exit_code(self) -> int:
        from hil.signals import StopSignal

        if isinstance(self.interrupted, StopSignal):
            return self.interrupted.exit_code
        return 0


def run_live(
    make_session: Callable[[], AbstractContextManager[Any]],
    part: Path,
    out: Path,
    *,
    name: str,
    force: bool,
    duration_s: float | None,
    diagnostics_interval_s: float,
    progress_interval_s: float,
    progress: Callable[[Any, float], str],
    tick_s: float | None = None,
    live_view: str | None = None,
) -> LiveOutcome:
    """Make and open the session (writing ``part``), loop (:func:`session_loop`; ``tick_s``
    given: ``session.tick()`` that often), show ``progress(session, elapsed_s)`` on stderr (one
    line rewritten on a terminal), close it shielded from a second signal, rename ``part`` to
    ``out``. A session that fails to open leaves no ``part``. ``live_view`` (``[HOST:]PORT``):
    every message the session records is also served to Foxglove (:mod:`hil.live_view`; the
    session's ``message_listeners``), from before the session opens until it is closed."""
    view = open_live_view(live_view, name=name)
    try:
        if view is not None:
            print(f"{name}: live view on {view.url} (Foxglove: Open connection, Foxglove "
                  "WebSocket)", file=sys.stderr, flush=True)
        done = _run_session(make_session, view, part, out, force=force, duration_s=duration_s,
                            diagnostics_interval_s=diagnostics_interval_s,
                            progress_interval_s=progress_interval_s, progress=progress,
                            tick_s=tick_s)
    finally:
        if view is not None:
            view.close()
    if view is not None:
        done.live_view = view.report()
    return done


def _run_session(
    make_session: Callable[[], AbstractContextManager[Any]],
    view: FoxgloveLiveView | None,
    part: Path,
    out: Path,
    *,
    force: bool,
    duration_s: float | None,
    diagnostics_interval_s: float,
    progress_interval_s: float,
    progress: Callable[[Any, float], str],
    tick_s: float | None,
) -> LiveOutcome:
    from hil.signals import shielded

    tty = sys.stderr.isatty()
    interrupted: KeyboardInterrupt | None = None
    started = False
    made = make_session()
    if view is not None:
        made.message_listeners.append(view.publish)  # type: ignore[attr-defined]
    try:
        with made as session:
            started = True
            start = time.monotonic()

            def show(elapsed_s: float) -> None:
                line = progress(session, elapsed_s)
                print(("\r" + line) if tty else line, end="" if tty else "\n",
                      file=sys.stderr, flush=True)

            try:
                session_loop(session, duration_s,
                             diagnostics_interval_s=diagnostics_interval_s,
                             progress_interval_s=progress_interval_s, on_progress=show,
                             tick=session.tick if tick_s is not None else None,
                             tick_s=tick_s if tick_s is not None else 0.01)
            except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM / SIGHUP (hil.signals)
                interrupted = exc
            with shielded():  # a second signal must not cut the log short
                elapsed = time.monotonic() - start
                session.close()
                final = progress(session, elapsed)
    except OSError as exc:  # the disk is full, the output's file system went away, ...
        if not started:  # failed while opening: nothing was recorded
            part.unlink(missing_ok=True)
            raise
        if not part.exists():
            raise
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise OutputError(f"{part}: the recording stopped ({reason}); what reached the disk is "
                          f"kept: 'hil log recover {part} -o {out}' makes the complete file "
                          "of it") from exc
    except BaseException:
        if not started:  # failed while opening: nothing was recorded
            part.unlink(missing_ok=True)
        raise
    commit(part, out, force=force)
    if tty:
        print(file=sys.stderr)
    return LiveOutcome(session, final, interrupted)
