"""Landmark management: removing and merging landmarks in the filter (against the dense
formulas), tentative landmarks, the quality counter, duplicates merged, and the effect on the
simulated experiment."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam import EkfSlam, LandmarkManagement, SlamRunner
from slam.association import make_associator
from slam.association.base import AssociationResult, Scan, ScanDiagnostics
from slam.errors import ModelError
from slam.evaluation import run_method
from slam.evaluation.experiment import BAILEY_WAYPOINTS
from slam.models import BicycleModel, CartesianPointModel, OdometryIncrementModel
from slam.runner import ManagementSettingsError
from slam.sensor import SectorFov
from slam.sim import LOW_NOISE, generate_map, simulate_run
from slam.sim.simulate import drive_route

R = np.diag([0.01, 0.01])
Q3 = np.diag([1e-4, 1e-4, 1e-5])


def _filter(n: int = 4, seed: int = 0) -> EkfSlam:
    rng = np.random.default_rng(seed)
    ekf = EkfSlam(np.array([0.5, -0.2, 0.3]), np.diag([0.1, 0.2, 0.05]), BicycleModel(4.0),
                  CartesianPointModel())
    ekf.augment(rng.uniform(-5, 5, (n, 2)) + [8.0, 0.0], np.stack([R] * n))
    return ekf


# ---- the filter -----------------------------------------------------------------------------
def test_remove_landmarks_is_the_marginal_and_keeps_records_aligned() -> None:
    ekf = _filter(5)
    ekf.first_seen = np.arange(5) * 10  # a per-landmark record (e.g. FEJ's first estimates)
    ekf.register_landmark_record("first_seen")
    x, p, rev = ekf.x.copy(), ekf.P.copy(), ekf.revision
    mapping = ekf.remove_landmarks([1, 3])
    assert mapping.tolist() == [0, -1, 1, -1, 2] and ekf.n_landmarks == 3
    keep = [0, 1, 2, 3, 4, 7, 8, 11, 12]
    np.testing.assert_array_equal(ekf.x, x[keep])
    np.testing.assert_array_equal(ekf.P, p[np.ix_(keep, keep)])
    assert ekf.first_seen.tolist() == [0, 20, 40] and ekf.revision == rev + 1
    assert ekf.copy().first_seen is not ekf.first_seen
    with pytest.raises(ModelError, match="out of range"):
        ekf.remove_landmarks([3])
    with pytest.raises(ModelError, match="appears twice"):
        ekf.remove_landmarks([0, 0])
    ekf.first_seen = np.zeros(7)
    with pytest.raises(ModelError, match="has 7 rows for 3 landmarks"):
        ekf.remove_landmarks([0])
    with pytest.raises(ModelError, match="not an attribute"):
        ekf.register_landmark_record("nothing")


def test_merge_is_the_exact_constraint_update() -> None:
    """Merging b into a = the Kalman update with the pseudo-observation l_a - l_b = 0 (H =
    [.. I .. -I ..], no noise), computed densely, then b removed."""
    ekf = _filter(4, seed=2)
    a, b = 1, 3
    x, p = ekf.x.copy(), ekf.P.copy()
    h = np.zeros((2, x.size))
    h[:, 3 + 2 * a: 5 + 2 * a] = np.eye(2)
    h[:, 3 + 2 * b: 5 + 2 * b] = -np.eye(2)
    s = h @ p @ h.T
    k = p @ h.T @ np.linalg.inv(s)
    x_post = x + k @ (0 - h @ x)
    p_post = p - k @ s @ k.T
    d, c = ekf.landmark_difference(a, b)
    np.testing.assert_allclose(d, x[5:7] - x[9:11])
    np.testing.assert_allclose(c, s, atol=1e-12)
    mapping = ekf.merge_landmarks(a, b)
    assert mapping.tolist() == [0, 1, 2, -1]
    keep = list(range(9))
    np.testing.assert_allclose(ekf.x, x_post[keep], atol=1e-10)
    np.testing.assert_allclose(ekf.P, p_post[np.ix_(keep, keep)], atol=1e-10)
    np.testing.assert_allclose(x_post[5:7], x_post[9:11], atol=1e-10)  # one point
    ekf.check_covariance()


def test_management_settings_are_checked() -> None:
    with pytest.raises(ManagementSettingsError, match="confirm_hits must be >= 1"):
        LandmarkManagement(confirm_hits=0)
    with pytest.raises(ManagementSettingsError, match="confirm_window .* must be >= confirm_hits"):
        LandmarkManagement(confirm_hits=3, confirm_window=2)
    with pytest.raises(ManagementSettingsError, match="merge_p must be a probability"):
        LandmarkManagement(merge_p=9.2)
    with pytest.raises(ManagementSettingsError, match="merge_max_sigma_m must be finite and > 0"):
        LandmarkManagement(merge_max_sigma_m=0.0)


# ---- the runner's bookkeeping ---------------------------------------------------------------
class Scripted:
    """An associator that answers from a script: per decision, the pairs (observation, slot)
    and the new observations; the runner's second call of a decision (its new observations
    against the tentative landmarks) goes to ``nn``. It records the scans of the first calls
    and counts the second."""

    name = "scripted"

    def __init__(self, script: list[tuple[list[tuple[int, int]], list[int]]]) -> None:
        self.script = list(script)
        self.scans: list[Scan] = []
        self.second_calls = 0
        self._nn = make_associator("nn", fov=None)
        self._last_stamp: int | None = None

    def associate(self, ekf: EkfSlam, scan: Scan) -> AssociationResult:
        if scan.stamp_ns == self._last_stamp:
            self.second_calls += 1
            return self._nn.associate(ekf, scan)
        self._last_stamp = scan.stamp_ns
        self.scans.append(scan)
        pairs, new = self.script.pop(0)
        return AssociationResult(pairs, new, [], ScanDiagnostics(self.name, scan.size))


def _runner(assoc, **mgmt):
    return SlamRunner(OdometryIncrementModel(), CartesianPointModel(), assoc, noise_cov=R,
                      control_cov=Q3, fov=SectorFov(20.0, math.radians(60)),
                      management=LandmarkManagement(**mgmt))


def test_a_new_landmark_is_tentative_until_seen_again() -> None:
    a, b = [5.0, 1.0], [6.0, -2.0]
    assoc = Scripted([([], [0, 1]), ([], [0]), ([(0, 0)], []), ([(0, 0)], []), ([(0, 0)], []),
                      ([(0, 0)], [])])
    r = _runner(assoc, confirm_hits=2, confirm_window=3)
    d0 = r.observe([a, b], stamp_ns=0)
    assert d0.new_ids == [0, 1] and r.log().landmarks.shape == (0, 2)  # both tentative
    assert r.ekf.n_landmarks == 2
    d1 = r.observe([a], stamp_ns=1)  # the associator sees no map slot; the runner matches
    assert assoc.scans[1].map_slots.tolist() == []
    assert d1.pairs == [(0, 0)] and d1.tentative_pairs == 1 and d1.confirmed_ids == [0]
    assert assoc.second_calls == 1 and r.counts["tentative_matching"] == 1
    assert r.log().landmark_ids.tolist() == [0]
    d2 = r.observe([a], stamp_ns=2)  # b seen once in 3 decisions: removed
    assert assoc.scans[2].map_slots.tolist() == [0]
    assert d2.removed == [(1, "expired")] and r.ekf.n_landmarks == 1
    assert r.counts["tentative_created"] == 2 and r.counts["expired"] == 1


def test_a_landmark_in_view_and_not_seen_is_removed() -> None:
    a, b = [5.0, 1.0], [6.0, -2.0]
    script = [([], [0, 1]), ([(0, 0), (1, 1)], [])] + [([(0, 0)], [])] * 4
    r = _runner(Scripted(script), confirm_hits=2, remove_misses=3)
    r.observe([a, b], stamp_ns=0)
    r.observe([a, b], stamp_ns=1)
    assert r.log().landmark_ids.tolist() == [0, 1]
    removed = [r.observe([a], stamp_ns=2 + k).removed for k in range(4)]
    assert removed == [[], [], [(1, "misses")], []]
    assert r.log().landmark_ids.tolist() == [0] and r.counts["removed_misses"] == 1
    # out of view (behind the sensor), a landmark is never missed
    script = [([], [0, 1]), ([(0, 0), (1, 1)], [])] + [([(0, 0)], [])] * 4
    r = _runner(Scripted(script), confirm_hits=2, remove_misses=3)
    behind = [-6.0, 0.5]
    r.observe([a, behind], stamp_ns=0)
    r.observe([a, behind], stamp_ns=1)
    for k in range(4):
        r.observe([a], stamp_ns=2 + k)
    assert r.log().landmark_ids.tolist() == [0, 1]


def test_duplicates_are_merged_and_distinct_neighbours_are_not() -> None:
    a, near = [5.0, 1.0], [5.0, 3.0]  # 2 m apart: distinct points
    script = [([], [0, 1]), ([], [0]), ([(0, 0), (1, 1)], []), ([(0, 0)], [])]
    r = _runner(Scripted(script), confirm_hits=1, merge_p=0.99)
    r.observe([a, near], stamp_ns=0)
    r.observe([[5.02, 0.99]], stamp_ns=1)  # declared new again: a duplicate of landmark 0
    assert r.ekf.n_landmarks == 3 and r.log().landmark_ids.tolist() == [0, 1, 2]
    d = r.observe([a, near], stamp_ns=2)  # 0 and 1 seen, 2 (the duplicate) not: merged
    assert d.merged == [(0, 2)] and r.log().landmark_ids.tolist() == [0, 1]
    assert r.counts["merged"] == 1
    np.testing.assert_allclose(r.ekf.landmarks, [a, near], atol=0.1)
    r.ekf.check_covariance()


def test_known_follows_the_slots_through_management() -> None:
    route = drive_route(BAILEY_WAYPOINTS[:3])
    lm = generate_map(route.poses[::40, :2], 9000.0, np.random.default_rng(1), corridor_m=35.0)
    sim = simulate_run(lm, route, LOW_NOISE, np.random.default_rng(np.random.SeedSequence([7, 0])))
    r = run_method(sim, "known", management=LandmarkManagement())
    assert r.failure is None
    totals = r.totals()
    assert totals["fp"] == 0 and r.duplicates == 0
    assert r.counts["confirmed"] == np.unique(r.slot_owner).size == r.slot_owner.size


def test_management_removes_the_duplicates_of_the_experiment() -> None:
    """High noise, Bailey's first 9 waypoints, nn: without management every false new landmark
    stays (10 duplicates at the end); with it (the defaults) 2 are left. (The standard filter,
    where these figures were measured.)"""
    route = drive_route(BAILEY_WAYPOINTS[:9])
    lm = generate_map(route.poses[::40, :2], 9000.0, np.random.default_rng(1), corridor_m=35.0)
    high = LOW_NOISE.scaled(10.0, "high")
    sim = simulate_run(lm, route, high, np.random.default_rng(np.random.SeedSequence([7, 1])))
    off = run_method(sim, "nn", jacobians="standard")
    on = run_method(sim, "nn", management=LandmarkManagement(), jacobians="standard")
    assert off.failure is None and on.failure is None
    assert off.duplicates == 10
    assert on.duplicates <= 2
    assert on.counts["expired"] + on.counts["removed_misses"] + on.counts["merged"] > 0


def test_a_book_given_no_new_slots_is_unchanged() -> None:
    """LandmarkBook.add(0) (most decisions): an empty int64 array of ids, the book as before;
    the next ids follow on."""
    from slam.runner.management import LandmarkBook

    book = LandmarkBook()
    assert book.add(2, 0, True).tolist() == [0, 1]
    before = {k: getattr(book, k).copy() for k in ("ids", "confirmed", "hits",
                                                   "first_decision", "misses")}
    ids = book.add(0, 1, False)
    assert ids.dtype == np.int64 and ids.shape == (0,)
    for k, v in before.items():
        got = getattr(book, k)
        assert got.dtype == v.dtype and np.array_equal(got, v)
    assert book.add(1, 2, False).tolist() == [2]
    assert book.confirmed.tolist() == [True, True, False] and len(book) == 3
    assert book.first_decision.tolist() == [0, 0, 2] and book.hits.tolist() == [1, 1, 1]
