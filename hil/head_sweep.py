"""The head's search for landmarks: sweep the PTZ head back and forth through the real
:class:`drivers.ptz.driver.PtzDriver`.

:class:`HeadSweep` is a small state machine with no clock of its own: ``tick(now_ns)`` is
called by whoever runs the driver (the field simulator's stepped loop, or a thread on the
wall clock) and issues the next ``move_to_nowait`` when the previous move completed and the
dwell at the end of the sweep is over: first to ``pan_min_rad``, then to ``pan_max_rad``, and
so on, at ``speed_rad_s``, at the pattern's fixed tilt and zoom. A move that fails (a timeout,
a refusal, the link down) is counted and retried ``retry_s`` later, towards the same end.
:meth:`next_deadline_ns` says when it next wants to be ticked (a stepped loop jumps there).

Every command it issues is handed to ``on_command(now_ns, name, kwargs)`` *before* it is
issued; the field simulator logs them on ``/ptz/commands`` (:data:`COMMAND_TOPIC`,
``foxglove.Log`` whose ``message`` is ``{"command": name, "args": kwargs}`` in JSON), so that a
replay can issue the same commands at the same times and the unchanged driver asks the
recorded head the recorded questions (:func:`command_record`, :func:`parse_command`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.ptz.driver import PendingCommand, PtzDriver
from drivers.ptz.errors import PtzRangeError

LOG = logging.getLogger(__name__)
NS = 1_000_000_000
COMMAND_TOPIC = "/ptz/commands"
COMMAND_LOG_NAME = "hil.head_sweep"
#: the driver calls a logged command may name (their ``*_nowait`` form is issued)
REPLAYABLE = frozenset({"move_to", "drive", "stop_motion", "home", "preset", "query"})
#: logged when the recording shut the driver down (a replay shuts its driver down then, so it
#: sends the same stop at the same point of the conversation)
SHUTDOWN = "shutdown"

CommandSink = Callable[[int, str, dict[str, Any]], None]


@dataclass(frozen=True)
class Sweep:
    """A sweep pattern in SI units (the world file's ``[head]``)."""

    pan_min_rad: float
    pan_max_rad: float
    speed_rad_s: float
    tilt_rad: float = 0.0
    zoom_ratio: float = 1.0
    dwell_s: float = 0.5


class HeadSweep:
    """Sweeps ``driver``'s head (module docstring)."""

    def __init__(self, driver: PtzDriver, sweep: Sweep, *, on_command: CommandSink | None = None,
                 retry_s: float = 1.0) -> None:
        profile = driver.profile
        for name, value in (("pan_min_rad", sweep.pan_min_rad), ("pan_max_rad", sweep.pan_max_rad)):
            try:
                profile.pan.to_units(value)
            except PtzRangeError as exc:
                raise PtzRangeError(f"head sweep {name}: {exc}") from None
        profile.tilt.to_units(sweep.tilt_rad)
        profile.zoom.to_units(sweep.zoom_ratio)
        self.driver = driver
        self.sweep = sweep
        self.on_command = on_command
        self.retry_ns = round(retry_s * NS)
        self._pending: PendingCommand | None = None
        self._towards_max = False  # the first move goes to pan_min
        self._next_ns: int | None = None  # None: move as soon as ticked
        self.moves = 0  #: moves issued
        self.completed = 0
        self.failures = 0
        self.last_error: str | None = None

    def next_deadline_ns(self) -> int | None:
        """When :meth:`tick` has something to do without a driver event (None: only after the
        pending move finishes, or at once if nothing is pending and no wait is set)."""
        return None if self._pending is not None else self._next_ns

    def tick(self, now_ns: int) -> None:
        pending = self._pending
        if pending is not None:
            if not pending.done:
                return
            self._pending = None
            if pending.error is not None:
                self.failures += 1
                self.last_error = str(pending.error)
                LOG.debug("head sweep: move failed (%s); again in %.3g s", pending.error,
                          self.retry_ns / NS)
                self._next_ns = now_ns + self.retry_ns
            else:
                self.completed += 1
                self._towards_max = not self._towards_max
                self._next_ns = now_ns + round(self.sweep.dwell_s * NS)
        if self._next_ns is not None and now_ns < self._next_ns:
            return
        s = self.sweep
        kwargs = {"pan_rad": s.pan_max_rad if self._towards_max else s.pan_min_rad,
                  "tilt_rad": s.tilt_rad, "zoom_ratio": s.zoom_ratio,
                  "speed_rad_s": s.speed_rad_s}
        if self.on_command is not None:
            self.on_command(now_ns, "move_to", dict(kwargs))
        self._next_ns = None
        self.moves += 1
        self._pending = self.driver.move_to_nowait(**kwargs)


def command_record(name: str, kwargs: Mapping[str, Any]) -> str:
    """The JSON text of a logged command."""
    return json.dumps({"command": name, "args": dict(kwargs)}, sort_keys=True)


def parse_command(text: str) -> tuple[str, dict[str, Any]]:
    """(name, kwargs) of a logged command; ValueError if it is not one :data:`REPLAYABLE`."""
    data = json.loads(text)
    if not isinstance(data, dict) or data.get("command") not in REPLAYABLE | {SHUTDOWN} or \
            not isinstance(
            data.get("args", {}), dict):
        raise ValueError(f"not a PTZ command record: {text[:80]!r}")
    return str(data["command"]), dict(data.get("args", {}))


def issue(driver: PtzDriver, name: str, kwargs: Mapping[str, Any]) -> PendingCommand:
    """Issue a logged command on ``driver`` (its ``*_nowait`` form)."""
    if name not in REPLAYABLE:
        raise ValueError(f"not a replayable PTZ command: {name!r}")
    method: Callable[..., PendingCommand] = getattr(driver, f"{name}_nowait")
    return method(**kwargs)
