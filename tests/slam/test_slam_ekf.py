"""The EKF-SLAM filter: a hand-computed update, both update forms against the dense textbook
formula, augmentation, O(N) prediction, the covariance check."""

from __future__ import annotations

import numpy as np
import pytest

from slam.ekf import EkfSlam
from slam.errors import CovarianceError, ModelError
from slam.models import BicycleModel, CartesianPointModel, RangeBearingModel


def _hand_filter(form: str = "cholesky") -> EkfSlam:
    """Pose (0, 0, 0) with P = diag(0.1, 0.1, 0.01); one landmark at (10, 0), P = diag(0.2, 0.2),
    uncorrelated with the pose."""
    ekf = EkfSlam(
        np.zeros(3),
        np.diag([0.1, 0.1, 0.01]),
        BicycleModel(4.0),
        RangeBearingModel(),
        update_form=form,  # type: ignore[arg-type]
    )
    ekf.x = np.array([0.0, 0.0, 0.0, 10.0, 0.0])
    ekf.P = np.diag([0.1, 0.1, 0.01, 0.2, 0.2])
    ekf.reset_linearisation()  # x was set by hand: linearise at it (FEJ = standard here)
    return ekf


@pytest.mark.parametrize("form", ["cholesky", "joseph"])
def test_update_hand_computed(form: str) -> None:
    # z = (10.5 m, 0.02 rad), R = diag(0.01, 1e-4); zhat = (10, 0), nu = (0.5, 0.02).
    # H_pose = [[-1, 0, 0], [0, -0.1, -1]], H_lm = [[1, 0], [0, 0.1]].
    # S = diag(0.1 + 0.2 + 0.01, 0.1 * 0.01 + 0.01 + 0.01 * 0.2 + 1e-4) = diag(0.31, 0.0131).
    # P H' columns: (-0.1, 0, 0, 0.2, 0) and (0, -0.01, -0.01, 0, 0.02).
    # dx = col0 * 0.5 / 0.31 + col1 * 0.02 / 0.0131.
    ekf = _hand_filter(form)
    ekf.update(np.array([[10.5, 0.02]]), np.diag([0.01, 1e-4]), [0])
    a, b = 0.5 / 0.31, 0.02 / 0.0131
    np.testing.assert_allclose(ekf.x, [-0.1 * a, -0.01 * b, -0.01 * b, 10 + 0.2 * a, 0.02 * b])
    expected = np.diag(
        [
            0.1 - 0.01 / 0.31,
            0.1 - 1e-4 / 0.0131,
            0.01 - 1e-4 / 0.0131,
            0.2 - 0.04 / 0.31,
            0.2 - 4e-4 / 0.0131,
        ]
    )
    expected[0, 3] = expected[3, 0] = 0.02 / 0.31
    expected[1, 2] = expected[2, 1] = -1e-4 / 0.0131
    expected[1, 4] = expected[4, 1] = 2e-4 / 0.0131
    expected[2, 4] = expected[4, 2] = 2e-4 / 0.0131
    np.testing.assert_allclose(ekf.P, expected, atol=1e-15)
    # the numbers, written out
    assert ekf.x[0] == pytest.approx(-0.16129032258)
    assert ekf.P[0, 0] == pytest.approx(0.06774193548)
    assert ekf.P[2, 2] == pytest.approx(0.00236641221)


def _random_filter(rng: np.random.Generator, n_lm: int, form: str, model=None) -> EkfSlam:
    model = RangeBearingModel() if model is None else model
    n = 3 + 2 * n_lm
    a = rng.normal(size=(n, n)) * 0.1
    ekf = EkfSlam(np.zeros(3), np.eye(3) * 0.01, BicycleModel(4.0), model, update_form=form)  # type: ignore[arg-type]
    ekf.x = np.concatenate(([1.0, 2.0, 0.3], rng.uniform(-20, 20, 2 * n_lm)))
    ekf.P = a @ a.T + 0.05 * np.eye(n)
    ekf.reset_linearisation()
    return ekf


@pytest.mark.parametrize("form", ["cholesky", "joseph"])
@pytest.mark.parametrize("model", [RangeBearingModel(), CartesianPointModel()], ids=["rb", "xy"])
def test_update_equals_dense_textbook(form: str, model) -> None:
    rng = np.random.default_rng(7)
    ekf = _random_filter(rng, 12, form, model)
    slots = [3, 0, 7, 11]
    x0, p0 = ekf.x.copy(), ekf.P.copy()
    zhat, hp, hl = model.predict_batch(x0[:3], x0[3:].reshape(-1, 2)[slots])
    z = zhat + rng.normal(scale=0.05, size=zhat.shape)
    r = np.diag([0.04, 0.001])
    # dense textbook EKF
    n = x0.size
    h = np.zeros((8, n))
    for i, s in enumerate(slots):
        h[2 * i : 2 * i + 2, :3] = hp[i]
        h[2 * i : 2 * i + 2, 3 + 2 * s : 5 + 2 * s] = hl[i]
    rr = np.kron(np.eye(4), r)
    s_mat = h @ p0 @ h.T + rr
    k = p0 @ h.T @ np.linalg.inv(s_mat)
    nu = model.residual(z, zhat).reshape(-1)
    x_ref = x0 + k @ nu
    ikh = np.eye(n) - k @ h
    p_ref = ikh @ p0 @ ikh.T + k @ rr @ k.T
    ekf.update(z, r, slots)
    np.testing.assert_allclose(ekf.x, x_ref, atol=1e-10)
    np.testing.assert_allclose(ekf.P, p_ref, atol=1e-10)
    np.testing.assert_array_equal(ekf.P, ekf.P.T)  # exactly symmetric, both forms
    ekf.check_covariance()


