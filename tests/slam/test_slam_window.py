"""Association over windows of poses (slam/runner/window.py): the cloned update against the
dense augmented-state EKF written out, the grouping of a window's points, the union view, the
camera on its sweeping head, and the runner over windows."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from slam.ekf import EkfSlam
from slam.errors import ModelError
from slam.evaluation import run_method
from slam.evaluation.experiment import BAILEY_WAYPOINTS, split_window
from slam.models import OdometryIncrementModel, RangeBearingModel
from slam.runner import LandmarkManagement, MotionStep, ObservationSet, SlamRunner
from slam.runner.window import (
    Window,
    WindowFov,
    WindowSettingsError,
    WindowState,
    clone_update,
    compensate,
    fuse_groups,
    group_points,
    sweep_turned,
    window_full,
)
from slam.sensor import MountedObservation, SectorFov
from slam.sim import LOW_NOISE, generate_map, simulate_run
from slam.sim.camera import CameraSensor, camera_from_mapping
from slam.sim.simulate import drive_route

RB = RangeBearingModel()
R = np.diag([0.1**2, math.radians(1.0) ** 2])
Q = np.diag([0.05**2, 0.02**2, math.radians(1.0) ** 2])


def _filter() -> EkfSlam:
    ekf = EkfSlam(np.array([0.0, 0.0, 0.1]), np.diag([0.01, 0.02, 0.001]),
                  OdometryIncrementModel(), RB)
    ekf.augment(np.array([[5.0, 0.3], [6.0, -0.4]]), R)
    return ekf


def _dense_reference(
    control: np.ndarray, z_a: np.ndarray, z_b: np.ndarray, mount_b: np.ndarray, z_new: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The augmented-state EKF written out densely: clone the pose at set A, predict (the
    clone untouched), update with A's observation of landmark 0 (from the clone) and B's of
    landmarks 0 and 1 (from the current pose, through B's mount) in one batch, then add A's
    second observation as a new landmark from the clone, then drop the clone."""
    ekf = _filter()
    n = ekf.x.shape[0]
    x = np.concatenate((ekf.x, ekf.x[:3]))
    j = np.zeros((n + 3, n))
    j[:n, :n] = np.eye(n)
    j[n:, :3] = np.eye(3)
    p = j @ ekf.P @ j.T
    new_pose, f_pose, f_u = OdometryIncrementModel().predict(x[:3], control, 0.0)
    f = np.eye(n + 3)
    f[:3, :3] = f_pose
    g = np.zeros((n + 3, 3))
    g[:3] = f_u
    x[:3] = new_pose
    p = f @ p @ f.T + g @ Q @ g.T
    mb = MountedObservation(RB, mount_b)
    rows = [(np.arange(n, n + 3), 3, RB, z_a[0]), (np.arange(3), 3, mb, z_b[0]),
            (np.arange(3), 5, mb, z_b[1])]
    h = np.zeros((6, n + 3))
    nu = np.zeros(6)
    for k, (pose_rows, lm, model, z) in enumerate(rows):
        zh, hp, hl = model.predict(x[pose_rows], x[lm : lm + 2])
        h[2 * k : 2 * k + 2, pose_rows] = hp
        h[2 * k : 2 * k + 2, lm : lm + 2] = hl
        nu[2 * k : 2 * k + 2] = RB.residual(z, zh)
    s = h @ p @ h.T + np.kron(np.eye(3), R)
    gain = p @ h.T @ np.linalg.inv(s)
    x = x + gain @ nu
    p = p - gain @ s @ gain.T
    lm, g_pose, g_z = RB.inverse(x[n:], z_new)
    m = n + 3
    big = np.zeros((m + 2, m + 2))
    big[:m, :m] = p
    big[m:, :m] = g_pose @ p[n:, :]
    big[:m, m:] = big[m:, :m].T
    big[m:, m:] = g_pose @ p[n:, n:] @ g_pose.T + g_z @ R @ g_z.T
    x = np.concatenate((x, lm))
    keep = np.r_[np.arange(n), np.arange(m, m + 2)]
    return x[keep], big[np.ix_(keep, keep)]


