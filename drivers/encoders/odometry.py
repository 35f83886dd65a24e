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
    OdometryCounters     # samples, events, counter_gaps, duplicates, stale, outages, bridged,
                         # resyncs
    bridge_covariance(d_left_m, d_right_m, track_width_m, var_left_m2, var_right_m2, gap_s,
                      heading_psd_rad2ps) -> 9-tuple
    DiffDriveOdometry(geometry, *, max_gap_s=0.5, nominal_period_s=0.01,
                      max_wheel_speed_mps=1.0, bridge_heading_psd_rad2ps=BRIDGE_HEADING_PSD)
        .update(sample: WheelSample, host_ns: int) -> OdometryEvent | None
        .counters -> OdometryCounters (a copy); .reset(); .mark_outage()

The pose increment is the exact motion along a circular arc (constant wheel speeds over the
step), expressed in the robot frame at the start of the step: with ds = (dl + dr)/2 and
dtheta = (dr - dl)/b, dx = ds sin(dtheta)/dtheta, dy = ds (1 - cos dtheta)/dtheta (series
near dtheta = 0). Its covariance is J diag(var_l, var_r) J^T with J = d(dx, dy, dtheta)/d(dl, dr)
and the per-wheel travel variance var = var_per_m |travel| + var_floor_m2.

