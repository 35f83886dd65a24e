"""Where the head pointed at time t: a bounded history of timestamped pan/tilt/zoom samples.

Pure (no clock): samples come with their ``stamp_ns`` (the host time the position answer
arrived, or better the midpoint of query and answer); :meth:`PositionHistory.at` answers for
any time:

- between two samples at most ``max_gap_ns`` apart: linear interpolation (pan along the
  shorter way round, so a continuous-rotation head crossing +-180 deg is right);
- within ``max_extrapolation_ns`` after the newest (or before the oldest) sample: linear
  extrapolation from the two nearest samples if they are at most ``max_gap_ns`` apart, else
  the nearest sample held;
- otherwise :class:`~drivers.ptz.errors.PointingUnavailableError` (``get`` returns None).

Samples must arrive in time order; one older than or as old as the newest is rejected and
counted in ``rejected`` (never silently dropped). The oldest samples go once ``capacity`` is
reached.

Public API (stable)::

    PtzSample(stamp_ns, pan_rad, tilt_rad, zoom_ratio)
    Pointing(stamp_ns, pan_rad, tilt_rad, zoom_ratio, kind)   # kind: exact/interpolated/
                                                              #       extrapolated
    PositionHistory(capacity=4096, max_gap_ns=500 ms, max_extrapolation_ns=100 ms)
        .add(sample) -> bool; .at(stamp_ns) -> Pointing; .get(stamp_ns) -> Pointing | None
        .latest, len(), .rejected, .clear()
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Literal

from drivers.ptz.errors import PointingUnavailableError
from hil_base.frozen import fast_init

MS = 1_000_000
PointingKind = Literal["exact", "interpolated", "extrapolated"]


@fast_init
@dataclass(frozen=True, slots=True)
class PtzSample:
    stamp_ns: int
    pan_rad: float
    tilt_rad: float
    zoom_ratio: float


@dataclass(frozen=True, slots=True)
class Pointing:
    stamp_ns: int
    pan_rad: float
    tilt_rad: float
    zoom_ratio: float
    kind: PointingKind


def _wrap(angle_rad: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


class PositionHistory:
    def __init__(
        self,
        capacity: int = 4096,
        *,
        max_gap_ns: int = 500 * MS,
        max_extrapolation_ns: int = 100 * MS,
    ) -> None:
        if capacity < 2 or max_gap_ns <= 0 or max_extrapolation_ns < 0:
            raise ValueError("need capacity >= 2, max_gap_ns > 0, max_extrapolation_ns >= 0")
        self.capacity = capacity
        self.max_gap_ns = max_gap_ns
        self.max_extrapolation_ns = max_extrapolation_ns
        self._stamps: list[int] = []
        self._samples: list[PtzSample] = []
        self.rejected = 0

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def latest(self) -> PtzSample | None:
        return self._samples[-1] if self._samples else None

    def clear(self) -> None:
        self._stamps.clear()
        self._samples.clear()

    def add(self, sample: PtzSample) -> bool:
        """Append ``sample``; False (and ``rejected`` += 1) if it is not newer than the last
        or not finite."""
        values = (sample.pan_rad, sample.tilt_rad, sample.zoom_ratio)
        if (self._stamps and sample.stamp_ns <= self._stamps[-1]) or not all(
            math.isfinite(v) for v in values
        ):
            self.rejected += 1
            return False
        self._stamps.append(sample.stamp_ns)
        self._samples.append(sample)
        if len(self._samples) > 2 * self.capacity:  # trim in blocks: amortised O(1)
            del self._stamps[: -self.capacity]
            del self._samples[: -self.capacity]
        return True

    def get(self, stamp_ns: int) -> Pointing | None:
        try:
            return self.at(stamp_ns)
        except PointingUnavailableError:
            return None

    def at(self, stamp_ns: int) -> Pointing:
        """The pointing at ``stamp_ns`` from the last ``capacity`` samples (exact, interpolated
        between the two around it, or extrapolated from the nearest end within
        ``max_extrapolation_ns``); :class:`PointingUnavailableError` otherwise."""
        stamps, samples = self._stamps, self._samples
        n = len(samples)
        if not n:
            raise PointingUnavailableError("no PTZ position samples yet")
        lo = max(0, n - self.capacity)  # the window, in place (no copy per call)
        i = bisect.bisect_left(stamps, stamp_ns, lo)
        if i < n and stamps[i] == stamp_ns:
            s = samples[i]
            return Pointing(stamp_ns, s.pan_rad, s.tilt_rad, s.zoom_ratio, "exact")
        if lo < i < n:
            a, b = samples[i - 1], samples[i]
            gap = b.stamp_ns - a.stamp_ns
            if gap > self.max_gap_ns:
                raise PointingUnavailableError(
                    f"no PTZ position for {stamp_ns}: samples {gap / MS:.1f} ms apart "
                    f"(max_gap_ns {self.max_gap_ns / MS:.1f} ms)"
                )
            return self._line(a, b, stamp_ns, "interpolated")
        edge = lo if i == lo else n - 1
        distance = abs(stamp_ns - stamps[edge])
        if distance > self.max_extrapolation_ns:
            side = "before the first" if i == lo else "after the last"
            raise PointingUnavailableError(
                f"no PTZ position for {stamp_ns}: {distance / MS:.1f} ms {side} sample "
                f"(max_extrapolation_ns {self.max_extrapolation_ns / MS:.1f} ms)"
            )
        neighbour = lo + 1 if i == lo else n - 2
        if lo <= neighbour < n and abs(stamps[neighbour] - stamps[edge]) <= self.max_gap_ns:
            a, b = sorted((samples[edge], samples[neighbour]), key=lambda s: s.stamp_ns)
            return self._line(a, b, stamp_ns, "extrapolated")
        s = samples[edge]
        return Pointing(stamp_ns, s.pan_rad, s.tilt_rad, s.zoom_ratio, "extrapolated")

    @staticmethod
    def _line(a: PtzSample, b: PtzSample, stamp_ns: int, kind: PointingKind) -> Pointing:
        f = (stamp_ns - a.stamp_ns) / (b.stamp_ns - a.stamp_ns)
        pan = _wrap(a.pan_rad + f * _wrap(b.pan_rad - a.pan_rad))
        tilt = a.tilt_rad + f * (b.tilt_rad - a.tilt_rad)
        zoom = a.zoom_ratio + f * (b.zoom_ratio - a.zoom_ratio)
        return Pointing(stamp_ns, pan, tilt, zoom, kind)
