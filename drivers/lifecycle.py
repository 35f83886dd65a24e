"""Shared driver lifecycle (ros2_control style) and the reopen-with-back-off loop.

Public API (stable)::

    class LifecycleState(StrEnum): UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED
    ReopenPolicy(initial_s=0.1, max_s=5.0, factor=2.0, still_down_log_s=60.0)   # validated
    Backoff(initial_s=0.1, max_s=5.0, factor=2.0) / Backoff.from_policy(policy)
        .next_delay_s() -> float; .reset(); .attempts -> int
    LinkCounters   # failures, reopen_count, reopen_failures (typed fields)
    class PollingDriver: configure() / activate() / deactivate() / shutdown(), context manager,
        poll(timeout_s) -> list[event] (subclass hook), start() / stop() receive thread
    class ReopeningDriver(PollingDriver[E], Generic[E, T]): a PollingDriver owning a transport
        T that it reopens with back-off; .link -> LinkCounters, .link_up -> bool

``PollingDriver.start()`` runs ``poll(poll_interval_s)`` in a daemon thread until ``stop()``,
``deactivate()`` or ``shutdown()``; anything escaping ``poll`` is logged and counted as
``loop_errors``, never ends the thread. Without threads, call ``poll()`` yourself (replay).

``ReopeningDriver`` is the one copy of the reopen loop (encoders, rangefinder, and the PTZ head
next): a subclass implements ``_release_transport`` (and optionally ``_prepare_transport``,
``_on_link_lost``, ``_on_link_reopened``); its ``_poll`` gets the transport from
``_link_transport()`` (None while down), calls ``_link_failed(reason)`` when the transport
fails and ``_link_ok()`` when data decodes. A failure closes the transport and schedules the
next open ``initial_s`` later on the injected clock, doubling up to ``max_s``; the back-off
resets at ``_link_ok()``. Logging: one WARNING when the link goes down, DEBUG for each failed
attempt, a WARNING reminder every ``still_down_log_s`` while it stays down, INFO when it is back.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from types import TracebackType
from typing import ClassVar, Generic, Self, TypeVar

from drivers.errors import ConfigError, LifecycleError
from hil_base.checks import Real, check_fields, rule
from hil_base.clock import Clock
from hil_base.ratelimit import RateLimitedLog

LOG = logging.getLogger(__name__)

E = TypeVar("E")
T = TypeVar("T")


class LifecycleState(StrEnum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


@dataclass(frozen=True, slots=True)
class ReopenPolicy:
    """When to try a failed transport again: ``initial_s``, then doubling (``factor``) up to
    ``max_s``; while down, a WARNING reminder every ``still_down_log_s`` (injected clock)."""

    initial_s: float = rule(Real("s", gt=0), 0.1)
    max_s: float = rule(Real("s", gt=0), 5.0)
    factor: float = rule(Real("", ge=1), 2.0)
    still_down_log_s: float = rule(Real("s", gt=0), 60.0)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "reopen back-off")
        if self.max_s < self.initial_s:
            raise ConfigError(f"reopen back-off: max_s must be >= initial_s ({self.initial_s} s)"
                              f", got {self.max_s} s")


class Backoff:
    """Exponential back-off: initial_s, initial_s*factor, ... capped at max_s.

    Bad values raise :class:`~drivers.errors.ConfigError` (a ``ValueError``) naming the key."""

    def __init__(self, initial_s: float = 0.1, max_s: float = 5.0, factor: float = 2.0) -> None:
        policy = ReopenPolicy(initial_s, max_s, factor)
        self.initial_s, self.max_s, self.factor = policy.initial_s, policy.max_s, policy.factor
        self.attempts = 0

    @classmethod
    def from_policy(cls, policy: ReopenPolicy) -> Backoff:
        return cls(policy.initial_s, policy.max_s, policy.factor)

    def next_delay_s(self) -> float:
        delay = min(self.max_s, self.initial_s * self.factor**self.attempts)
        self.attempts += 1
        return delay

    def reset(self) -> None:
        self.attempts = 0


class PollingDriver(Generic[E]):
    """Lifecycle, context manager and optional receive thread around a ``poll`` method.

    Subclasses implement ``_on_configure``, ``_on_activate``, ``_on_deactivate``,
    ``_on_shutdown`` and ``_poll(timeout_s) -> list[E]``.
    """

    poll_interval_s: float = 0.05

    def __init__(self) -> None:
        self._state = LifecycleState.UNCONFIGURED
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._poll_lock = threading.Lock()
        self.loop_errors = 0
        self._loop_errors_seen: set[str] = set()
        self._loop_error_log = RateLimitedLog(LOG, 10.0)  # repeats: one line per 10 s

    @property
    def state(self) -> LifecycleState:
        return self._state

    # lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        if self._state is not LifecycleState.UNCONFIGURED:
            raise LifecycleError(f"configure() in state {self._state}")
        self._on_configure()
        self._state = LifecycleState.INACTIVE

    def activate(self) -> None:
        if self._state is LifecycleState.UNCONFIGURED:
            self.configure()
        if self._state is LifecycleState.ACTIVE:
            return
        if self._state is not LifecycleState.INACTIVE:
            raise LifecycleError(f"activate() in state {self._state}")
        self._on_activate()
        self._state = LifecycleState.ACTIVE

    def deactivate(self) -> None:
        if self._state is not LifecycleState.ACTIVE:
            return
        self.stop()
        self._on_deactivate()
        self._state = LifecycleState.INACTIVE

    def shutdown(self) -> None:
        """Idempotent: stops the thread, releases the transport, ends in FINALIZED."""
        if self._state is LifecycleState.FINALIZED:
            return
        self.deactivate()
        self._on_shutdown()
        self._state = LifecycleState.FINALIZED

    close = shutdown

    def __enter__(self) -> Self:
        self.activate()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()

    # receive -----------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> list[E]:
        """Process what arrives within ``timeout_s``; return (and emit) the events."""
        if self._state is not LifecycleState.ACTIVE:
            raise LifecycleError(f"poll() in state {self._state}; call activate() first")
        with self._poll_lock:
            return self._poll(timeout_s)

    def start(self) -> None:
        """Run the receive loop in a daemon thread (activates first if needed)."""
        self.activate()
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the receive thread (no-op without one)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                with self._poll_lock:
                    self._poll(self.poll_interval_s)
            except Exception as exc:
                self.loop_errors += 1
                key = type(exc).__name__
                if key not in self._loop_errors_seen:  # its traceback once per type ...
                    self._loop_errors_seen.add(key)
                    LOG.exception("%s receive loop error (%d so far)", type(self).__name__,
                                  self.loop_errors)
                else:  # ... then one line per type and 10 s
                    self._loop_error_log.log(logging.ERROR, key,
                                             "%s receive loop error (%d so far): %s: %s",
                                             type(self).__name__, self.loop_errors, key, exc)
                self._stop.wait(self.poll_interval_s)
            if self._idle_wait_s() > 0:
                self._stop.wait(self._idle_wait_s())

    # hooks -------------------------------------------------------------------------------
    def _idle_wait_s(self) -> float:
        """Seconds the thread should sleep after a poll (e.g. while waiting to reopen)."""
        return 0.0

    def _on_configure(self) -> None: ...

    def _on_activate(self) -> None: ...

    def _on_deactivate(self) -> None: ...

    def _on_shutdown(self) -> None: ...

    def _poll(self, timeout_s: float) -> list[E]:
        raise NotImplementedError


@dataclass(slots=True)
class LinkCounters:
    """What happened to a driver's transport (counts)."""

    failures: int = 0  #: the open transport failed and was closed
    reopen_count: int = 0  #: reopened after a failure (or after a failed first open)
    reopen_failures: int = 0  #: open attempts that failed (the first open included)


