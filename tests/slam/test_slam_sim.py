"""The simulator: parameters equal docs/slam_association.md section 7, Bailey's files, the
route, the noise, visibility statistics of the maps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from slam.errors import MapFileError, ModelError
from slam.evaluation.experiment import (  # Bailey's route: the 17 waypoints of his dense map
    BAILEY_WAYPOINTS,
    DEFAULT_CORRIDOR_M,
    DEFAULT_DENSITY_PER_KM2,
)
from slam.geometry import wrap_angle
from slam.sim import (
    HIGH_NOISE,
    LOW_NOISE,
    VehicleParams,
    distance_to_polyline,
    generate_map,
    noise_params,
    parse_points_csv,
    simulate_run,
    visibility_stats,
)
from slam.sim.simulate import drive_route, visible_landmarks


def test_parameters_equal_lsda_md() -> None:
    v = VehicleParams()
    assert (v.speed_mps, v.wheelbase_m) == (3.0, 4.0)
    assert v.max_steer_rad == math.radians(30.0)
    assert v.max_steer_rate_radps == math.radians(20.0)
    assert v.control_dt_s == 0.025
    assert v.observe_dt_s == pytest.approx(0.2)
    assert v.at_waypoint_m == 1.0
    assert v.max_range_m == 30.0 and v.front_half_plane
    np.testing.assert_array_equal(LOW_NOISE.initial_pose_cov, np.diag([1e-4, 1e-4, 1e-4]))
    deg = math.pi / 180
    np.testing.assert_allclose(LOW_NOISE.control_cov, np.diag([0.3**2, (3 * deg) ** 2]), 1e-15)
    np.testing.assert_allclose(LOW_NOISE.sensor_cov, np.diag([0.1**2, (1 * deg) ** 2]), 1e-15)
    for name in ("initial_pose_cov", "control_cov", "sensor_cov"):
        np.testing.assert_allclose(getattr(HIGH_NOISE, name), 10 * getattr(LOW_NOISE, name))
    assert noise_params("high") is HIGH_NOISE
    with pytest.raises(ModelError, match="unknown noise level"):
        noise_params("medium")


def test_bailey_files(shared_data: Path) -> None:
    d = shared_data / "bailey"
    dense = parse_points_csv((d / "example_densemap_lm.csv").read_text())
    web = parse_points_csv((d / "example_webmap_lm.csv").read_text())
    wp = parse_points_csv((d / "example_densemap_wp.csv").read_text())
    assert dense.shape == (135, 2) and web.shape == (35, 2) and wp.shape == (17, 2)
    np.testing.assert_array_equal(dense[0], [2.992211838, -25.70093458])
    np.testing.assert_array_equal(wp, BAILEY_WAYPOINTS)
    route = drive_route(wp)
    # at most 2 visible on the web map; the dense map does not give 8 to 20 (section 7)
    assert visibility_stats(web, route).max == 2
    vis = visibility_stats(dense, route)
    assert (vis.min, vis.max) == (1, 15)
    assert vis.mean == pytest.approx(5.1222, abs=1e-4)
    assert vis.fraction_between(8, 20) == pytest.approx(0.1048, abs=1e-4)


def test_generated_map_files(tmp_path: Path) -> None:
    """The stand-in for Bailey's files (test_bailey_files is ``realdata``): a map generated
    along his route, written in his CSV format (10 significant digits), read back."""
    lm, route = _default_world()
    for name, points in (("lm", lm), ("wp", BAILEY_WAYPOINTS)):
        rows = "".join(f"{x:.10g},{y:.10g}\n" for x, y in points)
        (tmp_path / f"generated_{name}.csv").write_text("x,y\n" + rows)
    parsed = parse_points_csv((tmp_path / "generated_lm.csv").read_text())
    wp = parse_points_csv((tmp_path / "generated_wp.csv").read_text())
    assert parsed.shape == (408, 2) and wp.shape == (17, 2)
    np.testing.assert_array_equal(wp, BAILEY_WAYPOINTS)  # the route's own 10 digits
    np.testing.assert_allclose(parsed, lm, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(drive_route(wp).poses, route.poses)
    vis = visibility_stats(parsed, route)
    assert (vis.min, vis.max) == (8, 17)
    assert vis.mean == pytest.approx(12.7, abs=0.05)


@pytest.mark.parametrize(
    "text,match",
    [
        ("", "empty"),
        ("a,b\n1,2\n", "header"),
        ("x,y\n", "no points"),
        ("x,y\n1,2,3\n", "line 2: expected 2 columns"),
        ("x,y\n1,2\n3,abc\n", "line 3: not a number"),
        ("x,y\n1,nan\n", "not finite"),
    ],
)
def test_bad_map_files(text: str, match: str) -> None:
    with pytest.raises(MapFileError, match=match):
        parse_points_csv(text, "bad.csv")


def test_route_follows_waypoints_within_limits() -> None:
    v = VehicleParams()
    route = drive_route(BAILEY_WAYPOINTS, v)
    assert route.n_steps == 8778
    assert route.length_m() == pytest.approx(8778 * 3.0 * 0.025)
    # every waypoint is reached within 1 m, in order
    last = 0
    for wp in BAILEY_WAYPOINTS:
        d = np.hypot(*(route.poses[last:, :2] - wp).T)
        hit = int(np.argmax(d < v.at_waypoint_m))
        assert d[hit] < v.at_waypoint_m
        last += hit
    steer = route.controls[:, 1]
    assert np.max(np.abs(steer)) <= v.max_steer_rad + 1e-12
    rate = np.abs(np.diff(np.concatenate(([0.0], steer))))
    assert np.max(rate) <= v.max_steer_rate_radps * v.control_dt_s + 1e-12
    np.testing.assert_array_equal(route.controls[:, 0], 3.0)
    with pytest.raises(ModelError):
        drive_route(np.zeros((0, 2)))


def test_a_route_that_ends_where_it_starts_is_refused() -> None:
    """A single waypoint within ``at_waypoint_m`` of the start: no control step, no scan; a
    run of it scored nothing (NEES nan) and exited 0. Now a ModelError naming the reach."""
    with pytest.raises(ModelError, match="ends where it starts.*1 m"):
        drive_route(np.array([[0.3, 0.2]]))
    assert drive_route(np.array([[1.2, 0.0]])).controls.shape[0] >= 1  # just out of reach


def _default_world():
    route = drive_route(BAILEY_WAYPOINTS)
    lm = generate_map(
        route.poses[::40, :2],
        DEFAULT_DENSITY_PER_KM2,
        np.random.default_rng(1),
        corridor_m=DEFAULT_CORRIDOR_M,
    )
    return lm, route


def test_default_and_stress_maps_visibility() -> None:
    lm, route = _default_world()
    assert lm.shape[0] == 408
    vis = visibility_stats(lm, route)
    assert (vis.min, vis.max) == (8, 17)
    assert vis.mean == pytest.approx(12.7, abs=0.05)
    assert vis.fraction_between(8, 20) == 1.0
    stress = generate_map(route.poses[::40, :2], 30000.0, np.random.default_rng(1), corridor_m=35)
    svis = visibility_stats(stress, route)
    assert svis.min >= 30
    assert svis.mean == pytest.approx(40.6, abs=0.1)


def test_generated_map_density_and_separation() -> None:
    route = np.array([[0.0, 0.0], [500.0, 0.0]])
    expected = 4000 * (500 * 40 + math.pi * 20**2) / 1e6  # 85.0 in the 20 m corridor
    spread = {}
    for layout, rel in (("stratified", 0.05), ("uniform", 0.1)):
        counts = []
        for seed in range(5):
            lm = generate_map(
                route,
                4000.0,
                np.random.default_rng(seed),
                corridor_m=20.0,
                min_separation_m=3.0,
                layout=layout,
            )
            counts.append(lm.shape[0])
            assert np.all(distance_to_polyline(lm, route) <= 20.0)
            d = np.hypot(*(lm[:, None] - lm[None]).transpose(2, 0, 1))
            np.fill_diagonal(d, np.inf)
            assert d.min() >= 3.0
        assert np.mean(counts) == pytest.approx(expected, rel=rel)
        spread[layout] = np.ptp(counts)
    # the stratified layout varies far less than a Poisson process
    assert spread["stratified"] < spread["uniform"] / 4
    with pytest.raises(MapFileError):
        generate_map(route, 0.0, np.random.default_rng(0))
    with pytest.raises(MapFileError, match="layout"):
        generate_map(route, 10.0, np.random.default_rng(0), layout="hex")


def _assert_cov(samples: np.ndarray, cov: np.ndarray) -> None:
    """The samples, whitened by cov, have unit covariance and zero mean (5 sigma)."""
    n = samples.shape[0]
    w = samples @ np.linalg.inv(np.linalg.cholesky(cov)).T
    assert np.all(np.abs(w.mean(axis=0)) < 5 / math.sqrt(n))
    np.testing.assert_allclose(np.cov(w.T), np.eye(2), atol=5 * math.sqrt(2 / n))


def test_simulated_noise_and_ids() -> None:
    route = drive_route(BAILEY_WAYPOINTS[:3])
    lm = generate_map(route.poses[::40, :2], 9000.0, np.random.default_rng(1), corridor_m=35)
    sim = simulate_run(lm, route, HIGH_NOISE, np.random.default_rng(11))
    # controls: the truth plus noise of covariance Q
    dq = sim.controls - route.controls
    _assert_cov(dq, HIGH_NOISE.control_cov)
    # observations: true range-bearing of the true ids from the true pose, plus noise R
    res = []
    for k, scan in enumerate(sim.scans):
        pose = sim.true_pose_at_scan(k)
        ids = np.asarray(scan.true_ids)
        assert sorted(ids.tolist()) == visible_landmarks(pose, lm, sim.vehicle).tolist()
        assert np.all(np.diff(scan.z[:, 1]) >= 0)  # ordered by bearing, not by id
        d = lm[ids] - pose[:2]
        ztrue = np.column_stack((np.hypot(*d.T), np.arctan2(d[:, 1], d[:, 0]) - pose[2]))
        r = scan.z - ztrue
        r[:, 1] = wrap_angle(r[:, 1])
        res.append(r)
    _assert_cov(np.vstack(res), HIGH_NOISE.sensor_cov)
    assert sim.scan_steps[0] == 8 and np.all(np.diff(sim.scan_steps) == 8)
    assert sim.scans[1].stamp_ns == 400_000_000
    # the same generator seed gives the same run; another seed another
    again = simulate_run(lm, route, HIGH_NOISE, np.random.default_rng(11))
    np.testing.assert_array_equal(again.controls, sim.controls)
    np.testing.assert_array_equal(again.scans[50].z, sim.scans[50].z)
    np.testing.assert_array_equal(again.initial_estimate, sim.initial_estimate)
    other = simulate_run(lm, route, HIGH_NOISE, np.random.default_rng(12))
    assert not np.array_equal(other.controls, sim.controls)
