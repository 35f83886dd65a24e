"""Every Jacobian of the motion and observation models against central differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam.errors import ModelError
from slam.geometry import wrap_angle
from slam.models import (
    BicycleModel,
    CartesianPointModel,
    OdometryIncrementModel,
    RangeBearingModel,
    SensorFov,
    UnicycleModel,
)

EPS = 1e-6


def _num_jac(f, x0: np.ndarray, angle_rows: tuple[int, ...] = ()) -> np.ndarray:
    cols = []
    for k in range(x0.size):
        d = np.zeros_like(x0)
        d[k] = EPS
        diff = np.asarray(f(x0 + d), float) - np.asarray(f(x0 - d), float)
        for r in angle_rows:
            diff[r] = wrap_angle(float(diff[r]))
        cols.append(diff / (2 * EPS))
    return np.column_stack(cols)


POSES = [np.array([1.0, -2.0, 0.3]), np.array([-5.0, 4.0, 3.1]), np.array([0.0, 0.0, -1.7])]
MOTIONS = [
    (BicycleModel(4.0), [np.array([3.0, 0.2]), np.array([2.0, -0.5]), np.array([0.0, 0.1])]),
    (UnicycleModel(), [np.array([1.0, 0.5]), np.array([0.7, 1e-6]), np.array([1.5, -2.0])]),
    (
        OdometryIncrementModel(),
        [np.array([0.1, 0.02, 0.05]), np.array([-0.3, 0.4, -0.2]), np.zeros(3)],
    ),
]


@pytest.mark.parametrize("model,controls", MOTIONS, ids=["bicycle", "unicycle", "odometry"])
@pytest.mark.parametrize("pose", POSES)
def test_motion_jacobians(model, controls, pose) -> None:
    dt = 0.025 if not isinstance(model, UnicycleModel) else 0.1
    for u in controls:
        _, f_pose, f_control = model.predict(pose, u, dt)
        num_pose = _num_jac(lambda p, u=u: model.predict(p, u, dt)[0], pose, angle_rows=(2,))
        num_ctrl = _num_jac(lambda c: model.predict(pose, c, dt)[0], u, angle_rows=(2,))
        np.testing.assert_allclose(f_pose, num_pose, atol=1e-7)
        np.testing.assert_allclose(f_control, num_ctrl, atol=1e-7)


def test_bicycle_step_values() -> None:
    new, _, _ = BicycleModel(4.0).predict(np.array([0.0, 0.0, 0.0]), np.array([3.0, 0.1]), 0.025)
    np.testing.assert_allclose(
        new, [0.075 * math.cos(0.1), 0.075 * math.sin(0.1), 0.075 * math.sin(0.1) / 4.0]
    )


def test_unicycle_arc_and_straight_limit() -> None:
    m = UnicycleModel()
    # quarter circle of radius 2: v = 1, omega = 0.5, dt = pi
    new, _, _ = m.predict(np.zeros(3), np.array([1.0, 0.5]), math.pi)
    np.testing.assert_allclose(new, [2.0, 2.0, math.pi / 2], atol=1e-12)
    straight, _, _ = m.predict(np.array([1.0, 1.0, 0.5]), np.array([2.0, 0.0]), 1.5)
    np.testing.assert_allclose(straight, [1 + 3 * math.cos(0.5), 1 + 3 * math.sin(0.5), 0.5])
    # the series used below |omega dt| = 1e-4 matches the closed-form arc
    w = 0.99e-4
    a, _, _ = m.predict(np.zeros(3), np.array([2.0, w]), 1.0)
    np.testing.assert_allclose(a, [2 * math.sin(w) / w, 2 * (1 - math.cos(w)) / w, w], atol=1e-11)


def test_odometry_increment_in_robot_frame() -> None:
    new, _, _ = OdometryIncrementModel().predict(
        np.array([1.0, 2.0, math.pi / 2]), np.array([1.0, 0.5, 0.1]), 0.0
    )
    np.testing.assert_allclose(new, [0.5, 3.0, math.pi / 2 + 0.1])


def test_heading_wrapped() -> None:
    new, _, _ = OdometryIncrementModel().predict(np.array([0, 0, 3.0]), np.array([0, 0, 0.5]), 0)
    assert new[2] == pytest.approx(3.5 - 2 * math.pi)


@pytest.mark.parametrize("model", [RangeBearingModel(), CartesianPointModel()], ids=["rb", "xy"])
@pytest.mark.parametrize("pose", POSES)
def test_observation_jacobians(model, pose) -> None:
    angle = (1,) if isinstance(model, RangeBearingModel) else ()
    for lm in (np.array([10.0, 3.0]), np.array([-4.0, -7.5]), np.array([1.5, -1.0])):
        z, h_pose, h_lm = model.predict(pose, lm)
        np.testing.assert_allclose(
            h_pose, _num_jac(lambda p, lm=lm: model.predict(p, lm)[0], pose, angle), atol=1e-7
        )
        np.testing.assert_allclose(
            h_lm, _num_jac(lambda q: model.predict(pose, q)[0], lm, angle), atol=1e-7
        )
        back, g_pose, g_z = model.inverse(pose, z)
        np.testing.assert_allclose(back, lm, atol=1e-10)
        np.testing.assert_allclose(
            g_pose, _num_jac(lambda p, z=z: model.inverse(p, z)[0], pose), atol=1e-7
        )
        np.testing.assert_allclose(g_z, _num_jac(lambda w: model.inverse(pose, w)[0], z), atol=1e-7)


def test_range_bearing_values_and_residual() -> None:
    m = RangeBearingModel()
    z, _, _ = m.predict(np.array([1.0, 1.0, math.pi / 2]), np.array([4.0, 5.0]))
    np.testing.assert_allclose(z, [5.0, math.atan2(4.0, 3.0) - math.pi / 2])
    r = m.residual(np.array([1.0, 3.1]), np.array([0.5, -3.1]))
    np.testing.assert_allclose(r, [0.5, 6.2 - 2 * math.pi])
    np.testing.assert_allclose(
        m.to_robot_xy(np.array([[2.0, math.pi / 2]])), [[0.0, 2.0]], atol=1e-15
    )
    with pytest.raises(ModelError):
        m.predict(np.zeros(3), np.zeros(2))


def test_batch_equals_single() -> None:
    pose = np.array([0.5, -1.0, 0.7])
    lms = np.array([[3.0, 4.0], [-2.0, 1.0], [10.0, -10.0]])
    for model in (RangeBearingModel(), CartesianPointModel()):
        zb, hpb, hlb = model.predict_batch(pose, lms)
        for i, lm in enumerate(lms):
            z, hp, hl = model.predict(pose, lm)
            np.testing.assert_array_equal(zb[i], z)
            np.testing.assert_array_equal(hpb[i], hp)
            np.testing.assert_array_equal(hlb[i], hl)


def test_fov() -> None:
    fov = SensorFov(30.0, True)
    pts = np.array([[29.0, 0.0], [31.0, 0.0], [-1.0, 5.0], [0.5, -20.0]])
    assert fov.contains(pts).tolist() == [True, False, False, True]
    assert fov.contains(pts, 2.0).tolist() == [True, True, True, True]
    assert SensorFov(30.0, False).contains(pts).tolist() == [True, False, True, True]
    with pytest.raises(ModelError):
        SensorFov(0.0)


@pytest.mark.parametrize(
    "call",
    [
        lambda: BicycleModel(0.0),
        lambda: BicycleModel(4.0).predict(np.zeros(2), np.zeros(2), 0.1),
        lambda: BicycleModel(4.0).predict(np.zeros(3), np.zeros(3), 0.1),
        lambda: UnicycleModel().predict(np.zeros(3), np.array([np.nan, 0.0]), 0.1),
        lambda: UnicycleModel().predict(np.zeros(3), np.zeros(2), -0.1),
    ],
)
def test_model_errors(call) -> None:
    with pytest.raises(ModelError):
        call()