def test_clone_update_equals_the_dense_augmented_state_ekf() -> None:
    control = np.array([0.8, 0.1, math.radians(6.0)])
    mount_b = np.array([0.2, 0.0, 0.3])
    z_a = np.array([[5.1, 0.28], [4.0, 0.9]])  # landmark 0, and a new one
    z_b = np.array([[4.4, 0.08], [5.3, -0.72]])  # landmarks 0 and 1 through the mount
    ref_x, ref_p = _dense_reference(control, z_a, z_b, mount_b, z_a[1])

    ekf = _filter()
    st = WindowState("clone")
    st.add(ekf, 0, np.zeros(3), 0, 2)
    _, f_pose, f_u = ekf.propagate(control, 0.0)
    st.predict(f_pose, f_u @ Q @ f_u.T)
    ekf.predict(control, Q)
    st.add(ekf, 1, mount_b, 1, 2)
    models = [RB, MountedObservation(RB, mount_b)]
    z = np.vstack((z_a, z_b))
    out = clone_update(ekf, st, RB, models, z, np.stack([R] * 4), [0, 0, 1, 1],
                       [(0, 0), (2, 0), (3, 1)], [1], {})
    assert out.new_slots == [2]
    np.testing.assert_allclose(ekf.x, ref_x, atol=1e-10)
    np.testing.assert_allclose(ekf.P, ref_p, atol=1e-10)
    assert out.pair_nis.shape == (3,) and out.joint_nis > 0
    ekf.check_covariance()


def test_a_follower_updates_the_landmark_its_head_created() -> None:
    """Two sets of a window see one unmapped point: one landmark, initialised from the first
    set's clone and updated with the second observation (its covariance shrinks)."""
    ekf = _filter()
    st = WindowState("clone")
    st.add(ekf, 0, np.zeros(3), 0, 1)
    control = np.array([0.5, 0.0, 0.0])
    _, f_pose, f_u = ekf.propagate(control, 0.0)
    st.predict(f_pose, f_u @ Q @ f_u.T)
    ekf.predict(control, Q)
    st.add(ekf, 1, np.zeros(3), 1, 1)
    alone = ekf.copy()
    z = np.array([[4.0, 0.9], [3.7, 1.0]])
    one = clone_update(alone, dataclasses.replace(st), RB, [RB, RB], z[:1], R, [0], [], [0], {})
    both = clone_update(ekf, st, RB, [RB, RB], z, np.stack([R, R]), [0, 1], [], [0], {1: 0})
    assert one.new_slots == both.new_slots == [2]
    assert np.trace(ekf.landmark_cov(2)) < np.trace(alone.landmark_cov(2))


def test_replace_state_checks_its_shapes() -> None:
    ekf = _filter()
    with pytest.raises(ModelError, match="replace_state"):
        ekf.replace_state(ekf.x, ekf.P, appended=1)
    assert ekf.replace_state(np.r_[ekf.x, 1.0, 2.0], np.eye(ekf.x.size + 2), 1) == [2]


def test_compensation_moves_a_point_into_the_frame() -> None:
    """The same world point observed from two poses compensates to the same measurement; the
    odometry noise between them inflates its covariance."""
    lm = np.array([4.0, 3.0])
    a, b = np.array([0.0, 0.0, 0.2]), np.array([1.0, 0.5, 0.5])
    za, _, _ = RB.predict(a, lm)
    zb, _, _ = RB.predict(b, lm)
    e = np.diag([0.01, 0.01, 1e-3])
    for older in (True, False):
        out, cov = compensate(RB, RB, b, a, zb[None], R, e, older)
        np.testing.assert_allclose(out[0], za, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(cov[0] - R) > 0)


