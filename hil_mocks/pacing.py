"""When a recorded item is due during replay: as fast as possible, real time, or scaled."""

from __future__ import annotations

import math

from hil_mocks.errors import ReplayConfigError
from hil_mocks.timebase import Timebase

END_POLICIES = ("none", "raise")


def parse_rate(value: object) -> float:
    """``0`` = as fast as possible, ``1`` = real time, ``2`` = twice as fast, ..."""
    try:
        rate = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ReplayConfigError(f"rate must be a number >= 0, got {value!r}") from exc
    if not math.isfinite(rate) or rate < 0:
        raise ReplayConfigError(f"rate must be a finite number >= 0, got {value!r}")
    return rate


def parse_end(value: object) -> str:
    if value not in END_POLICIES:
        raise ReplayConfigError(f"at_end must be one of {END_POLICIES}, got {value!r}")
    return str(value)


class Pacer:
    """Maps recorded log time to timebase time. The clock starts at the first :meth:`start`."""

    def __init__(self, timebase: Timebase, rate: float, first_log_ns: int) -> None:
        self.timebase = timebase
        self.rate = rate
        self.first_log_ns = first_log_ns
        self._anchor_ns: int | None = None

    def start(self) -> None:
        if self._anchor_ns is None:
            self._anchor_ns = self.timebase.now_ns()

    def due_ns(self, log_time_ns: int) -> int:
        """Timebase time at which an item recorded at ``log_time_ns`` is available."""
        self.start()
        assert self._anchor_ns is not None
        if self.rate == 0:
            return self._anchor_ns  # everything is due at once
        return self._anchor_ns + round((log_time_ns - self.first_log_ns) / self.rate)

    def wait_s(self, log_time_ns: int) -> float:
        """Seconds until the item is due (<= 0: now)."""
        return (self.due_ns(log_time_ns) - self.timebase.now_ns()) / 1e9
