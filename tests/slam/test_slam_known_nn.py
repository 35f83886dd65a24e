"""``known`` and ``nn`` on constructed scans: clean, with new landmarks, with clutter."""

from __future__ import annotations

import numpy as np
import pytest

from slam.association import Scan, apply_association, make_associator
from slam.ekf import EkfSlam
from slam.errors import SlamError
from slam.models import BicycleModel, RangeBearingModel, SensorFov

R = np.diag([0.1**2, np.deg2rad(1.0) ** 2])
LANDMARKS = np.array([[10.0, 0.0], [8.0, 6.0], [15.0, -5.0], [20.0, 10.0], [12.0, 12.0]])


def _mapped_filter(n_mapped: int = 4) -> EkfSlam:
    """A filter at the origin with the first ``n_mapped`` landmarks mapped, small covariances."""
    ekf = EkfSlam(np.zeros(3), np.diag([1e-4, 1e-4, 1e-5]), BicycleModel(4.0), RangeBearingModel())
    for lm in LANDMARKS[:n_mapped]:
        z, _, _ = ekf.observation.predict(ekf.pose, lm)
        ekf.augment(z[None], np.diag([1e-4, 1e-6]))
    return ekf


def _scan(points: np.ndarray, ids: tuple[int, ...], rng: np.random.Generator) -> Scan:
    model = RangeBearingModel()
    z = np.array([model.predict(np.zeros(3), p)[0] for p in points])
    z = z + rng.multivariate_normal(np.zeros(2), R, size=len(points))
    return Scan(z=z, noise_cov=R, true_ids=ids)


def test_nn_clean_scan() -> None:
    rng = np.random.default_rng(0)
    ekf = _mapped_filter()
    order = [2, 0, 3, 1]
    res = make_associator("nn", fov=SensorFov()).associate(
        ekf, _scan(LANDMARKS[order], (2, 0, 3, 1), rng)
    )
    res.check(4)
    assert res.pairs == [(0, 2), (1, 0), (2, 3), (3, 1)]
    assert res.new == [] and res.discarded == []
    assert res.diagnostics.n_predicted == 4
    assert res.diagnostics.n_candidates == 4
    assert 0.0 < res.diagnostics.joint_nis < 20.0


def test_nn_new_landmarks() -> None:
    rng = np.random.default_rng(1)
    ekf = _mapped_filter(3)
    pts = np.vstack((LANDMARKS[[1, 3, 0, 4]], [[25.0, -8.0]]))
    res = make_associator("nn").associate(ekf, _scan(pts, (1, 3, 0, 4, 9), rng))
    assert res.pairs == [(0, 1), (2, 0)]
    assert res.new == [1, 3, 4] and res.discarded == []
    slots = apply_association(ekf, Scan(z=_scan(pts, (1, 3, 0, 4, 9), rng).z, noise_cov=R), res)
    assert slots == [3, 4, 5]
    assert ekf.n_landmarks == 6


def test_nn_clutter_discarded_and_one_to_one() -> None:
    rng = np.random.default_rng(2)
    ekf = _mapped_filter(4)
    # clutter 0.15 m behind landmark 0 in range (1.5 sigma, no noise added): inside the
    # gate, but landmark 0 is taken by its true, closer observation, so it is discarded.
    model = RangeBearingModel()
    clutter = model.predict(np.zeros(3), LANDMARKS[0])[0] + np.array([0.15, 0.0])
    far = model.predict(np.zeros(3), np.array([5.0, -20.0]))[0]
    true_z = _scan(LANDMARKS[[0, 1]], (0, 1), rng).z
    scan = Scan(z=np.vstack((true_z, clutter, far)), noise_cov=R)
    res = make_associator("nn").associate(ekf, scan)
    res.check(4)
    assert res.pairs == [(0, 0), (1, 1)]
    assert res.discarded == [2]
    assert res.new == [3]


def test_nn_does_not_read_true_ids() -> None:
    rng = np.random.default_rng(3)
    ekf = _mapped_filter()
    scan = _scan(LANDMARKS[:4], (0, 1, 2, 3), rng)
    a = make_associator("nn").associate(ekf, scan)
    b = make_associator("nn").associate(ekf, Scan(z=scan.z, noise_cov=R, true_ids=(9, 9, 9, 9)))
    assert a.pairs == b.pairs and a.new == b.new


def test_nn_does_not_modify_filter() -> None:
    rng = np.random.default_rng(4)
    ekf = _mapped_filter()
    x, p = ekf.x.copy(), ekf.P.copy()
    make_associator("nn").associate(ekf, _scan(LANDMARKS[:4], (0, 1, 2, 3), rng))
    np.testing.assert_array_equal(ekf.x, x)
    np.testing.assert_array_equal(ekf.P, p)


def test_known_maps_ids_to_slots() -> None:
    rng = np.random.default_rng(5)
    ekf = EkfSlam(np.zeros(3), np.diag([1e-4, 1e-4, 1e-5]), BicycleModel(4.0), RangeBearingModel())
    known = make_associator("known")
    s1 = _scan(LANDMARKS[[3, 1]], (30, 10), rng)
    r1 = known.associate(ekf, s1)
    assert r1.pairs == [] and r1.new == [0, 1]
    assert apply_association(ekf, s1, r1) == [0, 1]
    s2 = _scan(LANDMARKS[[1, 0, 3, 1]], (10, 0, 30, 10), rng)
    r2 = known.associate(ekf, s2)
    assert r2.pairs == [(0, 1), (2, 0)]
    assert r2.new == [1]
    assert r2.discarded == [3]  # the same id twice in one scan
    apply_association(ekf, s2, r2)
    r3 = known.associate(ekf, _scan(LANDMARKS[[0]], (0,), rng))
    assert r3.pairs == [(0, 2)]


def test_known_errors() -> None:
    rng = np.random.default_rng(6)
    ekf = _mapped_filter(0)
    known = make_associator("known")
    with pytest.raises(SlamError, match="true_ids"):
        known.associate(ekf, Scan(z=np.ones((1, 2)), noise_cov=R))
    known.associate(ekf, _scan(LANDMARKS[:2], (0, 1), rng))  # promised two slots, not applied
    with pytest.raises(SlamError, match="promised"):
        known.associate(ekf, _scan(LANDMARKS[:2], (0, 1), rng))


def test_known_discards_unlabelled_observations() -> None:
    """An observation without a true id (-1, the stream's unlabelled) is discarded by known:
    before, every unlabelled observation of a run was paired with one shared landmark."""
    rng = np.random.default_rng(5)
    ekf = _mapped_filter(0)
    known = make_associator("known")
    scan = _scan(LANDMARKS[[0, 2, 3]], (0, -1, -1), rng)
    first = known.associate(ekf, scan)
    assert first.new == [0] and first.discarded == [1, 2] and first.pairs == []
    apply_association(ekf, scan, first)
    assert ekf.n_landmarks == 1
    again = known.associate(ekf, _scan(LANDMARKS[[4, 0]], (-1, 0), rng))
    assert again.pairs == [(1, 0)] and again.discarded == [0] and again.new == []
