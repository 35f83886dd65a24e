"""The shared prediction of the associators against dense reference formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam.association import Scan, UnknownAssociatorError, make_associator
from slam.association.prediction import (
    CHI2_2_AUGMENT,
    CHI2_2_GATE,
    chi2_gate,
    classify_unpaired,
    gated_pairs,
    individual_compatibility,
    joint_innovation,
    joint_nis,
    predict_landmarks,
)
from slam.ekf import EkfSlam
from slam.errors import SlamError
from slam.models import BicycleModel, CartesianPointModel, RangeBearingModel, SensorFov


def _filter(model=None, n_lm: int = 15, seed: int = 1) -> EkfSlam:
    rng = np.random.default_rng(seed)
    model = RangeBearingModel() if model is None else model
    n = 3 + 2 * n_lm
    a = rng.normal(size=(n, n)) * 0.05
    ekf = EkfSlam(np.zeros(3), np.eye(3) * 0.01, BicycleModel(4.0), model)
    ekf.x = np.concatenate(([1.0, -1.0, 0.4], rng.uniform(-40, 40, 2 * n_lm)))
    ekf.P = a @ a.T + 0.02 * np.eye(n)
    ekf.reset_linearisation()
    return ekf


def test_gate_constants() -> None:
    assert abs(CHI2_2_GATE - 9.2103404) < 1e-6
    assert abs(CHI2_2_AUGMENT - 13.8155106) < 1e-6
    assert chi2_gate(6) == pytest.approx(16.8118938, abs=1e-6)


@pytest.mark.parametrize("model", [RangeBearingModel(), CartesianPointModel()], ids=["rb", "xy"])
def test_prediction_S_equals_dense(model) -> None:
    ekf = _filter(model)
    pred = predict_landmarks(ekf, None)
    assert pred.slots.tolist() == list(range(15))
    n = ekf.x.size
    for t, j in enumerate(pred.slots):
        z, hp, hl = model.predict(ekf.pose, ekf.landmark(int(j)))
        h = np.zeros((2, n))
        h[:, :3] = hp
        h[:, 3 + 2 * j : 5 + 2 * j] = hl
        np.testing.assert_allclose(pred.S[t], h @ ekf.P @ h.T, atol=1e-12)
        np.testing.assert_allclose(pred.zhat[t], z)
        c, s = math.cos(ekf.pose[2]), math.sin(ekf.pose[2])
        d = ekf.landmark(int(j)) - ekf.pose[:2]
        np.testing.assert_allclose(
            pred.points_robot[t], [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
        )


def test_prediction_fov_widening() -> None:
    ekf = _filter()
    fov = SensorFov(30.0, True)
    narrow = predict_landmarks(ekf, fov, widen_sigma=0.0)
    wide = predict_landmarks(ekf, fov, widen_sigma=3.0)
    inside = fov.contains(predict_landmarks(ekf, None).points_robot)
    assert narrow.slots.tolist() == np.flatnonzero(inside).tolist()
    assert set(narrow.slots) <= set(wide.slots)
    assert wide.size > narrow.size


def test_individual_compatibility_and_joint() -> None:
    ekf = _filter()
    pred = predict_landmarks(ekf, None)
    r = np.diag([0.01, 3e-4])
    picks = [2, 5, 9]
    z = pred.zhat[picks] + np.array([[0.05, 0.01], [-0.1, 0.002], [0.0, 2 * math.pi - 0.003]])
    scan = Scan(z=z, noise_cov=r)
    dist = individual_compatibility(ekf, scan, pred)
    assert dist.shape == (3, 15)
    for i in range(3):
        for j in range(15):
            nu = ekf.observation.residual(z[i], pred.zhat[j])
            ref = nu @ np.linalg.solve(pred.S[j] + r, nu)
            assert dist[i, j] == pytest.approx(ref, rel=1e-9)
    # a 2 pi bearing offset is wrapped, so the third observation fits its landmark
    assert dist[2, 9] < 1.0
    pairs = [(0, 2), (1, 5), (2, 9)]
    nu, s = joint_innovation(ekf, scan, pairs)
    assert nu.shape == (6,) and s.shape == (6, 6)
    for t in range(3):
        np.testing.assert_allclose(s[2 * t : 2 * t + 2, 2 * t : 2 * t + 2], pred.S[picks[t]] + r)
    assert joint_nis(ekf, scan, pairs) == pytest.approx(nu @ np.linalg.solve(s, nu))
    # the joint NIS of one pair is its individual distance
    assert joint_nis(ekf, scan, [(1, 5)]) == pytest.approx(dist[1, 5])
    assert joint_nis(ekf, scan, []) == 0.0


def test_joint_innovation_relinearised() -> None:
    ekf = _filter(CartesianPointModel())
    pred = predict_landmarks(ekf, None)
    scan = Scan(z=pred.zhat[[0, 1]] + 0.05, noise_cov=np.eye(2) * 0.01)
    pairs = [(0, 0), (1, 1)]
    nu0, s0 = joint_innovation(ekf, scan, pairs)
    nu1, s1 = joint_innovation(ekf, scan, pairs, linearisation_pose=ekf.pose.copy())
    np.testing.assert_allclose(nu0, nu1)
    np.testing.assert_allclose(s0, s1)
    # x* = x_hat + d: nu* = z - h(x*) - H*(x_hat - x*) agrees with nu to second order in d
    d = np.array([0.01, -0.02, 0.003])
    nu2, _ = joint_innovation(ekf, scan, pairs, linearisation_pose=ekf.pose + d)
    assert np.max(np.abs(nu2 - nu0)) < 1e-3
    assert np.max(np.abs(nu2 - nu0)) > 0.0


def test_classify_unpaired_and_gated_pairs() -> None:
    dist = np.array([[1.0, 20.0], [10.0, 12.0], [14.0, 30.0], [0.5, 2.0]])
    new, discarded = classify_unpaired(dist, {0, 3})
    assert new == [2] and discarded == [1]
    assert classify_unpaired(np.zeros((2, 0)), set()) == ([0, 1], [])
    assert gated_pairs(dist) == [(3, 0), (0, 0), (3, 1)]


def test_registry() -> None:
    assert make_associator("nn").name == "nn"
    assert make_associator("known", seed=3).name == "known"
    with pytest.raises(UnknownAssociatorError, match="unknown association method 'xyz'"):
        make_associator("xyz")
    assert issubclass(UnknownAssociatorError, SlamError)


def test_registry_missing_module(monkeypatch: pytest.MonkeyPatch) -> None:
    import slam.association as assoc

    monkeypatch.setitem(assoc.ASSOCIATORS, "ghost", ("slam.association.ghost", "Ghost"))
    with pytest.raises(UnknownAssociatorError) as info:
        make_associator("ghost")
    assert str(info.value) == (
        "association method 'ghost' is not available: module slam.association.ghost does not exist"
    )
    assert "ghost" not in assoc.available_associators()
