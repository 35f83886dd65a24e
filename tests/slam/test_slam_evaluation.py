"""Evaluation: bounds, NEES, scoring, known-association consistency, determinism, failures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from slam.association import AssociationResult, ScanDiagnostics
from slam.errors import CovarianceError
from slam.evaluation import (
    AssociationScorer,
    nees_bounds,
    nees_fractions,
    pose_nees,
    pose_rmse,
    run_method,
    summarize,
)
from slam.evaluation.experiment import BAILEY_WAYPOINTS
from slam.sim import LOW_NOISE, generate_map, simulate_run
from slam.sim.simulate import drive_route


@pytest.fixture(scope="module")
def short_world() -> tuple[np.ndarray, object]:
    """Bailey's first 3 waypoints (122 m, 203 scans) through the default-density map."""
    route = drive_route(BAILEY_WAYPOINTS[:3])
    lm = generate_map(route.poses[::40, :2], 9000.0, np.random.default_rng(1), corridor_m=35.0)
    return lm, route


def _sim(world, run: int, noise=LOW_NOISE):
    lm, route = world
    return simulate_run(lm, route, noise, np.random.default_rng(np.random.SeedSequence([7, run])))


def test_nees_bounds() -> None:
    lo, hi = nees_bounds(50)
    assert (round(lo, 4), round(hi, 4)) == (2.3597, 3.7160)
    lo1, hi1 = nees_bounds(1)
    assert lo1 == pytest.approx(0.2158, abs=1e-4) and hi1 == pytest.approx(9.3484, abs=1e-4)


def test_nees_fractions_and_pose_nees() -> None:
    f = nees_fractions(np.array([1.0, 3.0, 3.0, 5.0, np.nan]), 2.36, 3.72)
    assert (f.inside, f.above, f.below) == (0.5, 0.25, 0.25)
    true = np.array([[1.0, 2.0, math.pi - 0.05], [0.0, 0.0, 0.0]])
    est = np.array([[1.1, 2.0, -math.pi + 0.05], [0.0, 0.2, 0.0]])
    covs = np.array([np.diag([0.01, 0.04, 0.01]), np.diag([0.01, 0.04, 0.01])])
    # heading error wrapped: (pi - 0.05) - (-pi + 0.05) = 2 pi - 0.1 -> -0.1
    np.testing.assert_allclose(pose_nees(true, est, covs), [1.0 + 1.0, 1.0])
    pos, head = pose_rmse(true, est)
    assert pos == pytest.approx(math.sqrt((0.01 + 0.04) / 2))
    assert head == pytest.approx(math.sqrt(0.01 / 2))


def test_scorer() -> None:
    sc = AssociationScorer()
    diag = ScanDiagnostics(method="t")
    first = AssociationResult(pairs=[], new=[0, 1, 2], discarded=[], diagnostics=diag)
    ids1 = (10, 11, 12)
    assert sc.score(ids1, first).tolist() == [0, 0, 0, 0, 3]
    sc.commit_new(ids1, first)
    # 11 right, 12 paired with slot 0 (owner 10): FP; 10 new again: duplicate; 13 new: TN;
    # 14 discarded
    ids2 = (11, 12, 10, 13, 14)
    second = AssociationResult(pairs=[(0, 1), (1, 0)], new=[2, 3], discarded=[4], diagnostics=diag)
    assert sc.score(ids2, second).tolist() == [1, 1, 1, 1, 1]
    sc.commit_new(ids2, second)
    assert sc.slot_owner == [10, 11, 12, 10, 13]
    assert sc.duplicates == 1


def test_known_association_is_consistent_in_low_noise(short_world) -> None:
    runs = [
        run_method(_sim(short_world, r), "known", run_index=r, jacobians="standard")
        for r in range(5)
    ]
    s = summarize(runs, short_world[0])
    lo, hi = nees_bounds(5)
    assert (round(lo, 4), round(hi, 4)) == (1.2524, 5.4977)
    # golden numbers of this seeded experiment (5 runs x 203 scans)
    assert float(np.mean(s.mean_nees)) == pytest.approx(3.086148, abs=1e-5)
    assert s.fractions.inside == pytest.approx(198 / 203)
    assert s.outcomes == {"tp": 13235, "fp": 0, "false_new": 0, "discarded": 0, "tn": 410}
    assert s.right_scan_fraction == 1.0
    assert s.position_rmse_m == pytest.approx(0.63217, abs=1e-4)
    assert s.heading_rmse_deg == pytest.approx(0.62811, abs=1e-4)
    assert s.map_error_mean_m == pytest.approx(0.75565, abs=1e-4)
    assert s.duplicates_mean == 0.0 and s.n_failed == 0
    # every landmark seen got exactly one slot
    assert runs[0].final_landmarks.shape[0] == len(set(runs[0].slot_owner.tolist()))
    json.dumps(s.to_dict())


