"""Injected time for mocks and simulators: a monotonic clock plus a sleep.

Replay and simulators never read the wall clock themselves; they take a :class:`Timebase`.
:class:`RealTimebase` is the host's monotonic clock, :class:`ManualTimebase` is a test clock
whose ``sleep`` advances time instantly (so real-time replay runs in zero wall time and
deterministically). A :class:`ManualTimebase` is also a ``hil_base.clock.Clock`` (``now_ns``):
the field simulator gives one instance to its simulators (PTZ head, camera) *and* to the
drivers and the recorder's tap, and moves it with :meth:`ManualTimebase.set_ns` from event to
event (docs/pipeline.md, "The field simulator's clock").
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Timebase(Protocol):
    """A monotonic clock in integer nanoseconds and a way to wait on it."""

    def now_ns(self) -> int: ...

    def sleep(self, seconds: float) -> None: ...


class RealTimebase:
    """The host's monotonic clock (``time.monotonic_ns``) and ``time.sleep``."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class ManualTimebase:
    """A test clock: ``sleep(s)`` advances ``now_ns`` by ``s`` at once. Thread-safe."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = int(start_ns)
        self._lock = threading.Lock()
        self.slept_s = 0.0  #: total seconds "slept", for tests

    def now_ns(self) -> int:
        # one read of one attribute, which every writer replaces whole under the lock: no lock
        # needed to read it (the replay asks about 90 000 times a run)
        return self._now_ns

    def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            return
        with self._lock:
            self._now_ns += round(seconds * 1e9)
            self.slept_s += seconds

    def advance(self, seconds: float) -> None:
        """Move time forward without counting it as sleep."""
        with self._lock:
            self._now_ns += round(seconds * 1e9)

    def set_ns(self, now_ns: int) -> None:
        """Jump to ``now_ns`` exactly (never back; not counted as sleep): how a stepped run
        (the field simulator, the replay stages) moves the time base that its simulators and
        drivers share from one event to the next."""
        with self._lock:
            if now_ns < self._now_ns:
                raise ValueError(f"ManualTimebase cannot go back from {self._now_ns} to {now_ns}")
            self._now_ns = int(now_ns)
