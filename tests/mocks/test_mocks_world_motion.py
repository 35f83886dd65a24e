"""World ray casting and differential-drive motion: golden values and properties."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_mocks.errors import SimConfigError
from hil_mocks.motion import DiffDriveParams, Pose2D, RobotMotion
from hil_mocks.world import Wall, World


def test_ray_cast_golden_in_room() -> None:
    w = World.rectangle_room(6.0, 4.0, [Wall(2.0, 1.0, 2.0, 3.0)])
    assert w.ray_cast(3.0, 2.0, 0.0) == pytest.approx(3.0)
    assert w.ray_cast(3.0, 2.0, math.pi / 2) == pytest.approx(2.0)
    assert w.ray_cast(3.0, 2.0, math.pi) == pytest.approx(1.0)  # inner wall at x=2
    assert w.ray_cast(3.0, 0.5, math.pi) == pytest.approx(3.0)  # passes below the inner wall
    assert w.ray_cast(1.0, 1.0, math.pi / 4) == pytest.approx(math.hypot(1.0, 1.0))  # hits (2,2)
    assert w.ray_cast(10.0, 10.0, 0.0) is None  # outside, looking away


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(0.01, 5.99), y=st.floats(0.01, 3.99), heading=st.floats(-math.pi, math.pi)
)
def test_ray_cast_hits_a_wall_of_a_closed_room(x: float, y: float, heading: float) -> None:
    w = World.rectangle_room(6.0, 4.0)
    r = w.ray_cast(x, y, heading)
    assert r is not None and r > 0
    hx, hy = x + r * math.cos(heading), y + r * math.sin(heading)
    on_wall = min(abs(hx), abs(hx - 6.0), abs(hy), abs(hy - 4.0))
    assert on_wall < 1e-6
    assert r <= math.hypot(6.0, 4.0) + 1e-9


def test_bad_world_config() -> None:
    with pytest.raises(SimConfigError):
        World.from_mapping({"room_m": [6, 4], "wals": []})
    with pytest.raises(SimConfigError):
        World.from_mapping({"walls": [[0, 0, 0, 0]]})
    with pytest.raises(SimConfigError):
        World.rectangle_room(-1, 2)


def _run(seed: int, steps: int, dt: float = 0.01) -> tuple[RobotMotion, float, float, float]:
    m = RobotMotion(DiffDriveParams(), (0.0, 0.0, 6.0, 4.0), seed=seed)
    sum_l = sum_r = path = 0.0
    for _ in range(steps):
        travel = m.step(dt)
        sum_l += travel.left_m
        sum_r += travel.right_m
        path += m.v_mps * dt
    return m, sum_l, sum_r, path


def test_motion_is_deterministic_for_a_seed() -> None:
    a, *_ = _run(3, 2000)
    b, *_ = _run(3, 2000)
    c, *_ = _run(4, 2000)
    assert a.pose == b.pose
    assert a.pose != c.pose


def test_wheel_travel_matches_pose_change() -> None:
    m, sum_l, sum_r, path = _run(5, 3000)
    p = DiffDriveParams()
    assert (sum_l + sum_r) / 2 == pytest.approx(path, rel=1e-12)
    heading_total = (sum_r - sum_l) / p.track_width_m
    # the pose heading is the integrated rotation wrapped to (-pi, pi]
    wrapped = math.atan2(math.sin(heading_total), math.cos(heading_total))
    assert wrapped == pytest.approx(m.pose.theta_rad, abs=1e-9)
    assert m.waypoints_reached >= 3


def test_robot_stays_in_the_room() -> None:
    m = RobotMotion(DiffDriveParams(), (0.0, 0.0, 6.0, 4.0), seed=11)
    for _ in range(6000):
        m.step(0.01)
        assert 0.1 < m.pose.x_m < 5.9 and 0.1 < m.pose.y_m < 3.9


def test_straight_line_golden() -> None:
    m = RobotMotion(DiffDriveParams(speed_mps=0.5), (0.0, 0.0, 6.0, 4.0), seed=0,
                    start=Pose2D(1.0, 2.0, 0.0))
    m.waypoint = (5.0, 2.0)
    travel = m.step(1.0)
    assert travel.left_m == pytest.approx(0.5) and travel.right_m == pytest.approx(0.5)
    assert m.pose == Pose2D(1.5, 2.0, 0.0)


def test_bad_robot_params() -> None:
    with pytest.raises(SimConfigError):
        DiffDriveParams(wheel_radius_m=0)
    with pytest.raises(SimConfigError):
        DiffDriveParams.from_mapping({"wheel_radius": 0.05})