def test_augment_cross_covariances() -> None:
    rng = np.random.default_rng(3)
    ekf = _random_filter(rng, 3, "cholesky")
    model = ekf.observation
    p0, x0 = ekf.P.copy(), ekf.x.copy()
    z = np.array([[5.0, 0.3], [12.0, -1.0]])
    r = np.diag([0.01, 3e-4])
    slots = ekf.augment(z, r)
    assert slots == [3, 4]
    assert ekf.n_landmarks == 5
    # reference: the linearised transform of [x; z] by [I 0; G_pose G_z]
    n = x0.size
    jac = np.zeros((n + 4, n + 4))
    jac[:n, :n] = np.eye(n)
    for i in range(2):
        lm, gp, gz = model.inverse(x0[:3], z[i])
        np.testing.assert_allclose(ekf.landmark(3 + i), lm)
        jac[n + 2 * i : n + 2 * i + 2, :3] = gp
        jac[n + 2 * i : n + 2 * i + 2, n + 2 * i : n + 2 * i + 2] = gz
    big = np.zeros((n + 4, n + 4))
    big[:n, :n] = p0
    big[n:, n:] = np.kron(np.eye(2), r)
    np.testing.assert_allclose(ekf.P, jac @ big @ jac.T, atol=1e-12)
    np.testing.assert_array_equal(ekf.P, ekf.P.T)
    ekf.check_covariance()


def test_predict_touches_only_pose_rows() -> None:
    rng = np.random.default_rng(5)
    ekf = _random_filter(rng, 6, "cholesky")
    p0 = ekf.P.copy()
    q = np.diag([0.09, 0.0027])
    ekf.predict(np.array([3.0, 0.1]), q, 0.025)
    _, fp, fu = BicycleModel(4.0).predict(np.array([1.0, 2.0, 0.3]), np.array([3.0, 0.1]), 0.025)
    n = p0.shape[0]
    f = np.eye(n)
    f[:3, :3] = fp
    g = np.zeros((n, 2))
    g[:3] = fu
    np.testing.assert_allclose(ekf.P, f @ p0 @ f.T + g @ q @ g.T, atol=1e-14)
    np.testing.assert_array_equal(ekf.P[3:, 3:], p0[3:, 3:])
    np.testing.assert_array_equal(ekf.P, ekf.P.T)


def test_covariance_check_raises() -> None:
    ekf = _hand_filter()
    ekf.check_covariance()
    ekf.P[0, 3] += 1e-3
    with pytest.raises(CovarianceError, match="not symmetric"):
        ekf.check_covariance()
    ekf = _hand_filter()
    ekf.P[3, 3] = -0.2
    with pytest.raises(CovarianceError, match="not positive semi-definite"):
        ekf.check_covariance()
    ekf.P[3, 3] = np.nan
    with pytest.raises(CovarianceError, match="non-finite"):
        ekf.check_covariance()
    with pytest.raises(CovarianceError):
        EkfSlam(np.zeros(3), np.diag([1.0, -1.0, 1.0]), BicycleModel(4.0), RangeBearingModel())


def test_update_rejects_broken_input() -> None:
    ekf = _hand_filter()
    with pytest.raises(ModelError):
        ekf.update(np.zeros((2, 2)), np.eye(2), [0])
    with pytest.raises(ModelError):
        ekf.update(np.ones((1, 2)), np.eye(2), [1])
    ekf.augment(np.array([[5.0, 0.5]]), np.diag([0.01, 1e-4]))
    with pytest.raises(ModelError, match="twice"):
        ekf.update(np.ones((2, 2)), np.eye(2), [0, 0])
    ekf.P[3, 3] = -50.0  # S of landmark 0 becomes indefinite
    with pytest.raises(CovarianceError, match="innovation covariance"):
        ekf.update(np.array([[10.0, 0.0]]), np.diag([0.01, 1e-4]), [0])


def test_copy_is_independent() -> None:
    ekf = _hand_filter()
    other = ekf.copy()
    other.update(np.array([[10.5, 0.02]]), np.diag([0.01, 1e-4]), [0])
    np.testing.assert_array_equal(ekf.x, [0, 0, 0, 10, 0])
    assert other.x[0] != 0.0
