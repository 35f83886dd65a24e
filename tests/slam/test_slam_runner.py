"""The runner (slam/runner): steps and their checks, time order, per-call overrides, the
simulator as a producer (equal to a hand-written loop bit for bit), moving objects, a mounted
sensor, the NIS of each decision, the filter factory; and the scorer (ATE, NIS, NEES)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam import (
    EkfSlam,
    MotionStep,
    MountedObservation,
    ObservationSet,
    SlamRunner,
    Trajectory,
    ate,
    make_associator,
    score_run,
)
from slam.association import Scan, apply_association
from slam.association.scoring import AssociationScorer
from slam.errors import CovarianceError, ModelError, StreamError, StreamOrderError
from slam.evaluation import run_method
from slam.evaluation.experiment import BAILEY_WAYPOINTS
from slam.evaluation.scoring import chi_square_summary
from slam.evaluation.trajectory import align_se2, associate_by_time
from slam.models import (
    BicycleModel,
    CartesianPointModel,
    OdometryIncrementModel,
    RangeBearingModel,
    SensorFov,
)
from slam.sensor import SectorFov, compose
from slam.sim import LOW_NOISE, generate_map, simulate_run
from slam.sim.simulate import drive_route
from slam.sim.stream import sim_steps

R = np.diag([0.05**2, math.radians(1.0) ** 2])
Q3 = np.diag([1e-4, 1e-4, 1e-5])


@pytest.fixture(scope="module")
def short_sim():
    route = drive_route(BAILEY_WAYPOINTS[:3])
    lm = generate_map(route.poses[::40, :2], 9000.0, np.random.default_rng(1), corridor_m=35.0)
    return simulate_run(lm, route, LOW_NOISE, np.random.default_rng(np.random.SeedSequence([7, 0])))


def _runner(**kw):
    kw.setdefault("control_cov", Q3)
    kw.setdefault("noise_cov", R)
    return SlamRunner(OdometryIncrementModel(), RangeBearingModel(), kw.pop("da", "nn"), **kw)


# ---- steps --------------------------------------------------------------------------------
def test_steps_check_their_inputs() -> None:
    with pytest.raises(StreamError, match="stamp_ns must be an integer"):
        MotionStep(1.5, [0.1, 0.0, 0.0])  # type: ignore[arg-type]
    with pytest.raises(StreamError, match="control is not finite"):
        MotionStep(1, [math.nan, 0.0, 0.0])
    with pytest.raises(StreamError, match=r"control_cov must have shape \(3, 3\)"):
        MotionStep(1, [0.1, 0.0, 0.0], np.eye(2))
    with pytest.raises(StreamError, match="control_cov is not positive semi-definite"):
        MotionStep(1, [0.1, 0.0, 0.0], np.diag([1.0, -1.0, 1.0]))
    MotionStep(1, [0.1, 0.0, 0.0], np.zeros((3, 3)))  # no noise: semi-definite, accepted
    with pytest.raises(StreamError, match="dt_s must be finite"):
        MotionStep(1, [0.1, 0.0], dt_s=-1.0)
    with pytest.raises(ModelError, match=r"ObservationSet.z\[0\] is not finite"):
        ObservationSet(1, [[math.nan, 0.0]])
    with pytest.raises(CovarianceError, match=r"ObservationSet.noise_cov\[1\]"):
        ObservationSet(1, [[1.0, 0.0], [2.0, 0.0]], np.stack([R, -R]))
    with pytest.raises(StreamError, match="moving has 1 flags for 2"):
        ObservationSet(1, [[1.0, 0.0], [2.0, 0.0]], R, moving=[True])
    with pytest.raises(ModelError, match="sensor_pose must be a finite"):
        ObservationSet(1, [[1.0, 0.0]], R, sensor_pose=[0.0, 0.0])


def test_time_order_and_missing_covariances_are_typed_errors() -> None:
    r = _runner(control_cov=None, noise_cov=None)
    with pytest.raises(StreamError, match="no control_cov and the runner no default"):
        r.predict([0.1, 0.0, 0.0], stamp_ns=10)
    r.predict([0.1, 0.0, 0.0], Q3, stamp_ns=20)
    with pytest.raises(StreamOrderError, match="at 15 ns is earlier than the step before it"):
        r.predict([0.1, 0.0, 0.0], Q3, stamp_ns=15)
    with pytest.raises(StreamError, match="no noise_cov"):
        r.observe([[5.0, 0.0]], stamp_ns=30)
    with pytest.raises(StreamError, match="a step must be a MotionStep"):
        r.step("nope")  # type: ignore[arg-type]
    d = r.observe([[5.0, 0.0]], R, stamp_ns=20)  # equal stamps: allowed, after the motion
    assert d is not None and d.new == [0] and d.motion_index == 1 and d.sets == (0,)


def test_dt_from_the_stamps_or_given() -> None:
    """A model that integrates over time takes dt_s from the step, else from the stamps since
    the previous motion step (or the runner's start)."""
    def runner(**kw):
        return SlamRunner(BicycleModel(4.0), RangeBearingModel(), "nn",
                          control_cov=np.diag([0.01, 1e-4]), noise_cov=R, **kw)

    a, b = runner(), runner(start_ns=0)
    a.step(MotionStep(25_000_000, [3.0, 0.1], dt_s=0.025))
    b.step(MotionStep(25_000_000, [3.0, 0.1]))
    a.step(MotionStep(75_000_000, [3.0, 0.1], dt_s=0.05))
    b.step(MotionStep(75_000_000, [3.0, 0.1]))
    np.testing.assert_array_equal(a.ekf.x, b.ekf.x)
    np.testing.assert_array_equal(a.ekf.P, b.ekf.P)
    with pytest.raises(StreamError, match="first motion step needs dt_s"):
        runner().step(MotionStep(1, [3.0, 0.1]))


def test_per_call_overrides_win_over_the_defaults() -> None:
    a, b = _runner(), _runner()
    big = Q3 * 100
    a.predict([0.1, 0.0, 0.0], big, stamp_ns=1)
    b.predict([0.1, 0.0, 0.0], stamp_ns=1)
    np.testing.assert_allclose(a.ekf.pose_cov, big)
    np.testing.assert_allclose(b.ekf.pose_cov, Q3)


# ---- the simulator through the runner ------------------------------------------------------
def _hand_loop(sim, method: str):
    """The experiment's loop written out (predict every control, associate, score, apply at
    every scan): the reference the runner must equal bit for bit."""
    fov = SensorFov(sim.vehicle.max_range_m, sim.vehicle.front_half_plane)
    assoc = make_associator(method, seed=0, fov=fov)
    ekf = EkfSlam(sim.initial_estimate, sim.noise.initial_pose_cov,
                  BicycleModel(sim.vehicle.wheelbase_m), RangeBearingModel())
    scorer = AssociationScorer()
    step, poses, outcomes = 0, [], []
    for k, scan in enumerate(sim.scans):
        for t in range(step, int(sim.scan_steps[k])):
            ekf.predict(sim.controls[t], sim.noise.control_cov, sim.vehicle.control_dt_s)
        step = int(sim.scan_steps[k])
        res = assoc.associate(ekf, scan)
        outcomes.append(scorer.score(scan.true_ids, res))
        apply_association(ekf, scan, res)
        scorer.commit_new(scan.true_ids, res)
        poses.append(np.concatenate((ekf.pose, ekf.pose_cov.ravel())))
    return np.array(poses), np.array(outcomes), ekf


@pytest.mark.parametrize("method", ["known", "nn", "lsda"])
def test_run_method_equals_the_hand_written_loop(short_sim, method: str) -> None:
    poses, outcomes, ekf = _hand_loop(short_sim, method)
    r = run_method(short_sim, method, seed=0)
    assert r.failure is None and r.scans_done == len(short_sim.scans)
    np.testing.assert_array_equal(r.est_poses, poses[:, :3])
    np.testing.assert_array_equal(r.pose_covs.reshape(-1, 9), poses[:, 3:])
    np.testing.assert_array_equal(r.outcomes, outcomes)
    np.testing.assert_array_equal(r.final_landmarks, ekf.landmarks)


def test_the_simulator_stream(short_sim) -> None:
    steps = list(sim_steps(short_sim))
    motion = [s for s in steps if isinstance(s, MotionStep)]
    sets = [s for s in steps if isinstance(s, ObservationSet)]
    assert len(motion) == short_sim.controls.shape[0] and len(sets) == len(short_sim.scans)
    stamps = [s.stamp_ns for s in steps]
    assert stamps == sorted(stamps) and motion[0].stamp_ns == 25_000_000
    assert sets[0].stamp_ns == short_sim.scans[0].stamp_ns == 8 * 25_000_000
    np.testing.assert_array_equal(sets[3].true_pose, short_sim.true_pose_at_scan(3))


def test_score_run_of_the_simulator(short_sim) -> None:
    fov = SensorFov()
    runner = SlamRunner(BicycleModel(4.0), RangeBearingModel(), "known",
                        initial_pose=short_sim.initial_estimate,
                        initial_pose_cov=short_sim.noise.initial_pose_cov,
                        control_cov=short_sim.noise.control_cov, fov=fov)
    log = runner.run(sim_steps(short_sim))
    score = score_run(log)
    r = run_method(short_sim, "known")
    np.testing.assert_array_equal(score.nees, r.nees)
    assert score.association == r.totals() and score.duplicates == 0
    assert score.scored_decisions == score.decisions == len(short_sim.scans)
    # joint NIS of each update equals nu' S^-1 nu of the filter's own update
    assert all(d.joint_dof == 2 * len(d.pairs) for d in log.decisions)
    assert score.nis_joint.n == len(short_sim.scans) - 1  # the first scan has no pairing
    assert 0.7 < score.nis_joint.mean_per_dof < 1.5 and 0.7 < score.nis_pairs.mean_per_dof < 1.5
    assert score.ate_aligned.rmse_m <= score.ate_unaligned.rmse_m
    assert score.ate_unaligned.rmse_m == pytest.approx(
        math.sqrt(np.mean(np.sum((r.est_poses[:, :2] - r.true_poses[:, :2]) ** 2, axis=1))))


def test_decision_nis_equals_the_joint_innovation_before_the_update() -> None:
    r = _runner(da="nn")
    r.observe([[5.0, 0.2], [8.0, -0.3]], stamp_ns=0)
    r.predict([0.2, 0.01, 0.01], stamp_ns=1)
    z = np.array([[4.85, 0.19], [7.83, -0.32]])
    inn = r.ekf.joint_innovation(z, R, [0, 1])
    expected = float(inn.nu @ np.linalg.solve(inn.S, inn.nu))
    d = r.observe(z, stamp_ns=2)
    assert d.joint_dof == 4 and d.joint_nis == pytest.approx(expected, rel=1e-10)
    for k in range(2):
        s, nu = inn.S[2 * k:2 * k + 2, 2 * k:2 * k + 2], inn.nu[2 * k:2 * k + 2]
        assert d.pair_nis[k] == pytest.approx(float(nu @ np.linalg.solve(s, nu)), rel=1e-10)


# ---- moving objects, mounted sensors, the filter factory ---------------------------------
def test_moving_objects_stay_out_of_the_map_unless_included() -> None:
    z = [[5.0, 0.2], [6.0, 0.9], [8.0, -0.3]]
    r = _runner()
    d = r.observe(z, stamp_ns=0, moving=[False, True, False])
    assert d.excluded_moving == 1 and d.new == [0, 2] and r.ekf.n_landmarks == 2
    assert [i for _, i in d.obs_refs] == [0, 2] and r.counts["excluded_moving"] == 1
    inc = _runner(include_moving=True)
    assert inc.observe(z, stamp_ns=0, moving=[False, True, False]).new == [0, 1, 2]


@pytest.mark.parametrize("model", [RangeBearingModel(), CartesianPointModel()])
def test_mounted_observation_jacobians_against_finite_differences(model) -> None:
    mount = np.array([0.3, -0.1, 0.4])
    obs = MountedObservation(model, mount)
    pose, lm = np.array([1.0, 2.0, 0.7]), np.array([6.0, 4.5])
    z, hp, hl = obs.predict(pose, lm)
    sensor, _ = compose(pose, mount)
    np.testing.assert_allclose(z, model.predict(sensor, lm)[0])
    eps = 1e-6
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        num = model.residual(obs.predict(pose + d, lm)[0], obs.predict(pose - d, lm)[0])
        np.testing.assert_allclose(hp[:, i], num / (2 * eps), atol=1e-6)
    back, gp, gz = obs.inverse(pose, z)
    np.testing.assert_allclose(back, lm, atol=1e-12)
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        num = obs.inverse(pose + d, z)[0] - obs.inverse(pose - d, z)[0]
        np.testing.assert_allclose(gp[:, i], num / (2 * eps), atol=1e-6)
    # robot-frame points: the landmark seen from the robot
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = lm - pose[:2]
    np.testing.assert_allclose(obs.to_robot_xy(z)[0], [c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def test_a_mounted_sensor_maps_the_landmarks_where_they_are() -> None:
    """A camera 0.4 m ahead, turned 90 deg left, with a 60 deg field of view: the runner with
    its mount maps the landmarks at their true places; without the mount it would not."""
    mount = np.array([0.4, 0.0, math.pi / 2])
    lms = np.array([[0.4, 5.0], [1.5, 6.0], [-1.0, 4.0]])
    fov = SectorFov(10.0, math.radians(30))
    model = RangeBearingModel()
    runs = {}
    for name, m in (("mounted", mount), ("ignored", np.zeros(3))):
        r = SlamRunner(OdometryIncrementModel(), model, "nn", noise_cov=R * 0.01,
                       control_cov=Q3, sensor_pose=m, fov=fov)
        pose = np.zeros(3)
        for k in range(5):
            z = MountedObservation(model, mount).predict_batch(pose, lms)[0]
            r.observe(z, stamp_ns=2 * k)
            r.predict([0.1, 0.0, 0.0], stamp_ns=2 * k + 1)
            pose = pose + [0.1, 0.0, 0.0]
        runs[name] = r.ekf.landmarks
    np.testing.assert_allclose(runs["mounted"], lms, atol=0.05)
    wrong = runs["ignored"]
    assert np.hypot(*(wrong[:, None, :] - lms[None, :, :]).transpose(2, 0, 1)).min() > 0.3
    # the associators test their field of view in the sensor's frame
    r = SlamRunner(OdometryIncrementModel(), model, "nn", noise_cov=R, control_cov=Q3,
                   sensor_pose=mount, fov=fov)
    z = MountedObservation(model, mount).predict_batch(np.zeros(3), lms)[0]
    r.observe(z, stamp_ns=0)
    assert r.observe(z, stamp_ns=1).n_predicted == 3


def test_the_filter_factory_takes_the_options() -> None:
    seen = {}

    def factory(pose, pose_cov, motion, observation, **options):
        seen.update(options)
        return EkfSlam(pose, pose_cov, motion, observation, update_form=options["update_form"])

    r = _runner(filter_factory=factory, filter_options={"update_form": "joseph", "policy": "x"})
    assert seen == {"update_form": "joseph", "policy": "x"} and r.ekf.update_form == "joseph"


# ---- the scorer ---------------------------------------------------------------------------
def test_ate_aligns_a_rotated_and_shifted_estimate() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(50, dtype=np.int64) * 100_000_000
    truth = np.column_stack((np.cumsum(rng.normal(0.5, 0.1, 50)), np.sin(np.arange(50) / 5),
                             rng.uniform(-1, 1, 50)))
    phi, shift = 0.3, np.array([2.0, -1.0])
    c, s = math.cos(phi), math.sin(phi)
    est = truth.copy()
    est[:, :2] = truth[:, :2] @ np.array([[c, -s], [s, c]]).T + shift
    est[:, 2] = truth[:, 2] + phi
    got_phi, got_t = align_se2(est[:, :2], truth[:, :2])
    assert got_phi == pytest.approx(-phi, abs=1e-12)
    a = ate(Trajectory(t, est), Trajectory(t, truth))
    assert a.aligned and a.rmse_m == pytest.approx(0.0, abs=1e-9)
    assert a.heading_rmse_rad == pytest.approx(0.0, abs=1e-9)
    u = ate(Trajectory(t, est), Trajectory(t, truth), align=False)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    assert not u.aligned and u.rmse_m == pytest.approx(float(np.sqrt(np.mean(err**2))))
    # association by time: nearest within the tolerance, the rest unmatched
    i, j = associate_by_time(np.array([0, 104_000_000, 5_000_000_000_000]), t)
    assert i.tolist() == [0, 1] and j.tolist() == [0, 1]
    late = ate(Trajectory(np.append(t, 10**15), np.vstack((est, est[-1]))), Trajectory(t, truth))
    assert late.unmatched == 1 and late.n == 50


def test_chi_square_summary_of_chi_square_samples() -> None:
    rng = np.random.default_rng(0)
    dof = rng.integers(2, 30, 20000)
    s = chi_square_summary(rng.chisquare(dof), dof)
    assert s.inside == pytest.approx(0.95, abs=0.006)
    assert s.mean_per_dof == pytest.approx(1, abs=0.01)
    assert s.above == pytest.approx(0.025, abs=0.004)


def test_the_runners_scan_made_without_a_second_check_is_the_checked_one() -> None:
    """Scan.prechecked (the runner's scan of an already checked set) holds what the
    constructor would: the same arrays, ids, stamp and map slots."""
    rng = np.random.default_rng(5)
    z = rng.uniform(1, 10, (4, 2))
    r = np.stack([np.diag([0.01, 0.002]) * (1 + i) for i in range(4)])
    for noise, ids, slots in ((r, (1, 2, 3, -1), [0, 2]), (r[0], None, None)):
        a = Scan(z, noise, ids, 17, slots)
        b = Scan.prechecked(z, noise, ids, 17, None if slots is None else np.array(slots))
        assert a.z.tobytes() == b.z.tobytes() and a.noise_cov.tobytes() == b.noise_cov.tobytes()
        assert (a.true_ids, a.stamp_ns, a.size) == (b.true_ids, b.stamp_ns, b.size)
        assert (a.map_slots is None) == (b.map_slots is None)
        if a.map_slots is not None and b.map_slots is not None:
            assert a.map_slots.dtype == b.map_slots.dtype == np.intp
            np.testing.assert_array_equal(a.map_slots, b.map_slots)
