"""Differential-drive wheel odometry. Pure: no I/O, no clock; time comes from the samples.

Public API (stable)::

    wrap_delta(prev: int, cur: int, modulus: int) -> int
    arc_increment(d_left_m, d_right_m, track_width_m) -> (dx_m, dy_m, dtheta_rad)
    arc_increment_jacobian(d_left_m, d_right_m, track_width_m) -> ((3 rows) x 2) tuple
    increment_covariance(d_left_m, d_right_m, track_width_m, var_left_m2, var_right_m2)
        -> 9-tuple, row-major 3x3 covariance of (dx, dy, dtheta)
    arc_increment_with_covariance(d_left_m, d_right_m, track_width_m, var_left_m2,
                                  var_right_m2) -> (dx_m, dy_m, dtheta_rad, 9-tuple)
    compose_pose(pose, increment) -> (x, y, theta)
    WheelNoise(var_per_m=1e-4, var_floor_m2=0.0)
    DiffDriveGeometry(wheel_radius_m, track_width_m, ticks_per_rev_left, ticks_per_rev_right,
                      left_sign=1, right_sign=1, noise_left=WheelNoise(), noise_right=...)
    DiffDriveGeometry.from_config(config) -> DiffDriveGeometry
    OdometryEvent(...)                       # frozen, one per accepted sample after the first
    OdometryCounters     # samples, events, counter_gaps, duplicates, stale, resyncs
    DiffDriveOdometry(geometry, *, max_gap_s=0.5, nominal_period_s=0.01)
        .update(sample: WheelSample, host_ns: int) -> OdometryEvent | None
        .counters -> OdometryCounters (a copy); .reset()

The pose increment is the exact motion along a circular arc (constant wheel speeds over the
step), expressed in the robot frame at the start of the step: with ds = (dl + dr)/2 and
dtheta = (dr - dl)/b, dx = ds sin(dtheta)/dtheta, dy = ds (1 - cos dtheta)/dtheta (series
near dtheta = 0). Its covariance is J diag(var_l, var_r) J^T with J = d(dx, dy, dtheta)/d(dl, dr)
and the per-wheel travel variance var = var_per_m |travel| + var_floor_m2.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from drivers.encoders.samples import WheelKind, WheelSample
from drivers.errors import ConfigError

_SERIES_BELOW_RAD = 1e-3  # below this |dtheta| the Taylor series is exact to double precision

Increment = tuple[float, float, float]
Jacobian = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


def wrap_delta(prev: int, cur: int, modulus: int) -> int:
    """Signed change of a counter that wraps at ``modulus``, in ``[-modulus/2, modulus/2)``."""
    d = (cur - prev) % modulus
    return d - modulus if d >= modulus // 2 + (modulus % 2) else d


def _sinc_terms(t: float) -> tuple[float, float, float, float]:
    """S = sin t / t, C = (1 - cos t)/t and their derivatives dS/dt, dC/dt."""
    if abs(t) < _SERIES_BELOW_RAD:
        t2 = t * t
        s = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        c = t / 2.0 - t * t2 / 24.0 + t * t2 * t2 / 720.0
        ds = -t / 3.0 + t * t2 / 30.0
        dc = 0.5 - t2 / 8.0 + t2 * t2 / 144.0
        return s, c, ds, dc
    sin_t, cos_t = math.sin(t), math.cos(t)
    s = sin_t / t
    one_minus_cos = 2.0 * math.sin(0.5 * t) ** 2  # = 1 - cos t without cancellation
    c = one_minus_cos / t
    ds = (t * cos_t - sin_t) / (t * t)
    dc = (t * sin_t - one_minus_cos) / (t * t)
    return s, c, ds, dc


def arc_increment(d_left_m: float, d_right_m: float, track_width_m: float) -> Increment:
    """Exact arc pose increment (dx, dy, dtheta) in the robot frame at the start of the step."""
    ds = 0.5 * (d_left_m + d_right_m)
    dth = (d_right_m - d_left_m) / track_width_m
    s, c, _, _ = _sinc_terms(dth)
    return ds * s, ds * c, dth


def arc_increment_jacobian(d_left_m: float, d_right_m: float, track_width_m: float) -> Jacobian:
    """d(dx, dy, dtheta) / d(d_left_m, d_right_m), analytic."""
    ds = 0.5 * (d_left_m + d_right_m)
    dth = (d_right_m - d_left_m) / track_width_m
    s, c, dsdt, dcdt = _sinc_terms(dth)
    inv_b = 1.0 / track_width_m
    # d/d(dl) = 0.5 d/d(ds) - (1/b) d/d(dth);  d/d(dr) = 0.5 d/d(ds) + (1/b) d/d(dth)
    return (
        (0.5 * s - inv_b * ds * dsdt, 0.5 * s + inv_b * ds * dsdt),
        (0.5 * c - inv_b * ds * dcdt, 0.5 * c + inv_b * ds * dcdt),
        (-inv_b, inv_b),
    )


def increment_covariance(
    d_left_m: float,
    d_right_m: float,
    track_width_m: float,
    var_left_m2: float,
    var_right_m2: float,
) -> tuple[float, ...]:
    """Row-major 3x3 covariance of (dx, dy, dtheta): J diag(var_l, var_r) J^T."""
    j = arc_increment_jacobian(d_left_m, d_right_m, track_width_m)
    return tuple(
        j[r][0] * j[k][0] * var_left_m2 + j[r][1] * j[k][1] * var_right_m2
        for r in range(3)
        for k in range(3)
    )


def arc_increment_with_covariance(
    d_left_m: float,
    d_right_m: float,
    track_width_m: float,
    var_left_m2: float,
    var_right_m2: float,
) -> tuple[float, float, float, tuple[float, ...]]:
    """(dx, dy, dtheta, covariance) in one pass; equal to :func:`arc_increment` and
    :func:`increment_covariance` (the driver's per-frame path, unrolled for speed)."""
    ds = 0.5 * (d_left_m + d_right_m)
    dth = (d_right_m - d_left_m) / track_width_m
    s, c, dsdt, dcdt = _sinc_terms(dth)
    inv_b = 1.0 / track_width_m
    ex, ey = inv_b * ds * dsdt, inv_b * ds * dcdt
    a0, a1 = 0.5 * s - ex, 0.5 * s + ex
    b0, b1 = 0.5 * c - ey, 0.5 * c + ey
    c0, c1 = -inv_b, inv_b
    xx = a0 * a0 * var_left_m2 + a1 * a1 * var_right_m2
    xy = a0 * b0 * var_left_m2 + a1 * b1 * var_right_m2
    xt = a0 * c0 * var_left_m2 + a1 * c1 * var_right_m2
    yy = b0 * b0 * var_left_m2 + b1 * b1 * var_right_m2
    yt = b0 * c0 * var_left_m2 + b1 * c1 * var_right_m2
    tt = c0 * c0 * var_left_m2 + c1 * c1 * var_right_m2
    return ds * s, ds * c, dth, (xx, xy, xt, xy, yy, yt, xt, yt, tt)


def compose_pose(pose: Increment, increment: Increment) -> Increment:
    """Apply a robot-frame increment to a world pose (x, y, theta); theta wrapped to (-pi, pi]."""
    x, y, th = pose
    dx, dy, dth = increment
    cos_t, sin_t = math.cos(th), math.sin(th)
    new_th = math.atan2(math.sin(th + dth), math.cos(th + dth))
    return x + cos_t * dx - sin_t * dy, y + sin_t * dx + cos_t * dy, new_th


@dataclass(frozen=True, slots=True)
class WheelNoise:
    """Per-wheel travel noise: variance = var_per_m * |travel_m| + var_floor_m2 per step."""

    var_per_m: float = 1e-4  # m^2 of variance per metre travelled
    var_floor_m2: float = 0.0  # m^2 added every step (quantisation, slip at rest)

    def __post_init__(self) -> None:
        if self.var_per_m < 0 or self.var_floor_m2 < 0:
            raise ConfigError(f"wheel noise must be >= 0, got {self}")

    def variance_m2(self, travel_m: float) -> float:
        return self.var_per_m * abs(travel_m) + self.var_floor_m2


@dataclass(frozen=True, slots=True)
class DiffDriveGeometry:
    """Wheel radius, track width, encoder resolution and direction, per-wheel noise."""

    wheel_radius_m: float
    track_width_m: float
    ticks_per_rev_left: int = 4096
    ticks_per_rev_right: int = 4096
    left_sign: int = 1  # -1 if the left encoder counts down when driving forward
    right_sign: int = 1
    noise_left: WheelNoise = field(default_factory=WheelNoise)
    noise_right: WheelNoise = field(default_factory=WheelNoise)

    def __post_init__(self) -> None:
        if self.wheel_radius_m <= 0 or self.track_width_m <= 0:
            raise ConfigError("wheel_radius_m and track_width_m must be > 0")
        if self.ticks_per_rev_left <= 0 or self.ticks_per_rev_right <= 0:
            raise ConfigError("ticks_per_rev must be > 0")
        if self.left_sign not in (1, -1) or self.right_sign not in (1, -1):
            raise ConfigError("left_sign/right_sign must be 1 or -1")

    @property
    def metres_per_tick_left(self) -> float:
        return 2.0 * math.pi * self.wheel_radius_m / self.ticks_per_rev_left

    @property
    def metres_per_tick_right(self) -> float:
        return 2.0 * math.pi * self.wheel_radius_m / self.ticks_per_rev_right

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> DiffDriveGeometry:
        """Keys: wheel_radius_m, track_width_m, ticks_per_rev (or _left/_right), left_sign,
        right_sign, noise = {var_per_m, var_floor_m2} (or noise_left / noise_right)."""
        try:
            tpr = int(config.get("ticks_per_rev", 4096))
            common = config.get("noise", {})
            return cls(
                wheel_radius_m=float(config["wheel_radius_m"]),
                track_width_m=float(config["track_width_m"]),
                ticks_per_rev_left=int(config.get("ticks_per_rev_left", tpr)),
                ticks_per_rev_right=int(config.get("ticks_per_rev_right", tpr)),
                left_sign=int(config.get("left_sign", 1)),
                right_sign=int(config.get("right_sign", 1)),
                noise_left=WheelNoise(**config.get("noise_left", common)),
                noise_right=WheelNoise(**config.get("noise_right", common)),
            )
        except KeyError as exc:
            raise ConfigError(f"odometry geometry: missing key {exc.args[0]!r}") from exc
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"odometry geometry: {exc}") from exc


