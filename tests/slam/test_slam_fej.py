"""The First-Estimates-Jacobian filter: the global translation and rotation stay unobservable
through every Jacobian the filter uses (exactly under FEJ, not under the standard policy), the
Jacobians against central differences at the points FEJ evaluates them, and the per-landmark
bookkeeping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam.ekf import EkfSlam
from slam.errors import ModelError, SlamError
from slam.evaluation import run_method
from slam.evaluation.ideal import TruthLinearisedMotion
from slam.geometry import wrap_angle
from slam.models import (
    BicycleModel,
    CartesianPointModel,
    OdometryIncrementModel,
    RangeBearingModel,
    UnicycleModel,
)
from slam.sensor import MountedObservation

J = np.array([[0.0, -1.0], [1.0, 0.0]])
EPS = 1e-6

MOTIONS = {
    "bicycle": (BicycleModel(4.0), np.array([3.0, 0.25]), np.diag([0.09, 0.003]), 0.025),
    "unicycle": (UnicycleModel(), np.array([1.2, 0.4]), np.diag([0.01, 0.004]), 0.1),
    "odometry": (
        OdometryIncrementModel(), np.array([0.12, 0.01, 0.03]), np.diag([1e-4, 1e-4, 1e-4]),
        0.1,
    ),
}
OBSERVATIONS = {
    "range-bearing": RangeBearingModel(),
    "cartesian": CartesianPointModel(),
    # a sensor ahead of the axle, off-centre and turned (the runner's mounted sensor)
    "mounted": MountedObservation(RangeBearingModel(), np.array([0.6, 0.15, 0.3])),
}


def null_space(pose: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """The unobservable directions (n, 3) of a planar SLAM state at these points: translation
    in x, in y, and the rotation about the origin ``[J p; 1; J l_1; ...]``."""
    n = 3 + 2 * landmarks.shape[0]
    v = np.zeros((n, 3))
    v[0, 0] = v[1, 1] = 1.0
    v[3::2, 0] = v[4::2, 1] = 1.0
    v[:2, 2] = J @ pose[:2]
    v[2, 2] = 1.0
    v[3:, 2] = (landmarks @ J.T).reshape(-1)
    return v


def _noisy_z(model, pose: np.ndarray, lms: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    z, _, _ = model.predict_batch(pose, lms)
    return z + rng.normal(scale=[0.3, 0.03], size=z.shape)


def _drive(ekf: EkfSlam, name: str, rng: np.random.Generator, scans: int = 12) -> dict[str, float]:
    """Drive the filter through predicts, updates and augmentations, propagating the initial
    null space through exactly the Jacobians the filter uses (the linearised system's
    unobservable subspace), and return the largest |H V| over the updates per direction and
    the largest deviation of V from the null space at the FEJ points."""
    motion, u, q, dt = MOTIONS[name]
    truth = np.array([1.0, -2.0, 0.4])
    world = rng.uniform(-25.0, 25.0, size=(30, 2)) + truth[:2]
    v = null_space(ekf.pose, ekf.landmarks)
    worst = {"translation": 0.0, "rotation": 0.0, "fej_points": 0.0}
    seen: list[int] = []
    for scan in range(scans):
        for _ in range(5):
            _, f_pose, _ = ekf.propagate(u, dt)
            v[:3] = f_pose @ v[:3]  # the landmark rows of the propagation are identity
            ekf.predict(u, q, dt)
            truth = motion.predict(truth, u + rng.normal(scale=np.sqrt(np.diag(q))), dt)[0]
        old = [i for i in seen if rng.random() < 0.7]
        if old:
            slots = [seen.index(i) for i in old]
            _, h_pose, h_lm = ekf.predict_measurements(slots)
            for j, s in enumerate(slots):
                r = 3 + 2 * s
                hv = h_pose[j] @ v[:3] + h_lm[j] @ v[r : r + 2]
                scale = max(1.0, float(np.abs(v).max()))
                worst["translation"] = max(worst["translation"], np.abs(hv[:, :2]).max())
                worst["rotation"] = max(worst["rotation"], np.abs(hv[:, 2]).max() / scale)
            ekf.update(_noisy_z(ekf.observation, truth, world[old], rng), np.diag([0.09, 9e-4]),
                       slots)
        new = [i for i in range(len(world)) if i not in seen][: 2 if scan % 3 == 0 else 1]
        z = _noisy_z(ekf.observation, truth, world[new], rng)
        _, g_pose, _ = ekf.initialise_landmarks(z)
        ekf.augment(z, np.diag([0.09, 9e-4]))
        v = np.vstack((v, g_pose @ v[:3]))
        seen += new
        if ekf.jacobians == "fej":
            n_fej = null_space(ekf.lin_pose, ekf.landmark_first_estimates)
            worst["fej_points"] = max(worst["fej_points"], float(np.abs(v - n_fej).max()))
    return worst


def _filter(motion: str, observation: str, jacobians: str) -> EkfSlam:
    return EkfSlam(np.array([0.5, -1.0, 0.3]), np.diag([0.1, 0.1, 0.01]), MOTIONS[motion][0],
                   OBSERVATIONS[observation], jacobians=jacobians)  # type: ignore[arg-type]


@pytest.mark.parametrize("observation", list(OBSERVATIONS))
@pytest.mark.parametrize("motion", list(MOTIONS))
def test_fej_keeps_translation_and_rotation_unobservable(motion: str, observation: str) -> None:
    """Under FEJ the initial null space, propagated through every F and G the filter used, is
    still annihilated by every H (to 1e-12) and equals the null space at the FEJ points; under
    the standard policy the translation passes too but the rotation does not: the filter
    gains spurious information about the global heading."""
    fej = _drive(_filter(motion, observation, "fej"), motion, np.random.default_rng(3))
    assert fej["translation"] < 1e-12
    assert fej["rotation"] < 1e-12
    assert fej["fej_points"] < 1e-12
    std = _drive(_filter(motion, observation, "standard"), motion, np.random.default_rng(3))
    assert std["translation"] < 1e-12
    assert std["rotation"] > 1e-4


def _num_jac(f, x0: np.ndarray, angle_rows: tuple[int, ...] = ()) -> np.ndarray:
    cols = []
    for k in range(x0.size):
        d = np.zeros_like(x0)
        d[k] = EPS
        diff = np.asarray(f(x0 + d), float) - np.asarray(f(x0 - d), float)
        for r in angle_rows:
            diff[..., r] = wrap_angle(diff[..., r])
        cols.append(diff / (2 * EPS))
    return np.stack(cols, axis=-1)


def _updated_filter(motion: str, observation: str) -> EkfSlam:
    """A FEJ filter after predicts, an augmentation and an update, so that the estimate, the
    propagated pose and the first estimates all differ."""
    ekf = _filter(motion, observation, "fej")
    rng = np.random.default_rng(5)
    _, u, q, dt = MOTIONS[motion]
    lms = np.array([[12.0, 3.0], [8.0, -6.0], [20.0, 9.0]])
    ekf.augment(_noisy_z(ekf.observation, ekf.pose, lms, rng), np.diag([0.09, 9e-4]))
    for _ in range(6):
        ekf.predict(u, q, dt)
    ekf.update(_noisy_z(ekf.observation, ekf.pose + [0.3, -0.2, 0.05], lms, rng),
               np.diag([0.09, 9e-4]), [0, 1, 2])
    assert not np.allclose(ekf.lin_pose, ekf.pose)
    assert not np.allclose(ekf.landmark_first_estimates, ekf.landmarks)
    return ekf


@pytest.mark.parametrize("observation", list(OBSERVATIONS))
@pytest.mark.parametrize("motion", list(MOTIONS))
def test_fej_jacobians_against_central_differences(motion: str, observation: str) -> None:
    ekf = _updated_filter(motion, observation)
    model = ekf.observation
    angle = (1,) if observation == "range-bearing" else ()
    # measurement: at the propagated pose and the first estimates; zhat at the estimates
    zhat, h_pose, h_lm = ekf.predict_measurements([0, 1, 2])
    first = ekf.landmark_first_estimates
    np.testing.assert_allclose(zhat, model.predict_batch(ekf.pose, ekf.landmarks)[0])
    for s in range(3):
        num_p = _num_jac(lambda p, s=s: model.predict(p, first[s])[0], ekf.lin_pose, angle)
        num_l = _num_jac(lambda lm: model.predict(ekf.lin_pose, lm)[0], first[s], angle)
        np.testing.assert_allclose(h_pose[s], num_p, atol=1e-7)
        np.testing.assert_allclose(h_lm[s], num_l, atol=1e-7)
    at_estimate = _num_jac(lambda p: model.predict(p, ekf.landmarks[0])[0], ekf.pose, angle)
    assert np.abs(h_pose[0] - at_estimate).max() > 1e-4  # not the standard Jacobian
    # augmentation: G_pose of the inverse at the propagated pose and the measurement that puts
    # the landmark at its estimate; G_z at the estimate
    z = model.predict(ekf.pose, np.array([15.0, -4.0]))[0]
    new_x, g_pose, g_z = ekf.initialise_landmarks(z.reshape(1, 2))
    z_star = model.predict(ekf.lin_pose, new_x)[0]
    num_g = _num_jac(lambda p: model.inverse(p, z_star)[0], ekf.lin_pose)
    np.testing.assert_allclose(g_pose, num_g, atol=1e-7)
    np.testing.assert_allclose(g_z[0], _num_jac(lambda zz: model.inverse(ekf.pose, zz)[0], z),
                               atol=1e-6)
    # propagation: the model's Jacobian at the estimate, the heading column's position rows
    # moved by J (p_k|k - p_k|k-1); exactly the model's when no update came in between
    mot, u, _, dt = MOTIONS[motion]
    new_pose, f_pose, f_control = ekf.propagate(u, dt)
    num_f = _num_jac(lambda p: mot.predict(p, u, dt)[0], ekf.pose, (2,))
    expected = num_f.copy()
    expected[:2, 2] += J @ (ekf.pose[:2] - ekf.lin_pose[:2])
    np.testing.assert_allclose(f_pose, expected, atol=1e-7)
    np.testing.assert_allclose(f_control, _num_jac(lambda c: mot.predict(ekf.pose, c, dt)[0],
                                                   u, (2,)), atol=1e-7)
    ekf.predict(u, np.eye(u.size) * 1e-4, dt)  # no update since: lin_pose is the estimate
    _, f_pose, _ = ekf.propagate(u, dt)
    np.testing.assert_allclose(f_pose, _num_jac(lambda p: mot.predict(p, u, dt)[0], ekf.pose,
                                                (2,)), atol=1e-7)


@pytest.mark.parametrize("model", list(MOTIONS.values()), ids=list(MOTIONS))
def test_fej_pose_jacobian_is_the_model_jacobian_between_consecutive_estimates(model) -> None:
    mot, u, _, dt = model
    for pose in (np.array([1.0, -2.0, 0.3]), np.array([-5.0, 4.0, 3.1])):
        new, f_pose, _ = mot.predict(pose, u, dt)
        np.testing.assert_allclose(mot.fej_pose_jacobian(pose[:2], new[:2]), f_pose,
                                   atol=1e-15)


@pytest.mark.parametrize("model", list(OBSERVATIONS.values()), ids=list(OBSERVATIONS))
def test_fej_inverse_pose_jacobian_is_the_inverse_jacobian(model) -> None:
    pose = np.array([2.0, 1.0, -0.7])
    z = model.predict(pose, np.array([9.0, 5.0]))[0]
    lm, g_pose, _ = model.inverse(pose, z)
    np.testing.assert_allclose(model.fej_inverse_pose_jacobian(pose, lm), g_pose, atol=1e-12)


def test_first_estimates_and_the_linearisation_pose() -> None:
    ekf = _filter("bicycle", "range-bearing", "fej")
    z = np.array([[10.0, 0.1], [14.0, -0.3]])
    ekf.augment(z, np.diag([0.01, 1e-4]))
    first = ekf.landmarks.copy()
    np.testing.assert_array_equal(ekf.landmark_first_estimates, first)
    ekf.predict(np.array([3.0, 0.1]), np.diag([0.09, 0.003]), 0.025)
    np.testing.assert_array_equal(ekf.lin_pose, ekf.pose)
    propagated = ekf.pose.copy()
    ekf.update(np.array([[9.9, 0.12]]), np.diag([0.01, 1e-4]), [1])
    # the update moves the estimates, not the linearisation points
    assert not np.array_equal(ekf.landmarks, first)
    np.testing.assert_array_equal(ekf.landmark_first_estimates, first)
    np.testing.assert_array_equal(ekf.lin_pose, propagated)
    c = ekf.copy()
    np.testing.assert_array_equal(c.landmark_first_estimates, first)
    np.testing.assert_array_equal(c.lin_pose, propagated)
    assert c.jacobians == "fej"
    # a state set by hand without reset_linearisation: a clear error, not silent Jacobians
    saved_x, saved_p = ekf.x.copy(), ekf.P.copy()
    ekf.x, ekf.P = ekf.x[:5].copy(), ekf.P[:5, :5].copy()
    with pytest.raises(ModelError, match="call reset_linearisation"):
        ekf.predict_measurements([0])
    ekf.x, ekf.P = saved_x, saved_p
    # the first estimates are a registered landmark record: a removal drops the slots' rows
    # and the survivors keep theirs in slot order, and so does a merge
    assert "_lm_first" in ekf.landmark_records
    ekf.augment(np.array([[12.0, 0.5]]), np.diag([0.01, 1e-4]))
    third = ekf.landmarks[2].copy()
    ekf.remove_landmarks([0])
    np.testing.assert_array_equal(ekf.landmark_first_estimates, np.vstack((first[1], third)))
    ekf.merge_landmarks(1, 0)
    np.testing.assert_array_equal(ekf.landmark_first_estimates, third[None, :])
    assert not np.array_equal(ekf.landmarks[0], third)  # the merge moved the estimate
    ekf.x = np.concatenate((ekf.x, [1.0, 2.0]))
    ekf.P = np.pad(ekf.P, ((0, 2), (0, 2))) + np.diag([0.0] * 5 + [1.0, 1.0])
    with pytest.raises(ModelError, match="call reset_linearisation"):
        ekf.predict_measurements([0])
    ekf.reset_linearisation()
    np.testing.assert_array_equal(ekf.landmark_first_estimates, ekf.landmarks)
    np.testing.assert_array_equal(ekf.lin_pose, ekf.pose)
    # under standard the first estimates are the estimates (no record is kept)
    std = _filter("bicycle", "range-bearing", "standard")
    std.augment(z, np.diag([0.01, 1e-4]))
    std.update(np.array([[9.9, 0.12]]), np.diag([0.01, 1e-4]), [0])
    np.testing.assert_array_equal(std.landmark_first_estimates, std.landmarks)


def test_policy_is_checked() -> None:
    with pytest.raises(ModelError, match="jacobians must be one of standard, fej"):
        _filter("bicycle", "range-bearing", "ideal")
    # the ideal EKF's models have no FEJ Jacobians: FEJ refuses them by name
    with pytest.raises(ModelError, match="TruthLinearisedMotion.fej_pose_jacobian"):
        EkfSlam(np.zeros(3), np.eye(3) * 0.01, TruthLinearisedMotion(BicycleModel(4.0)),
                RangeBearingModel(), jacobians="fej")


def test_ideal_ekf_has_no_jacobian_policy(short_sim) -> None:
    with pytest.raises(SlamError, match="the ideal EKF linearises at the truth"):
        run_method(short_sim, "known", ideal_ekf=True, jacobians="fej")
    assert run_method(short_sim, "known", ideal_ekf=True).jacobians == "standard"


@pytest.fixture(scope="module")
def short_sim():
    from slam.evaluation.experiment import BAILEY_WAYPOINTS
    from slam.sim import LOW_NOISE, generate_map, simulate_run
    from slam.sim.simulate import drive_route

    route = drive_route(BAILEY_WAYPOINTS[:2])
    lm = generate_map(route.poses[::40, :2], 9000.0, np.random.default_rng(1), corridor_m=35.0)
    return simulate_run(lm, route, LOW_NOISE, np.random.default_rng(2))


def test_update_statistics(short_sim) -> None:
    """The NIS the update reports is the joint innovation's, with its log det."""
    ekf = _filter("bicycle", "range-bearing", "fej")
    ekf.augment(np.array([[10.0, 0.1], [14.0, -0.3]]), np.diag([0.01, 1e-4]))
    z = np.array([[10.2, 0.11], [13.7, -0.32]])
    inn = ekf.joint_innovation(z, np.diag([0.01, 1e-4]), [0, 1])
    nis = float(inn.nu @ np.linalg.solve(inn.S, inn.nu))
    ekf.update(z, np.diag([0.01, 1e-4]), [0, 1])
    st = ekf.last_update
    assert st is not None and st.dof == 4
    assert st.nis == pytest.approx(nis, rel=1e-10)
    assert st.logdet == pytest.approx(math.log(np.linalg.det(inn.S)), rel=1e-10)
    for i in range(2):
        nu = inn.nu[2 * i : 2 * i + 2]
        s_ii = inn.S[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]
        assert st.pair_nis()[i] == pytest.approx(float(nu @ np.linalg.solve(s_ii, nu)), rel=1e-10)


@pytest.mark.parametrize("model", list(OBSERVATIONS.values()), ids=list(OBSERVATIONS))
def test_predict_batch_fej_is_predict_batch_at_each_point(model) -> None:
    rng = np.random.default_rng(8)
    pose, lin = np.array([1.0, 2.0, 0.4]), np.array([1.3, 1.8, 0.35])
    lms = rng.uniform(-20, 20, (6, 2))
    first = lms + rng.normal(scale=0.5, size=lms.shape)
    z, hp, hl = model.predict_batch_fej(pose, lms, lin, first)
    np.testing.assert_array_equal(z, model.predict_batch(pose, lms)[0])
    np.testing.assert_array_equal(hp, model.predict_batch(lin, first)[1])
    np.testing.assert_array_equal(hl, model.predict_batch(lin, first)[2])
    with pytest.raises(ModelError):
        model.predict_batch_fej(pose, lms, lin, first[:3])
