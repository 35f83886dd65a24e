"""Odometry against analytic motions, Jacobian by central differences, covariance by Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.encoders.odometry import (
    DiffDriveGeometry,
    DiffDriveOdometry,
    WheelNoise,
    arc_increment,
    arc_increment_jacobian,
    arc_increment_with_covariance,
    compose_pose,
    increment_covariance,
    wrap_delta,
)
from drivers.encoders.samples import WheelSample
from drivers.errors import ConfigError

R_M, B_M, TPR = 0.05, 0.30, 4096
GEOM = DiffDriveGeometry(R_M, B_M, TPR, TPR, noise_left=WheelNoise(1e-4, 1e-8),
                         noise_right=WheelNoise(2e-4, 1e-8))
M_PER_TICK = 2 * math.pi * R_M / TPR


def ticks_sample(k: int, left_m: float, right_m: float, counter: int | None = None,
                 time_ms: int | None = None) -> WheelSample:
    """Cumulative travel -> wrapped tick counters, as the board would send at 100 Hz."""
    return WheelSample(
        frame_ns=(k + 1) * 10_000_000, kind="ticks",
        left=round(left_m / M_PER_TICK) % 65536, right=round(right_m / M_PER_TICK) % 65536,
        counter=(k % 16) if counter is None else counter,
        device_time_ms=(10 * k) % 65536 if time_ms is None else time_ms,
    )


Pose = tuple[float, float, float]


def drive(travel: list[tuple[float, float]]) -> tuple[Pose, DiffDriveOdometry]:
    odo = DiffDriveOdometry(GEOM)
    pose = (0.0, 0.0, 0.0)
    for k, (l_m, r_m) in enumerate(travel):
        ev = odo.update(ticks_sample(k, l_m, r_m), host_ns=k)
        if ev is not None:
            pose = compose_pose(pose, (ev.dx_m, ev.dy_m, ev.dtheta_rad))
    return pose, odo


def test_wrap_delta() -> None:
    assert wrap_delta(65530, 5, 65536) == 11
    assert wrap_delta(5, 65530, 65536) == -11
    assert wrap_delta(0, 32767, 65536) == 32767
    assert wrap_delta(0, 32768, 65536) == -32768
    assert wrap_delta(3, 1, 5) == -2 and wrap_delta(1, 3, 5) == 2


def test_straight_line_through_wrap() -> None:
    # 3 m at 0.5 m/s, 100 Hz: counters wrap (3 m = 39114 ticks, starting near the top)
    offset = 60000 * M_PER_TICK
    steps = [(offset + 0.005 * k, offset + 0.005 * k) for k in range(601)]
    (x, y, th), odo = drive(steps)
    assert x == pytest.approx(3.0, abs=M_PER_TICK)
    assert y == pytest.approx(0.0, abs=1e-12) and th == pytest.approx(0.0, abs=1e-12)
    assert odo.counters.events == 600 and odo.counters.counter_gaps == 0


def test_arc_of_known_radius() -> None:
    # centre of the robot on a circle of radius 1 m, a quarter turn to the left
    radius_m, phi = 1.0, math.pi / 2
    n = 400
    steps = [((radius_m - B_M / 2) * phi * k / n, (radius_m + B_M / 2) * phi * k / n)
             for k in range(n + 1)]
    (x, y, th), _ = drive(steps)
    # tick quantisation: at most half a tick per wheel at the end -> < 1e-4 m, 1e-3 rad
    assert x == pytest.approx(radius_m * math.sin(phi), abs=2e-4)
    assert y == pytest.approx(radius_m * (1 - math.cos(phi)), abs=2e-4)
    assert th == pytest.approx(phi, abs=1e-3)


def test_exact_arc_integration_is_step_independent() -> None:
    # constant curvature: one big step and 1000 small ones land on the same pose
    dl, dr = 0.7, 1.3
    one = compose_pose((0.0, 0.0, 0.0), arc_increment(dl, dr, B_M))
    many = (0.0, 0.0, 0.0)
    for _ in range(1000):
        many = compose_pose(many, arc_increment(dl / 1000, dr / 1000, B_M))
    assert many == pytest.approx(one, abs=1e-9)
    radius_m = B_M / 2 * (dr + dl) / (dr - dl)
    th = (dr - dl) / B_M
    assert one == pytest.approx((radius_m * math.sin(th), radius_m * (1 - math.cos(th)), th))


def test_spin_in_place() -> None:
    turn = 2 * math.pi * 0.75
    d = turn * B_M / 2
    steps = [(-d * k / 300, d * k / 300) for k in range(301)]
    (x, y, th), _ = drive(steps)
    assert (x, y) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert th == pytest.approx(math.atan2(math.sin(turn), math.cos(turn)), abs=1e-3)


def test_velocity_from_board_time() -> None:
    odo = DiffDriveOdometry(GEOM)
    odo.update(ticks_sample(0, 0.0, 0.0), 0)
    ev = odo.update(ticks_sample(1, 100 * M_PER_TICK, 300 * M_PER_TICK), 1)
    assert ev is not None and ev.dt_s == pytest.approx(0.01)
    assert ev.v_mps == pytest.approx(200 * M_PER_TICK / 0.01)
    assert ev.omega_radps == pytest.approx(200 * M_PER_TICK / B_M / 0.01)


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
def test_jacobian_matches_central_differences(dl: float, dr: float) -> None:
    j = np.array(arc_increment_jacobian(dl, dr, B_M))
    h = 1e-6
    num = np.column_stack([
        (np.array(arc_increment(dl + h, dr, B_M)) - arc_increment(dl - h, dr, B_M)) / (2 * h),
        (np.array(arc_increment(dl, dr + h, B_M)) - arc_increment(dl, dr - h, B_M)) / (2 * h),
    ])
    np.testing.assert_allclose(j, num, atol=1e-7)


def test_series_branch_is_continuous() -> None:
    for dth in (1e-5, 9.99e-4, 1.001e-3, 0.3):
        dr = dth * B_M / 2
        a = arc_increment(0.1 - dr, 0.1 + dr, B_M)
        ds, t = 0.1, dth
        exact = (ds * math.sin(t) / t, ds * 2 * math.sin(t / 2) ** 2 / t, t)  # no cancellation
        assert a == pytest.approx(exact, rel=1e-9, abs=1e-15)


def test_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(12345)
    dl, dr = 0.10, 0.14
    var_l, var_r = 4e-6, 9e-6
    cov = np.array(increment_covariance(dl, dr, B_M, var_l, var_r)).reshape(3, 3)
    n = 40_000
    l_s = dl + rng.normal(0, math.sqrt(var_l), n)
    r_s = dr + rng.normal(0, math.sqrt(var_r), n)
    ds, th = 0.5 * (l_s + r_s), (r_s - l_s) / B_M
    samples = np.column_stack([ds * np.sin(th) / th, ds * (1 - np.cos(th)) / th, th])
    mc = np.cov(samples.T)
    # relative Frobenius error: sampling error of 40k draws is ~1 %, linearisation far less
    assert np.linalg.norm(mc - cov) / np.linalg.norm(cov) < 0.03
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) >= -1e-18)


def test_event_covariance_uses_noise_model() -> None:
    odo = DiffDriveOdometry(GEOM)
    odo.update(ticks_sample(0, 0.0, 0.0), 0)
    ev = odo.update(ticks_sample(1, 1000 * M_PER_TICK, 1000 * M_PER_TICK), 1)
    assert ev is not None
    var_l = 1e-4 * ev.d_left_m + 1e-8
    var_r = 2e-4 * ev.d_right_m + 1e-8
    assert ev.covariance == pytest.approx(
        increment_covariance(ev.d_left_m, ev.d_right_m, B_M, var_l, var_r))
    assert ev.covariance[8] == pytest.approx((var_l + var_r) / B_M**2)


def test_counter_gaps_duplicates_stale_and_resync() -> None:
    odo = DiffDriveOdometry(GEOM)
    assert odo.update(ticks_sample(0, 0, 0), 0) is None
    assert odo.update(ticks_sample(1, 0.01, 0.01), 1) is not None
    # frames 2, 3, 4 lost: counter jumps 1 -> 5, board time 10 -> 50 ms
    ev = odo.update(ticks_sample(5, 0.05, 0.05), 2)
    assert ev is not None and ev.missed_frames == 3 and ev.dt_s == pytest.approx(0.04)
    assert ev.d_left_m == pytest.approx(0.04, abs=M_PER_TICK)  # ticks are cumulative
    # duplicate counter: skipped
    assert odo.update(ticks_sample(5, 0.05, 0.05), 3) is None
    # board time not advancing (counter moved): stale
    assert odo.update(ticks_sample(6, 0.06, 0.06, time_ms=50), 4) is None
    # 17 lost frames: the 4-bit counter aliases to 1 missing, board time says 17
    ev = odo.update(ticks_sample(24, 0.24, 0.24), 5)
    assert ev is not None and ev.missed_frames == 18
    # silence longer than max_gap_s (an outage): bridged from the absolute counters, 1.01 m
    ev = odo.update(ticks_sample(125, 1.25, 1.25), 6)
    assert ev is not None and ev.bridged_gap_s == pytest.approx(1.01) == ev.dt_s
    assert ev.d_left_m == pytest.approx(1.01, abs=M_PER_TICK) and ev.missed_frames == 100
    # an outage too long for the counters (3 m at 1 m/s > half the 5.03 m wrap): baseline
    # restarts, no event; the next event says how much time is missing before it
    assert odo.update(ticks_sample(425, 4.25, 4.25), 7) is None
    ev = odo.update(ticks_sample(426, 4.26, 4.26), 8)
    assert ev is not None and ev.unbridged_gap_s == pytest.approx(3.0) and ev.bridged_gap_s == 0
    c = odo.counters
    assert (c.samples, c.events, c.duplicates, c.stale) == (9, 5, 1, 1)
    assert (c.outages, c.bridged, c.resyncs) == (2, 1, 1)
    assert c.counter_gaps == 3 + 18 + 100 + 299 and c.gap_events == 3


def test_speed_samples_trapezoid() -> None:
    odo = DiffDriveOdometry(GEOM)
    s0 = WheelSample(frame_ns=1_000_000_000, kind="speed", left=1.0, right=1.0)
    s1 = WheelSample(frame_ns=1_020_000_000, kind="speed", left=2.0, right=3.0)
    assert odo.update(s0, 0) is None
    ev = odo.update(s1, 0)
    assert ev is not None
    assert (ev.d_left_m, ev.d_right_m) == pytest.approx((0.03, 0.04))
    assert odo.update(WheelSample(frame_ns=1_020_000_000, kind="speed", left=2, right=3), 0) \
        is None
    assert odo.counters.stale == 1


def test_geometry_config() -> None:
    g = DiffDriveGeometry.from_config({"wheel_radius_m": 0.1, "track_width_m": 0.4,
                                       "ticks_per_rev": 1024, "left_sign": -1,
                                       "noise": {"var_per_m": 1e-3}})
    assert g.ticks_per_rev_right == 1024 and g.left_sign == -1
    assert g.noise_left.var_per_m == 1e-3 == g.noise_right.var_per_m
    with pytest.raises(ConfigError, match="missing key"):
        DiffDriveGeometry.from_config({"wheel_radius_m": 0.1})
    with pytest.raises(ConfigError):
        DiffDriveGeometry.from_config({"wheel_radius_m": -1, "track_width_m": 0.4})
    with pytest.raises(ConfigError):
        DiffDriveGeometry.from_config({"wheel_radius_m": 1, "track_width_m": 0.4,
                                       "noise": {"var_per_m": -1}})


@settings(max_examples=200, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 1e-3), st.floats(0, 1e-3))
def test_one_pass_equals_separate_functions(dl: float, dr: float, vl: float, vr: float) -> None:
    dx, dy, dth, cov = arc_increment_with_covariance(dl, dr, B_M, vl, vr)
    assert (dx, dy, dth) == pytest.approx(arc_increment(dl, dr, B_M), rel=1e-12, abs=1e-15)
    assert cov == pytest.approx(increment_covariance(dl, dr, B_M, vl, vr), rel=1e-12, abs=1e-20)



def test_an_unknown_period_counts_lost_frames_from_the_counter_only() -> None:
    """A sender whose period is not known (a DBC message without a cycle time, as the Honda
    WHEEL_SPEEDS subset): a gap in time is an outage, but no number of lost frames is guessed
    from it; a rolling counter still counts them. With a period, the same 1 s gap counts
    round(1 s / period) - 1."""
    def speeds(t_s: float) -> WheelSample:  # no counter, no board clock
        return WheelSample(frame_ns=round(t_s * 1e9), kind="speed", left=0.5, right=0.5)

    for period, want in ((None, 0), (0.01, 99), (0.1, 9)):
        odo = DiffDriveOdometry(GEOM, nominal_period_s=period)
        for k, t in enumerate((0.0, 0.08, 1.08, 1.16)):
            odo.update(speeds(t), k)
        c = odo.counters
        assert (c.outages, c.counter_gaps) == (1, want), period
    odo = DiffDriveOdometry(GEOM, nominal_period_s=None)
    odo.update(ticks_sample(0, 0.0, 0.0), 0)
    ev = odo.update(ticks_sample(4, 0.04, 0.04), 1)  # counter 0 -> 4: three frames lost
    assert ev is not None and ev.missed_frames == 3 and odo.counters.counter_gaps == 3
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ConfigError):
            DiffDriveOdometry(GEOM, nominal_period_s=bad)