Outages (docs/drivers.md, "Outages"): a gap between two accepted samples longer than
``max_gap_s``, or one across a transport failure (:meth:`DiffDriveOdometry.mark_outage`), is an
outage. It is *bridged* (one event spanning it, ``bridged_gap_s`` set) when the samples carry
absolute tick counters that cannot have wrapped during it: with T the gap's duration (the
larger of the device-clock and the stamp estimates) and M the counter modulus,
``max_wheel_speed_mps * T < (M // 2) * metres_per_tick`` for each wheel, and the device clock did
not go back (a device reset restarts its counters). Otherwise the baseline restarts (a resync)
and the next event carries ``unbridged_gap_s``. The bridged increment is the single arc through
the counters' travel; its covariance adds to the travel term a lateral term for the unknown path
between the two samples (:func:`bridge_covariance`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from drivers.encoders.samples import WheelKind, WheelSample
from drivers.errors import ConfigError
from hil_base.checks import Integer, Nested, Real, check_fields, rule
from hil_base.frozen import fast_init

_SERIES_BELOW_RAD = 1e-3  # below this |dtheta| the Taylor series is exact to double precision
#: Heading diffusion (rad^2/s) assumed while a bridged outage hides the path; measured on the
#: simulated robot (benchmarks/bench_outage_bridge.py prints the measurement and its margin).
BRIDGE_HEADING_PSD = 0.5
#: Top wheel surface speed assumed when judging whether tick counters wrapped during an outage.
MAX_WHEEL_SPEED_MPS = 1.0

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


def bridge_covariance(
    d_left_m: float,
    d_right_m: float,
    track_width_m: float,
    var_left_m2: float,
    var_right_m2: float,
    gap_s: float,
    heading_psd_rad2ps: float,
) -> tuple[float, ...]:
    """Covariance of a bridged outage's increment: travel term plus the unknown-path term.

    The tick counters give each wheel's net travel over the gap, hence the heading change
    dtheta = (dr - dl)/b exactly, whatever the path; the single arc puts the end point where
    constant wheel speeds would. The real heading differs from the arc's linear heading profile
    by an unknown deviation, zero at both ends: modelled as a Brownian bridge of diffusion q
    (``heading_psd_rad2ps``) over the gap T. The end point then moves sideways by
    e = integral of v * deviation dt, with v = L/T (L = |dl + dr|/2) and
    Var(integral_0^T bridge dt) = q T^3 / 12, so sigma_lat^2 = q L^2 T / 12, along the normal of
    the chord n = (-sin(dtheta/2), cos(dtheta/2)) in the start frame. Along the chord the error is
    second order in the deviation and is left out; dtheta gets no extra variance."""
    cov = list(increment_covariance(d_left_m, d_right_m, track_width_m, var_left_m2,
                                    var_right_m2))
    length_m = abs(0.5 * (d_left_m + d_right_m))
    var_lat = heading_psd_rad2ps * length_m * length_m * gap_s / 12.0
    half = 0.5 * (d_right_m - d_left_m) / track_width_m
    nx, ny = -math.sin(half), math.cos(half)
    cov[0] += var_lat * nx * nx
    cov[1] += var_lat * nx * ny
    cov[3] += var_lat * nx * ny
    cov[4] += var_lat * ny * ny
    return tuple(cov)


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

    var_per_m: float = rule(Real("m^2 per m", ge=0), 1e-4)  # variance per metre travelled
    var_floor_m2: float = rule(Real("m^2", ge=0), 0.0)  # added every step (quantisation, slip)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "wheel noise")

    @classmethod
    def from_config(cls, config: Any, where: str = "noise") -> WheelNoise:
        if not isinstance(config, Mapping):
            raise ConfigError(f"odometry geometry: {where} must be a table {{var_per_m, "
                              f"var_floor_m2}}, got {config!r}")
        unknown = set(config) - {"var_per_m", "var_floor_m2"}
        if unknown:
            raise ConfigError(f"odometry geometry: unknown keys in {where}: {sorted(unknown)}")
        return cls(**config)

    def variance_m2(self, travel_m: float) -> float:
        return self.var_per_m * abs(travel_m) + self.var_floor_m2


_GEOMETRY_KEYS = frozenset({
    "wheel_radius_m", "track_width_m", "ticks_per_rev", "ticks_per_rev_left",
    "ticks_per_rev_right", "left_sign", "right_sign", "noise", "noise_left", "noise_right",
})


@dataclass(frozen=True, slots=True)
class DiffDriveGeometry:
    """Wheel radius, track width, encoder resolution and direction, per-wheel noise."""

    wheel_radius_m: float = rule(Real("m", gt=0))
    track_width_m: float = rule(Real("m", gt=0))
    ticks_per_rev_left: int = rule(Integer("ticks", ge=1), 4096)
    ticks_per_rev_right: int = rule(Integer("ticks", ge=1), 4096)
    #: -1 if that encoder counts down when driving forward
    left_sign: int = rule(Integer(choices=(1, -1)), 1)
    right_sign: int = rule(Integer(choices=(1, -1)), 1)
    noise_left: WheelNoise = rule(Nested(WheelNoise), default_factory=WheelNoise)
    noise_right: WheelNoise = rule(Nested(WheelNoise), default_factory=WheelNoise)

    def __post_init__(self) -> None:
        check_fields(self, ConfigError, "odometry geometry")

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
        unknown = set(config) - _GEOMETRY_KEYS
        if unknown:
            raise ConfigError(f"odometry geometry: unknown keys {sorted(unknown)}")
        for key in ("wheel_radius_m", "track_width_m"):
            if key not in config:
                raise ConfigError(f"odometry geometry: missing key {key!r}")
        tpr = config.get("ticks_per_rev", 4096)
        common = config.get("noise", {})
        return cls(
            wheel_radius_m=config["wheel_radius_m"],
            track_width_m=config["track_width_m"],
            ticks_per_rev_left=config.get("ticks_per_rev_left", tpr),
            ticks_per_rev_right=config.get("ticks_per_rev_right", tpr),
            left_sign=config.get("left_sign", 1),
            right_sign=config.get("right_sign", 1),
            noise_left=WheelNoise.from_config(config.get("noise_left", common),
                                              "noise_left" if "noise_left" in config else "noise"),
            noise_right=WheelNoise.from_config(config.get("noise_right", common), "noise_right"
                                               if "noise_right" in config else "noise"),
        )


@fast_init
@dataclass(frozen=True, slots=True)
class OdometryEvent:
    """One odometry step between the previous accepted sample and this one.

    ``host_ns``: host receive time of the closing frame; ``frame_ns``: its transport stamp;
    ``device_time_ms``: the sender's clock if it has one. ``covariance`` is row-major 3x3 of
    (dx_m, dy_m, dtheta_rad). ``missed_frames``: frames lost before this one (counter gap).
    ``bridged_gap_s`` > 0: this step spans an outage of that many seconds, bridged from the
    absolute counters (covariance inflated, :func:`bridge_covariance`). ``unbridged_gap_s`` > 0:
    an outage of that many seconds just before this step could not be bridged; the travel in it
    is missing (the pose chain is broken there).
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
    bridged_gap_s: float = 0.0
    unbridged_gap_s: float = 0.0


@dataclass(slots=True)
class OdometryCounters:
    """Why samples did or did not become events (all counts)."""

    samples: int = 0
    events: int = 0
    counter_gaps: int = 0  # frames missing according to rolling counter / device time
    gap_events: int = 0  # events that followed at least one missing frame
    duplicates: int = 0  # same rolling counter as the previous frame: skipped
    stale: int = 0  # device/frame time not advancing (or going back): skipped
    outages: int = 0  # gaps longer than max_gap_s or across a transport failure
    bridged: int = 0  # outages bridged from the absolute counters (one event spans each)
    resyncs: int = 0  # outages not bridged: baseline restarted, interval not integrated


class DiffDriveOdometry:
    """Turns successive :class:`WheelSample` into :class:`OdometryEvent` (pure state machine).

    The first sample (and the first after a resync) only sets the baseline. Time between samples
    comes from the device clock when the sample has one, else from the frame stamps (host time
    when the frame has no stamp). Speed samples are integrated with the trapezoidal rule.
    Outages are bridged or resynced as the module docstring says.

    ``nominal_period_s``: the sender's period, which turns a gap in time into a number of lost
    frames (``counter_gaps``). None: not known (a DBC message without a cycle time, no period
    configured): lost frames are then counted only from a rolling counter, not guessed from
    time (a 12 Hz message read with a 10 ms guess counted thousands of "lost" frames).
    """

    def __init__(
        self,
        geometry: DiffDriveGeometry,
        *,
        max_gap_s: float = 0.5,
        nominal_period_s: float | None = 0.01,
        max_wheel_speed_mps: float = MAX_WHEEL_SPEED_MPS,
        bridge_heading_psd_rad2ps: float = BRIDGE_HEADING_PSD,
    ) -> None:
        checked = [("max_gap_s", max_gap_s), ("max_wheel_speed_mps", max_wheel_speed_mps)]
        if nominal_period_s is not None:  # None: the period is not known (see the class doc)
            checked.append(("nominal_period_s", nominal_period_s))
        for name, value in checked:
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"odometry: {name} must be a finite number > 0, got {value!r}")
        if not (math.isfinite(bridge_heading_psd_rad2ps) and bridge_heading_psd_rad2ps >= 0):
            raise ConfigError("odometry: bridge_heading_psd_rad2ps must be a finite number >= 0 "
                              f"rad^2/s, got {bridge_heading_psd_rad2ps!r}")
        self.geometry = geometry
        self.max_gap_s = max_gap_s
        self.nominal_period_s = nominal_period_s
        self.max_wheel_speed_mps = max_wheel_speed_mps
        self.bridge_heading_psd_rad2ps = bridge_heading_psd_rad2ps
        self._prev: WheelSample | None = None
        self._prev_t_ns = 0
        self._interrupted = False
        self._unbridged_s = 0.0
        self._c = OdometryCounters()

    @property
    def counters(self) -> OdometryCounters:
        return replace(self._c)

    @property
    def counter_gaps(self) -> int:
        """``counters.counter_gaps`` without the copy."""
        return self._c.counter_gaps

    def reset(self) -> None:
        """Forget the baseline: the next sample starts afresh. Counters are kept."""
        self._prev = None
        self._interrupted = False

    def mark_outage(self) -> None:
        """The transport failed: the next sample closes an outage (bridged if trustworthy),
        however short the gap."""
        if self._prev is not None:
            self._interrupted = True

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
            if step == 0 and not self._interrupted:
                c.duplicates += 1
                return None
            missed = max(step - 1, 0)
        dt = self._dt_s(prev, sample, t_ns)
        if self._interrupted or (dt is not None and dt > self.max_gap_s) or (
            dt is None and (t_ns - self._prev_t_ns) * 1e-9 > self.max_gap_s
        ):
            return self._outage(prev, sample, t_ns, host_ns, dt, missed)
        if dt is None:
            c.stale += 1
            return None
        # the counter aliases after counter_modulus lost frames: trust the clock if it says more
        if sample.device_time_ms is not None and self.nominal_period_s is not None:
            missed = max(missed, round(dt / self.nominal_period_s) - 1)
        if missed:
            c.counter_gaps += missed
            c.gap_events += 1
        return self._step(prev, sample, t_ns, host_ns, dt, missed)

    def _step(self, prev: WheelSample, sample: WheelSample, t_ns: int, host_ns: int, dt: float,
              missed: int, bridged_gap_s: float = 0.0) -> OdometryEvent:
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
        var_l, var_r = g.noise_left.variance_m2(d_left), g.noise_right.variance_m2(d_right)
        dx, dy, dth, cov = arc_increment_with_covariance(d_left, d_right, g.track_width_m,
                                                         var_l, var_r)
        if bridged_gap_s:
            cov = bridge_covariance(d_left, d_right, g.track_width_m, var_l, var_r,
                                    bridged_gap_s, self.bridge_heading_psd_rad2ps)
        self._prev, self._prev_t_ns = sample, t_ns
        self._c.events += 1
        unbridged, self._unbridged_s = self._unbridged_s, 0.0
        return OdometryEvent(
            host_ns=host_ns, frame_ns=sample.frame_ns, device_time_ms=sample.device_time_ms,
            dt_s=dt, kind=sample.kind, left_raw=sample.left, right_raw=sample.right,
            d_left_m=d_left, d_right_m=d_right, v_left_mps=v_left, v_right_mps=v_right,
            v_mps=0.5 * (d_left + d_right) / dt, omega_radps=dth / dt,
            dx_m=dx, dy_m=dy, dtheta_rad=dth, covariance=cov, missed_frames=missed,
            status=sample.status, counter=sample.counter, bridged_gap_s=bridged_gap_s,
            unbridged_gap_s=unbridged,
        )

    def _outage(self, prev: WheelSample, sample: WheelSample, t_ns: int, host_ns: int,
                dt: float | None, missed: int) -> OdometryEvent | None:
        """Close an outage between ``prev`` and ``sample``: bridge it or restart the baseline."""
        c = self._c
        stamp_gap_s = (t_ns - self._prev_t_ns) * 1e-9
        device_reset = False
        if dt is None and sample.device_time_ms is not None and prev.device_time_ms is not None:
            # the device clock did not advance: within half its wrap that is a reset (or the
            # same frame again); beyond it the clock is ambiguous and the stamps give the gap
            half_wrap_s = sample.device_time_modulus_ms // 2 * 1e-3
            if stamp_gap_s < half_wrap_s:
                if sample.device_time_ms == prev.device_time_ms and sample.counter == prev.counter:
                    c.duplicates += 1
                    return None
                device_reset = True
        gap_s = dt if dt is not None else stamp_gap_s
        if gap_s <= 0:
            c.stale += 1
            return None
        self._interrupted = False
        c.outages += 1
        if self.nominal_period_s is not None:
            missed = max(missed, round(gap_s / self.nominal_period_s) - 1)
        c.counter_gaps += missed
        if not device_reset and self._bridgeable(prev, sample, max(gap_s, stamp_gap_s)):
            c.bridged += 1
            c.gap_events += 1
            return self._step(prev, sample, t_ns, host_ns, gap_s, missed, bridged_gap_s=gap_s)
        c.resyncs += 1
        self._unbridged_s += gap_s
        self._prev, self._prev_t_ns = sample, t_ns
        return None

    def _bridgeable(self, prev: WheelSample, sample: WheelSample, bound_s: float) -> bool:
        """True when neither tick counter can have wrapped in ``bound_s`` at the top wheel speed,
        and the travel the counters show is possible in that time."""
        if sample.kind != "ticks" or prev.kind != "ticks":
            return False
        g = self.geometry
        modulus = sample.tick_modulus
        reach_m = self.max_wheel_speed_mps * bound_s
        for prev_ticks, ticks, m_per_tick in ((prev.left, sample.left, g.metres_per_tick_left),
                                              (prev.right, sample.right,
                                               g.metres_per_tick_right)):
            if reach_m >= (modulus // 2) * m_per_tick:
                return False
            if abs(wrap_delta(int(prev_ticks), int(ticks), modulus)) * m_per_tick > reach_m:
                return False
        return True