def test_group_points_one_per_set_and_fusion() -> None:
    z = np.array([[5.0, 0.10], [5.02, 0.101], [5.0, 0.102], [8.0, -0.5]])
    cov = np.stack([R] * 4)
    groups = group_points(RB, z, cov, [0, 1, 1, 1], 9.21)
    # observation 2 is the same point but of set 1, which observation 1 already gave
    assert groups == [[0, 1], [2], [3]]
    fused, fcov = fuse_groups(RB, z, cov, groups)
    np.testing.assert_allclose(fused[0], z[:2].mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(fcov[0], R / 2, atol=1e-15)
    np.testing.assert_array_equal(fused[1:], z[2:])


def test_window_rules_and_settings() -> None:
    assert Window().per_set and not Window(observations=3).per_set
    w = Window(observations=4, seconds=2.0)
    assert not window_full(w, [0, 10**8], [1, 2])
    assert window_full(w, [0, 10**8], [2, 2])
    assert window_full(w, [0, 2 * 10**9], [0, 0])
    assert window_full(Window(observations=100, max_sets=2), [0, 1], [0, 0])
    assert sweep_turned([-1.0, 0.0, 1.0, 0.5]) and not sweep_turned([-1.0, 0.0, 1.0])
    for bad in ({"observations": 0}, {"seconds": -1.0}, {"max_sets": 0},
                {"compensation": "magic"}, {"same_point_p": 1.0}):
        with pytest.raises(WindowSettingsError):
            Window(**bad)  # type: ignore[arg-type]
    assert split_window("lsda+window")[0] == "lsda"
    assert split_window("nn+odometry")[1] == Window(points=4, compensation="odometry")
    assert split_window("jcbb") == ("jcbb", None)


def test_window_fov_is_the_union_of_the_views() -> None:
    fov = SectorFov(8.0, math.radians(30.0))
    union = WindowFov(fov, [np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])])
    pts = np.array([[5 * math.cos(-1.0), 5 * math.sin(-1.0)], [5 * math.cos(1.0),
                    5 * math.sin(1.0)], [5.0, 0.0], [9.0, 0.0]])
    assert union.contains(pts).tolist() == [True, True, False, False]


def test_camera_sweeps_and_sees_its_sector() -> None:
    cam = CameraSensor()
    assert cam.sweep_s == pytest.approx(1.0)
    assert [round(cam.pan_at(t), 6) for t in (0.0, 0.5, 1.0, 1.5, 2.0)] == pytest.approx(
        [-math.radians(60), 0.0, math.radians(60), 0.0, -math.radians(60)]
    )
    lms = np.array([[5.0, 0.0], [0.0, 5.0], [9.0, 0.0], [5.0, 2.0]])
    assert cam.visible(np.zeros(3), lms, np.zeros(3)).tolist() == [0, 3]
    assert cam.visible(np.zeros(3), lms, np.array([0.0, 0.0, math.pi / 2])).tolist() == [1]
    with pytest.raises(ModelError, match="fov"):
        camera_from_mapping({"fov_deg": "wide"}, "x.toml")
    with pytest.raises(ModelError, match="unknown camera setting"):
        camera_from_mapping({"zoom": 2}, "x.toml")


@pytest.fixture(scope="module")
def camera_sim() -> object:
    route = drive_route(BAILEY_WAYPOINTS[:4], dataclasses.replace(_vehicle()))
    lms = generate_map(route.poses[::40, :2], 9000.0, np.random.default_rng(1))
    return simulate_run(lms, route, LOW_NOISE, np.random.default_rng(3), camera=CameraSensor())


def _vehicle() -> object:
    from slam.sim.params import VehicleParams

    return VehicleParams()


def test_a_window_of_one_set_is_the_per_scan_runner(camera_sim: object) -> None:
    per_scan = run_method(camera_sim, "jcbb", management=LandmarkManagement())  # type: ignore[arg-type]
    alone = run_method(camera_sim, "jcbb", management=LandmarkManagement(),  # type: ignore[arg-type]
                       window=Window(max_sets=1, observations=5))
    np.testing.assert_array_equal(per_scan.est_poses, alone.est_poses)
    np.testing.assert_array_equal(per_scan.outcomes, alone.outcomes)


@pytest.mark.parametrize("compensation", ["clone", "odometry"])
def test_windows_over_the_camera_run(camera_sim: object, compensation: str) -> None:
    """known over windows of the sweeping camera: no false pairing, no duplicate; LSDA runs
    its own method on windows far more often than per scan, where it falls back to JCBB."""
    w = Window(points=4, compensation=compensation)  # type: ignore[arg-type]
    known = run_method(camera_sim, "known", management=LandmarkManagement(), window=w)  # type: ignore[arg-type]
    tot = known.totals()
    assert tot["fp"] == 0 and tot["false_new"] == 0 and known.duplicates == 0
    assert known.failure is None and known.counts["decisions"] < known.scans_done / 3
    assert np.all(np.isfinite(known.nees)) and float(np.mean(known.nees)) < 10
    one = {"single_pair": True}
    lsda_w = run_method(camera_sim, "lsda", management=LandmarkManagement(), window=w,  # type: ignore[arg-type]
                        options=one)
    lsda_s = run_method(camera_sim, "lsda", management=LandmarkManagement(), options=one)  # type: ignore[arg-type]
    own_w = lsda_w.counts["decisions_own_method"] / lsda_w.counts["decisions_with_observations"]
    own_s = lsda_s.counts["decisions_own_method"] / lsda_s.counts["decisions_with_observations"]
    assert own_s < 0.2 < 0.8 < own_w