@dataclass(frozen=True, slots=True)
class OdometryEvent:
    """One odometry step between the previous accepted sample and this one.

    ``host_ns``: host receive time of the closing frame; ``frame_ns``: its transport stamp;
    ``device_time_ms``: the sender's clock if it has one. ``covariance`` is row-major 3x3 of
    (dx_m, dy_m, dtheta_rad). ``missed_frames``: frames lost before this one (counter gap).
    """

    host_ns: int
    frame_ns: int
    device_time_ms: int | None
    dt_s: float
    kind: WheelKind
    left_raw: float
    right_raw: float
    d_left_m: float
    d_right_m: float
    v_left_mps: float
    v_right_mps: float
    v_mps: float
    omega_radps: float
    dx_m: float
    dy_m: float
    dtheta_rad: float
    covariance: tuple[float, ...]
    missed_frames: int = 0
    status: int = 0
    counter: int | None = None  # the closing frame's rolling counter, if it has one


@dataclass(slots=True)
class OdometryCounters:
    """Why samples did or did not become events (all counts)."""

    samples: int = 0
    events: int = 0
    counter_gaps: int = 0  # frames missing according to rolling counter / device time
    gap_events: int = 0  # events that followed at least one missing frame
    duplicates: int = 0  # same rolling counter as the previous frame: skipped
    stale: int = 0  # device/frame time not advancing (or going back): skipped
    resyncs: int = 0  # gap longer than max_gap_s: baseline restarted, interval not integrated


