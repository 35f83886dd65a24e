"""Fault injection for the simulators, from config, seeded, and counted.

Every fault a simulator injects is counted in :class:`FaultCounts`, so a test can assert that
the driver counted exactly as many (dropped frames are counted by the driver from the 4-bit
rolling counter, bad checksums by the codec, garbage by the serial framer).

Faults:
- ``drop_rate``: probability that a due CAN frame or rangefinder reading is not sent;
- ``bad_checksum_rate``: probability that an encoder frame is sent with a wrong checksum byte;
- ``garbage_rate``: probability that a run of ``garbage_len`` random non-frame bytes is written
  to the serial line before a reading;
- ``start_ticks``: encoder counters start here (e.g. 65500 to wrap the uint16 early);
- ``unplug``: windows ``[[start_s, duration_s], ...]`` of simulation time during which the
  device is gone (pty master closed and the tty link removed, or the CAN bus silent) and after
  which it comes back (replug).
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hil_mocks.errors import SimConfigError


@dataclass(frozen=True)
class FaultConfig:
    seed: int = 0
    drop_rate: float = 0.0
    bad_checksum_rate: float = 0.0
    garbage_rate: float = 0.0
    garbage_len: int = 4
    start_ticks: int = 0
    unplug: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("drop_rate", "bad_checksum_rate", "garbage_rate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise SimConfigError(f"faults {name} must be in [0, 1], got {value!r}")
        if not (isinstance(self.garbage_len, int) and 1 <= self.garbage_len <= 64):
            raise SimConfigError(f"faults garbage_len must be 1..64, got {self.garbage_len!r}")
        if not (isinstance(self.start_ticks, int) and 0 <= self.start_ticks <= 0xFFFF):
            raise SimConfigError(f"faults start_ticks must be 0..65535, got {self.start_ticks!r}")
        for window in self.unplug:
            start_s, duration_s = window
            if not (math.isfinite(start_s) and start_s >= 0 and duration_s > 0):
                raise SimConfigError(f"faults unplug window must be [start_s>=0, dur>0]: {window}")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> FaultConfig:
        known = {"seed", "drop_rate", "bad_checksum_rate", "garbage_rate", "garbage_len",
                 "start_ticks", "unplug"}
        unknown = set(cfg) - known
        if unknown:
            raise SimConfigError(f"unknown [faults] keys: {sorted(unknown)}")
        kw = dict(cfg)
        try:
            if "unplug" in kw:
                kw["unplug"] = tuple((float(a), float(b)) for a, b in kw["unplug"])
        except (TypeError, ValueError) as exc:
            msg = f"faults unplug must be [[start_s, duration_s], ...]: {exc}"
            raise SimConfigError(msg) from exc
        return cls(**kw)


@dataclass
class FaultCounts:
    """What a simulator actually injected."""

    dropped: int = 0
    bad_checksum: int = 0
    garbage_runs: int = 0
    garbage_bytes: int = 0
    unplugs: int = 0
    replugs: int = 0
    lost_while_unplugged: int = 0


@dataclass
class FaultInjector:
    """Seeded decisions for one device; ``counts`` records each injected fault."""

    config: FaultConfig = field(default_factory=FaultConfig)
    counts: FaultCounts = field(default_factory=FaultCounts)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.config.seed)

    def drop(self) -> bool:
        hit = self.config.drop_rate > 0 and self._rng.random() < self.config.drop_rate
        if hit:
            self.counts.dropped += 1
        return hit

    def bad_checksum(self) -> bool:
        p = self.config.bad_checksum_rate
        hit = p > 0 and self._rng.random() < p
        if hit:
            self.counts.bad_checksum += 1
        return hit

    def garbage(self) -> bytes:
        """Random bytes to write before a reading (none of them ``R`` or CR), or b''."""
        p = self.config.garbage_rate
        if not (p > 0 and self._rng.random() < p):
            return b""
        # printable junk that cannot start or end a MaxBotix frame
        alphabet = b"abcdefghijklmnopqrstuvwxyz!#$%&*+-/<=>?@"
        out = bytes(self._rng.choice(alphabet) for _ in range(self.config.garbage_len))
        self.counts.garbage_runs += 1
        self.counts.garbage_bytes += len(out)
        return out

    def unplugged(self, t_s: float) -> bool:
        """True while simulation time ``t_s`` is inside an unplug window."""
        return any(a <= t_s < a + d for a, d in self.config.unplug)