def test_nn_on_the_same_runs(short_world) -> None:
    runs = [
        run_method(_sim(short_world, r), "nn", run_index=r, jacobians="standard")
        for r in range(5)
    ]
    s = summarize(runs, short_world[0])
    assert s.outcomes == {"tp": 13090, "fp": 0, "false_new": 18, "discarded": 127, "tn": 410}
    assert s.observations == 13645  # the same observations as known: a paired comparison
    assert s.right_scan_fraction == pytest.approx(0.86404, abs=1e-5)
    assert s.duplicates_mean == pytest.approx(3.6)
    assert float(np.mean(s.mean_nees)) == pytest.approx(3.613445, abs=1e-5)


def test_runs_are_bit_reproducible(short_world) -> None:
    a = run_method(_sim(short_world, 3), "nn", run_index=3)
    b = run_method(_sim(short_world, 3), "nn", run_index=3)
    for name in ("est_poses", "pose_covs", "nees", "outcomes", "final_landmarks", "slot_owner"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = run_method(_sim(short_world, 4), "nn", run_index=4)
    assert not np.array_equal(a.est_poses, c.est_poses)


def test_failure_is_recorded(short_world, monkeypatch: pytest.MonkeyPatch) -> None:
    import slam.runner.runner as runner

    calls = {"n": 0}
    real = runner.apply_association

    def failing(ekf, scan, result):
        calls["n"] += 1
        if calls["n"] == 6:
            raise CovarianceError("covariance is not positive definite (test)")
        return real(ekf, scan, result)

    monkeypatch.setattr(runner, "apply_association", failing)
    r = run_method(_sim(short_world, 0), "known")
    assert r.failure == "scan 5: CovarianceError: covariance is not positive definite (test)"
    assert r.scans_done == 5
    assert np.all(np.isfinite(r.nees[:5])) and np.all(np.isnan(r.nees[5:]))
    s = summarize([r], short_world[0])
    assert s.n_failed == 1


def test_ideal_ekf_separates_linearisation_from_association(short_world) -> None:
    """High noise, known association: linearised at the estimate the EKF is over-confident;
    linearised at the truth (the ideal EKF oracle) it is consistent. So the inconsistency of
    ``known`` is the EKF's own, not the association's nor a bug."""
    high = LOW_NOISE.scaled(10.0, "high")
    plain = [
        run_method(_sim(short_world, r, high), "known", run_index=r, jacobians="standard")
        for r in range(5)
    ]
    ideal = [
        run_method(_sim(short_world, r, high), "known", run_index=r, ideal_ekf=True)
        for r in range(5)
    ]
    sp, si = summarize(plain, short_world[0]), summarize(ideal, short_world[0])
    assert si.method == "known+ideal"
    assert float(np.mean(sp.mean_nees)) == pytest.approx(12.42881, abs=1e-4)
    assert sp.fractions.inside == pytest.approx(34 / 203)
    assert float(np.mean(si.mean_nees)) == pytest.approx(2.33178, abs=1e-4)
    assert si.fractions.inside == pytest.approx(199 / 203)
    assert si.position_rmse_m < sp.position_rmse_m


def test_fej_is_consistent_where_the_standard_ekf_is_not(short_world) -> None:
    """The same 5 high-noise runs with known association as the test above: the FEJ filter is
    inside the bounds where the standard one is not, and more accurate; the NIS of both is
    about 1 per dof (the standard filter's over-confidence is in directions the innovations do
    not see)."""
    high = LOW_NOISE.scaled(10.0, "high")
    sims = [_sim(short_world, r, high) for r in range(5)]
    std = summarize([run_method(s, "known", run_index=r, jacobians="standard")
                     for r, s in enumerate(sims)], short_world[0])
    fej = summarize([run_method(s, "known", run_index=r, jacobians="fej")
                     for r, s in enumerate(sims)], short_world[0])
    assert fej.jacobians == "fej" and std.jacobians == "standard"
    # golden numbers of this seeded experiment (5 runs x 203 scans)
    assert float(np.mean(fej.mean_nees)) == pytest.approx(2.785337, abs=1e-5)
    assert fej.fractions.inside == pytest.approx(198 / 203)
    assert std.fractions.inside == pytest.approx(34 / 203)
    assert fej.position_rmse_m == pytest.approx(1.52489, abs=1e-4)
    assert std.position_rmse_m == pytest.approx(2.54770, abs=1e-4)
    assert fej.outcomes == std.outcomes  # the same observations, all true matches
    assert std.nis_per_dof == pytest.approx(1.0046, abs=1e-4)
    assert fej.nis_per_dof == pytest.approx(1.0072, abs=1e-4)
    # low noise, the runs of the first test
    low = summarize([run_method(_sim(short_world, r), "known", run_index=r, jacobians="fej")
                     for r in range(5)], short_world[0])
    assert float(np.mean(low.mean_nees)) == pytest.approx(2.235777, abs=1e-5)
    assert low.fractions.inside == pytest.approx(194 / 203)
    assert low.position_rmse_m == pytest.approx(0.48095, abs=1e-4)


def test_ideal_models_need_the_truth() -> None:
    from slam.errors import SlamError
    from slam.evaluation.ideal import TruthLinearisedMotion, TruthLinearisedObservation
    from slam.models import BicycleModel, RangeBearingModel

    m = TruthLinearisedMotion(BicycleModel(4.0))
    with pytest.raises(SlamError, match="true pose and control"):
        m.predict(np.zeros(3), np.array([3.0, 0.1]), 0.025)
    m.true_pose, m.true_control = np.array([0.0, 0.0, 1.0]), np.array([3.0, -0.2])
    new, fp, fu = m.predict(np.zeros(3), np.array([3.0, 0.1]), 0.025)
    ref_new, _, _ = BicycleModel(4.0).predict(np.zeros(3), np.array([3.0, 0.1]), 0.025)
    _, ref_fp, ref_fu = BicycleModel(4.0).predict(m.true_pose, m.true_control, 0.025)
    np.testing.assert_array_equal(new, ref_new)
    np.testing.assert_array_equal(fp, ref_fp)
    np.testing.assert_array_equal(fu, ref_fu)
    o = TruthLinearisedObservation(RangeBearingModel())
    o.set_truth(np.array([1.0, 0.0, 0.1]), np.array([[10.0, 1.0]]), np.zeros((0, 2)))
    z, hp, _ = o.predict_batch(np.zeros(3), np.array([[9.0, 0.0]]))
    np.testing.assert_allclose(z, [[9.0, 0.0]])
    _, ref_hp, _ = RangeBearingModel().predict(np.array([1.0, 0.0, 0.1]), np.array([10.0, 1.0]))
    np.testing.assert_array_equal(hp[0], ref_hp)
    with pytest.raises(SlamError, match="more new landmarks"):
        o.inverse(np.zeros(3), np.array([5.0, 0.0]))
    with pytest.raises(SlamError, match="does not match"):
        o.predict_batch(np.zeros(3), np.zeros((2, 2)) + 5.0)


def test_broken_associator_is_recorded(short_world, monkeypatch: pytest.MonkeyPatch) -> None:
    import slam.evaluation.runner as runner

    class Twice:
        """Pairs every observation with slot 0 once the map has a landmark."""

        name = "twice"

        def associate(self, ekf, scan):
            diag = ScanDiagnostics(method=self.name)
            if ekf.n_landmarks == 0:
                return AssociationResult([], list(range(scan.size)), [], diag)
            return AssociationResult([(i, 0) for i in range(scan.size)], [], [], diag)

    monkeypatch.setattr(runner, "make_associator", lambda name, **kw: Twice())
    r = run_method(_sim(short_world, 0), "twice")
    assert r.scans_done == 1
    assert r.failure is not None and r.failure.startswith("scan 1: ValueError: landmark used twice")


def test_crashing_associator_is_recorded(short_world, monkeypatch: pytest.MonkeyPatch) -> None:
    import slam.evaluation.runner as runner

    class Crash:
        name = "crash"

        def associate(self, ekf, scan):
            raise IndexError("index 3 is out of bounds")

    monkeypatch.setattr(runner, "make_associator", lambda name, **kw: Crash())
    r = run_method(_sim(short_world, 0), "crash")
    assert r.scans_done == 0
    assert r.failure == (
        "scan 0: AssociatorCrash: crash.associate raised IndexError: index 3 is out of bounds"
    )
    assert np.all(np.isnan(r.nees))
