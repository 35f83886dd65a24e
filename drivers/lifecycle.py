"""Shared driver lifecycle (ros2_control style) and reopen back-off.

Public API (stable)::

    class LifecycleState(StrEnum): UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED
    Backoff(initial_s=0.1, max_s=5.0, factor=2.0)
        .next_delay_s() -> float; .reset(); .attempts -> int
    class PollingDriver: configure() / activate() / deactivate() / shutdown(), context manager,
        poll(timeout_s) -> list[event] (subclass hook), start() / stop() receive thread

``PollingDriver.start()`` runs ``poll(poll_interval_s)`` in a daemon thread until ``stop()``,
``deactivate()`` or ``shutdown()``; anything escaping ``poll`` is logged and counted as
``loop_errors``, never ends the thread. Without threads, call ``poll()`` yourself (replay).
"""

from __future__ import annotations

import logging
import threading
from enum import StrEnum
from types import TracebackType
from typing import Generic, Self, TypeVar

from drivers.errors import LifecycleError

LOG = logging.getLogger(__name__)

E = TypeVar("E")


class LifecycleState(StrEnum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


class Backoff:
    """Exponential back-off: initial_s, initial_s*factor, ... capped at max_s."""

    def __init__(self, initial_s: float = 0.1, max_s: float = 5.0, factor: float = 2.0) -> None:
        if initial_s <= 0 or max_s < initial_s or factor < 1:
            raise ValueError(f"bad back-off initial_s={initial_s} max_s={max_s} factor={factor}")
        self.initial_s, self.max_s, self.factor = initial_s, max_s, factor
        self.attempts = 0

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
            except Exception:
                self.loop_errors += 1
                LOG.exception("%s receive loop error (%d so far)", type(self).__name__,
                              self.loop_errors)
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