def test_runner_window_with_odometry_increments() -> None:
    """A robot driving ahead past one landmark on each side, one observation a set: a window
    of 2 sets pairs both sets' sightings with the landmarks the first window made."""
    lms = np.array([[3.0, 1.0], [3.0, -1.0]])
    runner = SlamRunner(OdometryIncrementModel(), RB, "nn", control_cov=Q * 0.01,
                        noise_cov=R, fov=SectorFov(8.0, math.pi / 2),
                        window=Window(observations=2))
    pose = np.zeros(3)
    for k in range(8):
        runner.step(MotionStep(k * 10**8 + 1, np.array([0.1, 0.0, 0.0])))
        pose = pose + [0.1, 0.0, 0.0]
        j = k % 2
        z, _, _ = RB.predict(pose, lms[j])
        runner.step(ObservationSet(k * 10**8 + 2, z[None], true_ids=(j,)))
    log = runner.finish()
    assert len(log.decisions) == 4 and log.landmarks.shape == (2, 2)
    assert sum(d.outcomes[0] for d in log.decisions if d.outcomes is not None) == 6
    np.testing.assert_allclose(log.landmarks, lms, atol=1e-6)


def test_lsda_single_pair_verifies_a_window_with_one_mapped_landmark() -> None:
    """Three points, one of them a mapped landmark: without ``single_pair`` no hypothesis can
    be fitted (one pair shows no rotation) and LSDA falls back to JCBB; with it LSDA pairs
    the landmark itself and declares the others new."""
    from slam.association import make_associator
    from slam.association.base import Scan

    ekf = EkfSlam(np.zeros(3), np.diag([0.04, 0.04, 1e-3]), OdometryIncrementModel(), RB)
    ekf.augment(np.array([[5.0, 0.2]]), R)
    pts = np.array([[5.0 * math.cos(0.2), 5.0 * math.sin(0.2)], [3.0, -4.0], [6.0, 3.5]])
    z = np.column_stack((np.hypot(pts[:, 0], pts[:, 1]), np.arctan2(pts[:, 1], pts[:, 0])))
    scan = Scan(z + [0.05, 0.002], R)
    for single, fallback in ((False, ["lsda.no_verified_hypothesis"]), (True, [])):
        res = make_associator("lsda", fov=None, single_pair=single).associate(ekf, scan)
        assert [f.key for f in res.diagnostics.fallbacks] == fallback
        assert res.pairs == [(0, 0)] and res.new == [1, 2]


def test_sweep_windows_follow_the_head(camera_sim: object) -> None:
    """``sweep=True``: a decision covers the frames of one sweep (1 s, 5 frames of 0.2 s;
    the frame at the turn ends it), ``known`` stays exact."""
    from slam.sim.simulate import SimRun

    assert isinstance(camera_sim, SimRun)
    from slam.models import BicycleModel
    from slam.sim.stream import sim_steps

    runner = SlamRunner(
        BicycleModel(camera_sim.vehicle.wheelbase_m), RB, "known",
        initial_pose=camera_sim.initial_estimate,
        initial_pose_cov=camera_sim.noise.initial_pose_cov,
        control_cov=camera_sim.noise.control_cov, fov=SectorFov(8.0, math.radians(30.0)),
        window=Window(sweep=True), require_true_ids=True,
    )
    log = runner.run(sim_steps(camera_sim))
    spans = [len(d.sets) for d in log.decisions]
    assert max(spans) <= 6 and sorted(set(spans[1:-1])) == [5]
    assert sum(d.outcomes[1] for d in log.decisions if d.outcomes is not None) == 0