class ReopeningDriver(PollingDriver[E], Generic[E, T]):
    """A :class:`PollingDriver` that owns a transport ``T`` and reopens it with back-off.

    ``transport`` is the open transport to start with (None: open it with ``factory`` at
    :meth:`activate`); without a ``factory`` a failed transport stays closed. ``label`` names
    the link in log lines (default: the class's ``link_name``).
    """

    link_name: ClassVar[str] = "transport"

    def __init__(
        self,
        transport: T | None,
        clock: Clock,
        *,
        factory: Callable[[], T] | None,
        policy: ReopenPolicy | None = None,
        label: str | None = None,
    ) -> None:
        super().__init__()
        if transport is None and factory is None:
            raise ConfigError(f"{type(self).__name__} needs a transport or a factory to open one")
        self._transport = transport
        self._clock = clock
        self._factory = factory
        self.reopen_policy = policy or ReopenPolicy()
        self._backoff = Backoff.from_policy(self.reopen_policy)
        self.label = label or self.link_name
        self.link = LinkCounters()
        self._log = logging.getLogger(type(self).__module__)  # lines name the driver's module
        self._reopen_at_ns = 0
        self._down_since_ns: int | None = None
        self._next_reminder_ns = 0

    @property
    def link_up(self) -> bool:
        """True while the transport is open."""
        return self._transport is not None

    # hooks ---------------------------------------------------------------------------------
    def _prepare_transport(self, transport: T) -> None:
        """Set a freshly opened transport up (filters, baud rate); raising = the open failed."""

    def _release_transport(self, transport: T) -> None:
        """Close ``transport`` (``bus.shutdown()``, ``port.close()``)."""
        raise NotImplementedError

    def _on_link_lost(self) -> None:
        """The transport failed and was closed (e.g. mark an outage in the decoded stream)."""

    def _on_link_reopened(self) -> None:
        """A transport was opened again after a failure (e.g. reset a framer)."""

    # lifecycle -----------------------------------------------------------------------------
    def _on_activate(self) -> None:
        if self._transport is None:
            self._open_transport(self._clock.now_ns())
        else:
            self._prepare_transport(self._transport)

    def _on_shutdown(self) -> None:
        self._close_transport(failed=False)

    # the reopen loop -----------------------------------------------------------------------
    def _open_transport(self, now_ns: int) -> bool:
        if self._factory is None:
            return False
        try:
            transport = self._factory()
        except Exception as exc:
            self.link.reopen_failures += 1
            self._schedule_reopen(now_ns, f"open failed: {_one_line(exc)}")
            return False
        try:
            self._prepare_transport(transport)
        except Exception as exc:
            self.link.reopen_failures += 1
            self._release_quietly(transport)
            self._schedule_reopen(now_ns, f"set-up failed: {_one_line(exc)}")
            return False
        self._transport = transport
        return True

    def _link_transport(self) -> T | None:
        """The open transport, reopened first if it was down and the back-off has passed;
        None while it is down."""
        transport = self._transport
        if transport is not None:
            return transport
        now = self._clock.now_ns()
        if self._factory is None or now < self._reopen_at_ns or not self._open_transport(now):
            return None
        self.link.reopen_count += 1
        self._on_link_reopened()
        return self._transport

    def _link_failed(self, reason: str) -> None:
        """The open transport failed: close it, tell the subclass, schedule the reopen."""
        self.link.failures += 1
        self._close_transport(failed=True)
        self._on_link_lost()
        self._schedule_reopen(self._clock.now_ns(), reason)

    def _link_ok(self) -> None:
        """Data decoded on the transport: the back-off restarts from ``initial_s``."""
        if self._backoff.attempts:
            self._backoff.reset()
        if self._down_since_ns is not None:
            down_s = (self._clock.now_ns() - self._down_since_ns) * 1e-9
            self._down_since_ns = None
            self._log.info("%s back after %.3f s", self.label, down_s)

    def _schedule_reopen(self, now_ns: int, reason: str) -> None:
        delay_s = self._backoff.next_delay_s()
        self._reopen_at_ns = now_ns + round(delay_s * 1e9)
        if self._factory is None:
            self._log.warning("%s down (%s); no way to reopen it", self.label, reason)
            return
        if self._down_since_ns is None:
            self._down_since_ns = now_ns
            self._next_reminder_ns = now_ns + round(self.reopen_policy.still_down_log_s * 1e9)
            self._log.warning("%s down (%s); reopening with back-off from %.3g s up to %.3g s",
                        self.label, reason, delay_s, self._backoff.max_s)
        elif now_ns >= self._next_reminder_ns:
            self._next_reminder_ns = now_ns + round(self.reopen_policy.still_down_log_s * 1e9)
            self._log.warning("%s still down after %.1f s (%d failed attempts so far): %s",
                        self.label, (now_ns - self._down_since_ns) * 1e-9,
                        self.link.reopen_failures, reason)
        else:
            self._log.debug("%s still down (%s); next attempt in %.3f s", self.label, reason,
                            delay_s)

    def _close_transport(self, *, failed: bool) -> None:
        transport, self._transport = self._transport, None
        if transport is None:
            return
        if failed:
            self._release_quietly(transport)
            return
        try:
            self._release_transport(transport)
        except Exception as exc:
            self._log.warning("%s: error while closing: %s", self.label, _one_line(exc))

    def _release_quietly(self, transport: T) -> None:
        """Release a transport that already failed: its release failing too is expected."""
        try:
            self._release_transport(transport)
        except Exception as exc:
            self._log.debug("%s: closing the failed transport raised %s", self.label,
                      _one_line(exc), exc_info=True)

    def _idle_wait_s(self) -> float:
        if self._transport is not None:
            return 0.0
        if self._factory is None:
            return self.poll_interval_s
        wait_s = max(self._reopen_at_ns - self._clock.now_ns(), 0) * 1e-9
        return min(wait_s, self.poll_interval_s)


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__

