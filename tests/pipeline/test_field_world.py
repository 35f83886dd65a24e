"""World files: the two built-in worlds, the format's checks (one line naming file and key),
and the route the robot drives."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil_mocks.errors import SimConfigError
from hil_mocks.motion import DiffDriveParams, Pose2D
from hil_mocks.sim.field_world import (
    WorldFileError,
    builtin_world,
    load_world,
    parse_world,
    resolve_world,
)
from hil_mocks.sim.route import RouteMotion, Waypoint

MINIMAL = """
[route]
waypoints = [[2.0, 0.0]]
"""


def test_builtin_worlds() -> None:
    room, yard = builtin_world("room"), builtin_world("yard")
    assert (len(room.posts), len(room.walls)) == (9, 4)
    assert (len(yard.posts), len(yard.walls)) == (20, 8)
    assert [p.landmark_id for p in room.posts] == [1, 2, 3, 4, 5, 6, 7, 8, 100]
    assert sum(p.post.marker_id is None for p in yard.posts) == 4
    assert room.camera.fps == 15 and (room.camera.width_px, room.camera.height_px) == (640, 480)
    assert yard.loop and yard.route[0] == Waypoint(17.0, 3.0, 0.5)
    assert math.isclose(yard.head.sweep.pan_max_rad, math.radians(75.0))
    assert resolve_world("room").name == "room"
    with pytest.raises(SimConfigError, match="no built-in world 'moon'"):
        builtin_world("moon")


def test_minimal_world_takes_the_defaults() -> None:
    w = parse_world(MINIMAL, "min.toml")
    assert w.posts == () and w.walls == () and w.duration_s == 60.0
    assert w.start == Pose2D(2.0, 0.0, 0.0) and w.head.protocol == "visca"
    assert w.sim_world().bounds == (2.0, 0.0, 2.0, 0.0)


@pytest.mark.parametrize(("extra", "key", "needle"), [
    ("colour_x = 1", "colour_x", "unknown key"),
    ("[camera]\nfps = 0", "camera.fps", "must be > 0"),
    ("[camera]\nwidth = 64.5", "camera.width", "must be an integer"),
    ("[camera]\nd = [1, 2, 3]", "camera.d", "needs 0, 4, 5 or 8"),
    ("[camera.mount]\nz_m = -1", "camera.mount.z_m", "must be > 0"),
    ("[head]\npan_min_deg = 10\npan_max_deg = 5", "head.pan_max_deg", "must be > pan_min_deg"),
    ("[head]\nprotocol = \"rs485\"", "head.protocol", "must be visca or pelco-d"),
    ("[[posts]]\nx_m = 1\ny_m = 1\nmarker_id = 300", "posts[0].marker_id", "not in DICT_6X6_250"),
    ("[[posts]]\nx_m = 1\ny_m = 1", "posts[0].id", "needs a landmark id"),
    ("[[posts]]\nx_m = 1\ny_m = 1\nmarker_id = 3\n[[posts]]\nx_m = 2\ny_m = 1\nmarker_id = 3",
     "posts[1].id", "already used by posts[0]"),
    ("[[posts]]\nx_m = 1\ny_m = 1\nid = 4\ncolour = \"mauve\"", "posts[0].colour",
     "unknown colour"),
    ("[[posts]]\nx_m = \"one\"\ny_m = 1\nid = 4", "posts[0].x_m", "must be a finite number"),
    ("[walls]\nsegments = [[0, 0, 0, 0]]", "walls.segments[0]", "zero length"),
    ("[faults.encoders]\ndrop_rate = 2", "faults.encoders.drop_rate", "must be 0..1"),
    ("[faults.camera]\nbogus = 1", "faults.camera.bogus", "unknown key"),
])
def test_a_bad_world_is_one_line_naming_file_and_key(extra: str, key: str, needle: str) -> None:
    with pytest.raises(WorldFileError) as info:
        parse_world(MINIMAL + "\n" + extra if not extra.startswith("colour_x") else
                    extra + "\n" + MINIMAL, "bad.toml")
    msg = str(info.value)
    assert msg.startswith(f"bad.toml: {key}: ") and needle in msg and "\n" not in msg
    assert info.value.key == key


def test_route_errors_and_files(tmp_path: Path) -> None:
    with pytest.raises(WorldFileError, match=r"^w.toml: route.waypoints: must be a non-empty"):
        parse_world("[route]\nwaypoints = []", "w.toml")
    with pytest.raises(WorldFileError, match=r"route.waypoints\[1\]: speed must be > 0"):
        parse_world("[route]\nwaypoints = [[1, 1], [2, 2, 0]]", "w.toml")
    with pytest.raises(WorldFileError, match="not valid TOML"):
        parse_world("[route", "w.toml")
    with pytest.raises(WorldFileError, match="no such world file"):
        load_world(tmp_path / "none.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(WorldFileError, match="not UTF-8"):
        load_world(tmp_path / "bin.toml")


def test_route_motion_drives_the_loop_and_stops_at_the_end_of_an_open_route() -> None:
    params = DiffDriveParams()
    square = [Waypoint(2, 0, 0.5), Waypoint(2, 2, 0.5), Waypoint(0, 2, 0.5), Waypoint(0, 0, 0.5)]
    m = RouteMotion(params, square, start=Pose2D(0, 0, 0), loop=True)
    travel = 0.0
    for _ in range(6000):  # 60 s at 10 ms
        w = m.step(0.01)
        travel += (w.left_m + w.right_m) / 2
    assert m.laps >= 2 and not m.finished
    # a lap is the 8 m square (a little less: corners are cut within the tolerance)
    assert 7.0 * m.laps < travel < 8.5 * (m.laps + 1)
    open_route = RouteMotion(params, square[:2], start=Pose2D(0, 0, 0), loop=False)
    for _ in range(3000):
        open_route.step(0.01)
    assert open_route.finished and open_route.v_mps == 0.0
    end = open_route.pose
    assert math.hypot(end.x_m - 2, end.y_m - 2) < params.waypoint_tolerance_m
    again = RouteMotion(params, square, start=Pose2D(0, 0, 0))
    for _ in range(6000):
        again.step(0.01)
    assert again.pose == m.pose  # bit for bit