class DiffDriveOdometry:
    """Turns successive :class:`WheelSample` into :class:`OdometryEvent` (pure state machine).

    The first sample (and the first after a resync) only sets the baseline. Time between samples
    comes from the device clock when the sample has one, else from the frame stamps (host time
    when the frame has no stamp). Speed samples are integrated with the trapezoidal rule.
    """

    def __init__(
        self,
        geometry: DiffDriveGeometry,
        *,
        max_gap_s: float = 0.5,
        nominal_period_s: float = 0.01,
    ) -> None:
        if max_gap_s <= 0 or nominal_period_s <= 0:
            raise ConfigError("max_gap_s and nominal_period_s must be > 0")
        self.geometry = geometry
        self.max_gap_s = max_gap_s
        self.nominal_period_s = nominal_period_s
        self._prev: WheelSample | None = None
        self._prev_t_ns = 0
        self._c = OdometryCounters()

    @property
    def counters(self) -> OdometryCounters:
        return replace(self._c)

    def reset(self) -> None:
        """Forget the baseline (e.g. after the bus was reopened). Counters are kept."""
        self._prev = None

    def _dt_s(self, prev: WheelSample, cur: WheelSample, t_ns: int) -> float | None:
        """Seconds since the previous sample; None when time did not advance."""
        if cur.device_time_ms is not None and prev.device_time_ms is not None:
            mod = cur.device_time_modulus_ms
            d_ms = (cur.device_time_ms - prev.device_time_ms) % mod
            if d_ms == 0 or d_ms >= mod // 2:
                return None
            return d_ms * 1e-3
        d_ns = t_ns - self._prev_t_ns
        return d_ns * 1e-9 if d_ns > 0 else None

    def update(self, sample: WheelSample, host_ns: int) -> OdometryEvent | None:
        c = self._c
        c.samples += 1
        t_ns = sample.frame_ns if sample.frame_ns > 0 else host_ns
        prev = self._prev
        if prev is None:
            self._prev, self._prev_t_ns = sample, t_ns
            return None
        missed = 0
        if sample.counter is not None and prev.counter is not None:
            step = (sample.counter - prev.counter) % sample.counter_modulus
            if step == 0:
                c.duplicates += 1
                return None
            missed = step - 1
        dt = self._dt_s(prev, sample, t_ns)
        if dt is None:
            c.stale += 1
            return None
        if dt > self.max_gap_s:
            c.resyncs += 1
            c.counter_gaps += max(missed, round(dt / self.nominal_period_s) - 1)
            self._prev, self._prev_t_ns = sample, t_ns
            return None
        # the counter aliases after counter_modulus lost frames: trust the clock if it says more
        missed = max(missed, round(dt / self.nominal_period_s) - 1) if (
            sample.device_time_ms is not None) else missed
        if missed:
            c.counter_gaps += missed
            c.gap_events += 1
        g = self.geometry
        if sample.kind == "ticks":
            dl_ticks = wrap_delta(int(prev.left), int(sample.left), sample.tick_modulus)
            dr_ticks = wrap_delta(int(prev.right), int(sample.right), sample.tick_modulus)
            d_left = g.left_sign * dl_ticks * g.metres_per_tick_left
            d_right = g.right_sign * dr_ticks * g.metres_per_tick_right
            v_left, v_right = d_left / dt, d_right / dt
        else:
            v_left = g.left_sign * sample.left
            v_right = g.right_sign * sample.right
            d_left = 0.5 * (g.left_sign * prev.left + v_left) * dt
            d_right = 0.5 * (g.right_sign * prev.right + v_right) * dt
        dx, dy, dth, cov = arc_increment_with_covariance(
            d_left, d_right, g.track_width_m,
            g.noise_left.variance_m2(d_left), g.noise_right.variance_m2(d_right),
        )
        self._prev, self._prev_t_ns = sample, t_ns
        c.events += 1
        return OdometryEvent(
            host_ns=host_ns, frame_ns=sample.frame_ns, device_time_ms=sample.device_time_ms,
            dt_s=dt, kind=sample.kind, left_raw=sample.left, right_raw=sample.right,
            d_left_m=d_left, d_right_m=d_right, v_left_mps=v_left, v_right_mps=v_right,
            v_mps=0.5 * (d_left + d_right) / dt, omega_radps=dth / dt,
            dx_m=dx, dy_m=dy, dtheta_rad=dth, covariance=cov, missed_frames=missed,
            status=sample.status, counter=sample.counter,
        )
