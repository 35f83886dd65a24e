"""LSDA (docs/slam_association.md section 4) and its literal ablation on constructed scans.

Scenes come from :mod:`slam.association._lsda_scenes`: a known map, a pose error drawn from
the covariance the filter is given, one range-bearing scan with seeded noise, ``true_ids=None``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slam.association import Scan, make_associator
from slam.association._lsda_scenes import make_scene, score
from slam.association.base import Fallback
from slam.association.jcbb import JcbbAssociator
from slam.association.lsda import LsdaAssociator, chains_from_tour, viterbi_chain
from slam.association.lsda_frame import build_frame
from slam.association.lsda_literal import LsdaLiteralAssociator, tour_signal, window_scores
from slam.association.nn import NearestNeighbourAssociator
from slam.association.prediction import CHI2_2_AUGMENT, CHI2_2_GATE, chi2_gate, joint_nis
from slam.association.rigid_fit import consensus_pairs, corrected_pose, rigid_fit
from slam.association.verification import corrected_costs, jc_verify
from slam.errors import SlamError
from slam.geometry import wrap_angle
from slam.models import SensorFov


def _frame(ekf, scan):
    return build_frame(ekf, scan, SensorFov(), 3.0, CHI2_2_GATE, CHI2_2_AUGMENT, 0.99)


def _true_cols(frame, truth) -> set[tuple[int, int]]:
    col = {int(s): c for c, s in enumerate(frame.pred.slots)}
    return {(i, col[s]) for i, s in truth.pairs}


def _run(assoc, n_scans: int, **scene) -> dict[str, float]:
    ok = fp = mapped = new_ok = n_new = 0
    for seed in range(n_scans):
        ekf, scan, truth = make_scene(np.random.default_rng(seed), **scene)
        res = assoc.associate(ekf, scan)
        res.check(scan.size)
        s = score(res, truth)
        ok += s.ok
        fp += s.false_pairs
        mapped += s.mapped
        news = {i for i, slot in enumerate(truth.slot_of_obs) if slot < 0}
        n_new += len(news)
        new_ok += len(news & set(res.new))
    return {"ok": ok / n_scans, "fp": fp / mapped, "new": new_ok / max(n_new, 1)}


# ---- the steps -------------------------------------------------------------------------
def test_chains_are_the_tour_opened_at_its_longest_edges() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [5.0, 1.0], [0.0, 3.0]])
    order = np.arange(5)
    # edges: 1, 4, 1, sqrt(29), 3 -> longest: 3 (3->4), 1 (1->2), 4 (4->0)
    chains = chains_from_tour(pts, order, 3)
    assert chains == [[4, 0, 1, 2, 3], [2, 3, 4, 0, 1], [0, 1, 2, 3, 4]]
    assert chains_from_tour(pts, order, 10)[3:] != []  # at most m cuts
    assert len(chains_from_tour(pts, order, 10)) == 5


def test_rigid_fit_recovers_the_pose_error_exactly_without_noise() -> None:
    error = np.array([1.2, -0.7, math.radians(12.0)])
    ekf, scan, truth = make_scene(
        np.random.default_rng(5), pose_sigma_m=2.0, heading_sigma_rad=math.radians(10),
        pose_error=error, noise_cov=np.diag([1e-12, 1e-14]), landmark_sigma_m=1e-7,
    )
    frame = _frame(ekf, scan)
    pairs = sorted(_true_cols(frame, truth))
    fit = rigid_fit(frame, pairs)
    assert fit is not None
    assert fit.phi_rad == pytest.approx(error[2], abs=1e-6)
    pose_star = corrected_pose(frame, fit)
    np.testing.assert_allclose(pose_star[:2], truth.pose[:2], atol=1e-5)
    assert wrap_angle(float(pose_star[2] - truth.pose[2])) == pytest.approx(0.0, abs=1e-6)
    fitted = fit.apply(frame.q)
    for i, j in pairs:
        np.testing.assert_allclose(fitted[j], frame.p[i], atol=1e-5)
    cost = corrected_costs(frame, fit, pose_star)
    assert all(cost[i, j] < CHI2_2_GATE for i, j in pairs)


def test_consensus_drops_a_wrong_seed_pair() -> None:
    ekf, scan, truth = make_scene(
        np.random.default_rng(6), pose_sigma_m=2.0, heading_sigma_rad=math.radians(10)
    )
    frame = _frame(ekf, scan)
    pairs = sorted(_true_cols(frame, truth))
    assert len(pairs) >= 4
    wrong_obs = pairs[0][0]
    used = {j for _, j in pairs}
    other = next(j for j in np.argsort(frame.dist[wrong_obs]) if int(j) not in used)
    seeded = sorted([(wrong_obs, int(other)), *pairs[1:]])
    assert set(consensus_pairs(frame, seeded)[0]) == set(pairs[1:])


def test_joint_test_drops_the_wrong_pairing() -> None:
    ekf, scan, truth = make_scene(
        np.random.default_rng(7), pose_sigma_m=1.0, heading_sigma_rad=math.radians(5)
    )
    frame = _frame(ekf, scan)
    pairs = sorted(_true_cols(frame, truth))
    used = {j for _, j in pairs}
    i0 = pairs[0][0]
    far = next(int(j) for j in np.argsort(-frame.dist[i0]) if int(j) not in used)
    bad = sorted([(i0, far), *pairs[1:]])
    kept, nis = jc_verify(frame, bad, ekf.pose.copy())
    assert set(kept) == set(pairs[1:])
    slots = [(i, int(frame.pred.slots[j])) for i, j in kept]
    assert nis == pytest.approx(joint_nis(ekf, scan, slots, ekf.pose.copy()), rel=1e-9)
    assert nis < chi2_gate(2 * len(kept))


def test_viterbi_labels_a_clean_chain_correctly() -> None:
    ekf, scan, truth = make_scene(
        np.random.default_rng(8), pose_sigma_m=1.0, heading_sigma_rad=math.radians(5),
        unmapped_fraction=0.0,
    )
    frame = _frame(ekf, scan)
    chain = list(range(scan.size))
    labelled = viterbi_chain(frame, chain)
    assert set(labelled) == _true_cols(frame, truth)
    assert len({j for _, j in labelled}) == len(labelled)


def test_viterbi_python_and_numpy_steps_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """Small Viterbi steps run in plain Python, large ones in numpy: the same labelling."""
    import slam.association.lsda as lsda_mod

    chains = []
    for seed in range(12):
        ekf, scan, _ = make_scene(np.random.default_rng(seed), pose_sigma_m=3.0,
                                  heading_sigma_rad=math.radians(20))
        frame = _frame(ekf, scan)
        order = np.random.default_rng(seed).permutation(scan.size).tolist()
        chains.append((frame, order))
    python_side = [viterbi_chain(frame, order) for frame, order in chains]
    monkeypatch.setattr(lsda_mod, "_PY_STEP_MAX_STATES", 0)
    numpy_side = [viterbi_chain(frame, order) for frame, order in chains]
    assert python_side == numpy_side
    assert sum(len(p) for p in python_side) > 30


def test_tour_signal_is_rigid_motion_invariant() -> None:
    rng = np.random.default_rng(9)
    pts = rng.uniform(-10, 10, size=(7, 2))
    c, s = math.cos(0.8), math.sin(0.8)
    moved = pts @ np.array([[c, -s], [s, c]]).T + np.array([3.0, -4.0])
    order = rng.permutation(7)
    e1, a1 = tour_signal(pts, order)
    e2, a2 = tour_signal(moved, order)
    np.testing.assert_allclose(e1, e2, atol=1e-9)
    np.testing.assert_allclose(a1, a2, atol=1e-9)
    # the prediction signal shifted by 2: window w of the observations matches shift w - 2
    sc = window_scores(e1, a1, np.roll(e2, -2), np.roll(a2, -2), 4, 0.01)
    for w in range(7):
        assert sc[w, (w - 2) % 7] == pytest.approx(0.0, abs=1e-9)
    assert np.all(sc <= 1e-12)
    assert np.sort(sc.ravel())[-8] < -1.0  # the 7 true alignments stand out


# ---- whole scans -----------------------------------------------------------------------
def test_clean_scans_are_right() -> None:
    rates = _run(LsdaAssociator(), 30, unmapped_fraction=0.0)
    assert rates["fp"] == 0.0
    assert rates["ok"] >= 0.8


def test_new_landmarks_become_new_and_are_never_paired() -> None:
    rates = _run(LsdaAssociator(), 30, unmapped_fraction=0.3)
    assert rates["fp"] == 0.0
    assert rates["ok"] >= 0.8
    assert rates["new"] >= 0.8


def test_clutter_does_not_create_false_pairings() -> None:
    scene = dict(n_clutter=4, pose_sigma_m=1.0, heading_sigma_rad=math.radians(5))
    lsda = _run(LsdaAssociator(), 30, **scene)
    nn = _run(NearestNeighbourAssociator(), 30, **scene)
    jcbb = _run(JcbbAssociator(), 30, **scene)
    assert lsda["fp"] <= 0.02 and nn["fp"] >= 0.1
    assert lsda["ok"] >= 0.8
    # the corrected frame tells new (and clutter) from mapped where the prior cannot
    assert lsda["new"] >= 0.9 and jcbb["new"] <= 0.7


def test_large_pose_offset_nn_fails_lsda_succeeds() -> None:
    """3 m / 20 deg, with the filter's covariance saying so: 30 seeded scans."""
    scene = dict(pose_sigma_m=3.0, heading_sigma_rad=math.radians(20))
    nn = _run(NearestNeighbourAssociator(), 30, **scene)
    lsda = _run(LsdaAssociator(), 30, **scene)
    jcbb = _run(JcbbAssociator(), 30, **scene)
    assert nn["ok"] <= 0.1 and nn["fp"] >= 0.5
    assert lsda["ok"] >= 0.75
    assert lsda["fp"] <= 0.03
    assert lsda["ok"] > jcbb["ok"] + 0.15


def test_fixed_large_offset_is_corrected() -> None:
    """A 3 m / 20 deg error the filter knows about: the corrected pose lands near the truth."""
    error = np.array([3.0 / math.sqrt(2), 3.0 / math.sqrt(2), math.radians(20.0)])
    right = 0
    for seed in range(10):
        ekf, scan, truth = make_scene(
            np.random.default_rng(100 + seed), pose_sigma_m=3.0,
            heading_sigma_rad=math.radians(20), pose_error=error,
        )
        res = LsdaAssociator().associate(ekf, scan)
        res.check(scan.size)
        assert score(res, truth).false_pairs == 0
        if set(res.pairs) == truth.pairs:
            right += 1
            corr = np.array(res.diagnostics.extra["pose_correction"])
            np.testing.assert_allclose(corr[:2], -error[:2], atol=0.5)
            assert corr[2] == pytest.approx(-error[2], abs=math.radians(2.0))
    assert right >= 8


def test_fewer_than_three_observations_fall_back_to_jcbb() -> None:
    ekf, scan, truth = make_scene(np.random.default_rng(4), max_observations=2,
                                  unmapped_fraction=0.0)
    res = LsdaAssociator().associate(ekf, scan)
    res.check(scan.size)
    assert res.diagnostics.fallbacks == [
        Fallback("lsda", "too_few_observations", {"observations": 2, "minimum": 3})
    ]
    assert res.diagnostics.fallbacks[0].action == "jcbb"
    assert set(res.pairs) == truth.pairs


def test_diagnostics_are_filled() -> None:
    ekf, scan, _ = make_scene(np.random.default_rng(12), pose_sigma_m=1.0,
                              heading_sigma_rad=math.radians(5))
    res = LsdaAssociator().associate(ekf, scan)
    d = res.diagnostics
    assert d.method == "lsda" and d.n_observations == scan.size
    assert d.n_candidates >= len(res.pairs) and d.n_predicted > 0
    assert d.extra["hypotheses"] >= 3 and d.extra["tours"] >= 1
    assert d.joint_nis < chi2_gate(2 * len(res.pairs))
    assert len(d.extra["pose_correction"]) == 3


def test_deterministic_per_run_and_ids_never_read() -> None:
    scenes = [make_scene(np.random.default_rng(s), pose_sigma_m=2.0,
                         heading_sigma_rad=math.radians(10)) for s in range(6)]
    a, b = LsdaAssociator(seed=4), LsdaAssociator(seed=4)
    for ekf, scan, _ in scenes:
        x_before, p_before = ekf.x.copy(), ekf.P.copy()
        ra = a.associate(ekf, scan)
        fake_ids = tuple(range(900, 900 + scan.size))
        lying = Scan(z=scan.z, noise_cov=scan.noise_cov, true_ids=fake_ids)
        rb = b.associate(ekf, lying)
        assert (ra.pairs, ra.new, ra.discarded) == (rb.pairs, rb.new, rb.discarded)
        assert ra.diagnostics.joint_nis == rb.diagnostics.joint_nis
        np.testing.assert_array_equal(ekf.x, x_before)
        np.testing.assert_array_equal(ekf.P, p_before)


def test_held_karp_option_gives_the_same_associations() -> None:
    """For m <= 10 the annealer (hot or warm start) finds the optimal tour, so the options
    agree; so does the default local tour on these scenes."""
    hk = LsdaAssociator(tour="held-karp")
    others = [
        LsdaAssociator(),
        LsdaAssociator(tour="anneal"),
        LsdaAssociator(tour="anneal", anneal_options={"start": "local"}),
    ]
    assert others[0].tour == "local"
    compared = 0
    for seed in range(10):
        ekf, scan, _ = make_scene(np.random.default_rng(seed), pose_sigma_m=2.0,
                                  heading_sigma_rad=math.radians(10))
        if scan.size > 10:
            continue
        compared += 1
        expected = hk.associate(ekf, scan).pairs
        for assoc in others:
            assert assoc.associate(ekf, scan).pairs == expected
    assert compared >= 5


def test_registry_and_option_errors() -> None:
    assert isinstance(make_associator("lsda", seed=3), LsdaAssociator)
    assert isinstance(make_associator("lsda-literal"), LsdaLiteralAssociator)
    with pytest.raises(SlamError):
        LsdaAssociator(tour="greedy")  # type: ignore[arg-type]
    with pytest.raises(SlamError):
        LsdaAssociator(n_cuts=0)


def test_literal_ablation_runs_and_reports() -> None:
    lit = LsdaLiteralAssociator()
    rates = _run(lit, 15, pose_sigma_m=1.0, heading_sigma_rad=math.radians(5))
    assert rates["fp"] <= 0.02
    assert rates["ok"] >= 0.6
    ekf, scan, _ = make_scene(np.random.default_rng(1), max_observations=2)
    res = lit.associate(ekf, scan)
    res.check(scan.size)
    assert [f.key for f in res.diagnostics.fallbacks] == ["lsda-literal.too_few_points"]
    assert res.diagnostics.fallbacks[0].counts["observations"] == 2
    again = LsdaLiteralAssociator().associate(*make_scene(np.random.default_rng(3))[:2])
    twice = LsdaLiteralAssociator().associate(*make_scene(np.random.default_rng(3))[:2])
    assert again.pairs == twice.pairs


def test_empty_and_unmapped_scans() -> None:
    ekf, scan, _ = make_scene(np.random.default_rng(2), unmapped_fraction=1.0)
    res = LsdaAssociator().associate(ekf, scan)
    res.check(scan.size)
    assert res.pairs == [] and sorted(res.new) == list(range(scan.size))
    empty = replace(scan, z=np.zeros((0, 2)))
    res = LsdaAssociator().associate(ekf, empty)
    res.check(0)
    assert res.pairs == [] and res.new == [] and res.discarded == []


def test_cartesian_point_observations_work_the_same() -> None:
    """The same scenes seen as robot-frame points (CartesianPointModel) associate alike."""
    from slam.ekf import EkfSlam
    from slam.models import BicycleModel, CartesianPointModel, RangeBearingModel

    rb = RangeBearingModel()
    right = {"rb": 0, "xy": 0}
    false = {"rb": 0, "xy": 0}
    for seed in range(10):
        ekf, scan, truth = make_scene(np.random.default_rng(seed), pose_sigma_m=2.0,
                                      heading_sigma_rad=math.radians(10))
        z_xy = rb.to_robot_xy(scan.z)
        covs = np.empty((scan.size, 2, 2))
        for i in range(scan.size):
            _, _, g_z = rb.inverse(np.zeros(3), scan.z[i])
            covs[i] = g_z @ scan.noise_cov @ g_z.T
        xy_ekf = EkfSlam(ekf.pose.copy(), ekf.pose_cov.copy(), BicycleModel(4.0),
                         CartesianPointModel())
        xy_ekf.x, xy_ekf.P = ekf.x.copy(), ekf.P.copy()
        xy_ekf.reset_linearisation()
        xy_scan = Scan(z=z_xy, noise_cov=covs)
        for key, (f, sc) in {"rb": (ekf, scan), "xy": (xy_ekf, xy_scan)}.items():
            res = LsdaAssociator().associate(f, sc)
            res.check(sc.size)
            false[key] += score(res, truth).false_pairs
            right[key] += set(res.pairs) == truth.pairs
    # seed 9 draws a pose error beyond 4 sigma: no true pair is inside the gate for either
    assert right == {"rb": 9, "xy": 9}
    assert false["rb"] <= 3 and false["xy"] <= 3


def test_weak_ambiguous_hypotheses_are_not_kept() -> None:
    """At 5 m / 30 deg two landmarks at the right distance pass every gate: a hypothesis with
    fewer than 3 pairings, one of them ambiguous, pairs nothing (and says so)."""
    scene: dict[str, Any] = dict(pose_sigma_m=5.0, heading_sigma_rad=math.radians(30))
    ekf, scan, truth = make_scene(np.random.default_rng(3), **scene)
    loose = LsdaAssociator(min_pairs=2).associate(ekf, scan)
    assert len(loose.pairs) == 2 and score(loose, truth).false_pairs == 2
    strict = LsdaAssociator().associate(ekf, scan)
    strict.check(scan.size)
    assert strict.pairs == []
    assert strict.diagnostics.fallbacks == [
        Fallback("lsda", "weak_hypothesis", {"pairings": 2, "minimum": 3})
    ]
    assert str(strict.diagnostics.fallbacks[0]) == (
        "lsda.weak_hypothesis -> none (pairings=2, minimum=3)"
    )
    # over 60 scans the rule removes false pairings, not right scans
    with_rule = _run(LsdaAssociator(), 60, **scene)
    without = _run(LsdaAssociator(min_pairs=0), 60, **scene)
    assert with_rule["ok"] == without["ok"]
    assert with_rule["fp"] < 0.5 * without["fp"]


def test_the_scan_generator_is_made_only_when_an_annealed_tour_asks() -> None:
    from slam.association.pipeline import ScanRng

    rng = ScanRng(3, 5)
    assert rng._rng is None  # a local tour never draws: nothing made
    g = rng.get()
    assert rng.get() is g  # one stream per scan
    np.testing.assert_array_equal(g.random(4), np.random.default_rng([3, 5]).random(4))
    from slam.association.anneal import anneal_tour

    pts = np.random.default_rng(2).uniform(-10, 10, (9, 2))
    lsda = LsdaAssociator(tour="anneal", seed=4)
    lazy = ScanRng(4, 7)
    tours = [lsda._tour(pts, lazy), lsda._tour(pts, lazy)]  # one generator per scan, drawn on
    eager = np.random.default_rng([4, 7])
    np.testing.assert_array_equal(tours[0], anneal_tour(pts, eager))
    np.testing.assert_array_equal(tours[1], anneal_tour(pts, eager))


class _NoMemo(dict):  # type: ignore[type-arg]
    """A memo that keeps nothing (every lookup misses): the rounds computed each time."""

    def __setitem__(self, key: Any, value: Any) -> None:
        pass


class _CountingMemo(dict):  # type: ignore[type-arg]
    """A memo that counts its hits."""

    hits = 0

    def __contains__(self, key: object) -> bool:
        found = dict.__contains__(self, key)
        _CountingMemo.hits += found
        return found


def _associate_with(memo: type[dict], ekf: Any, scan: Scan,  # type: ignore[type-arg]
                    refits: int) -> Any:
    """LSDA's association with the memos of the refit rounds made of ``memo``."""
    import slam.association.pipeline as pipeline_mod
    from slam.association.lsda_frame import ScanCache

    def make() -> ScanCache:
        cache = ScanCache()
        cache.rounds, cache.reassigned = memo(), memo()
        return cache

    original = pipeline_mod.ScanCache
    pipeline_mod.ScanCache = make  # type: ignore[assignment,misc]
    try:
        return LsdaAssociator(refits=refits).associate(ekf, scan)
    finally:
        pipeline_mod.ScanCache = original  # type: ignore[misc]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.05, 4.0), st.floats(0.5, 25.0),
       st.integers(0, 4), st.sampled_from([1, 2, 3, 4]))
def test_remembered_refit_rounds_give_the_rounds_computed_each_time(
        seed: int, pose_sigma_m: float, heading_deg: float, n_clutter: int,
        refits: int) -> None:
    """ScanCache.rounds and .reassigned (two consensus subsets whose refit rounds meet go on
    from the state already verified) change nothing: the same result, diagnostics and
    chosen hypothesis (its source included) as each subset's rounds computed in full."""
    ekf, scan, _ = make_scene(np.random.default_rng(seed), pose_sigma_m=pose_sigma_m,
                              heading_sigma_rad=math.radians(heading_deg), n_clutter=n_clutter)
    remembered = LsdaAssociator(refits=refits).associate(ekf, scan)
    each_time = _associate_with(_NoMemo, ekf, scan, refits)
    assert remembered.pairs == each_time.pairs
    assert remembered.new == each_time.new and remembered.discarded == each_time.discarded
    assert remembered.diagnostics.joint_nis == each_time.diagnostics.joint_nis
    assert remembered.diagnostics.extra == each_time.diagnostics.extra


def test_refit_rounds_meet_in_the_hard_scenes() -> None:
    """The memo of the rounds is used (so that the test above compares something): scenes
    with a large pose error, where consensus subsets converge to the same pairs."""
    _CountingMemo.hits = 0
    for seed in range(20):
        ekf, scan, _ = make_scene(np.random.default_rng(seed), pose_sigma_m=3.0,
                                  heading_sigma_rad=math.radians(20), n_clutter=2)
        _associate_with(_CountingMemo, ekf, scan, 3)
    assert _CountingMemo.hits > 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-3, 1e4), st.one_of(
    st.floats(-10.0, 10.0), st.sampled_from([0.0, -0.0, math.pi, -math.pi]))),
    max_size=6), st.floats(1e-6, 10.0), st.floats(1e-8, 1.0))
def test_robot_frame_covariances_in_plain_floats_are_inverses_jacobians(
        zs: list[tuple[float, float]], var_r: float, var_b: float) -> None:
    """The range-bearing model's G R G' in plain floats is, bit for bit, the one from
    RangeBearingModel.inverse at the zero pose (a subclass takes that general path)."""
    from slam.association.lsda_frame import _robot_xy_covariances
    from slam.models.observation import RangeBearingModel

    class General(RangeBearingModel):
        pass

    z = np.array(zs, dtype=float).reshape(-1, 2)
    r = np.broadcast_to(np.diag([var_r, var_b]), (z.shape[0], 2, 2))
    fast = _robot_xy_covariances(RangeBearingModel(), z, r)
    general = _robot_xy_covariances(General(), z, r)
    assert fast.shape == general.shape == (z.shape[0], 2, 2)
    assert fast.tobytes() == general.tobytes()


def test_a_frame_makes_its_robot_frame_points_when_first_read() -> None:
    """ScanFrame's p, p_cov and p_trace: made on first read, the values build_frame made."""
    ekf, scan, _ = make_scene(np.random.default_rng(3))
    frame = _frame(ekf, scan)
    assert "p" not in frame.__dict__ and "p_cov" not in frame.__dict__
    z = np.asarray(scan.z, dtype=float)
    assert np.array_equal(frame.p, ekf.observation.to_robot_xy(z))
    g = np.array([ekf.observation.inverse(np.zeros(3), zi)[2] for zi in z])
    r = np.broadcast_to(scan.noise_cov, (scan.size, 2, 2)) if scan.noise_cov.ndim == 2 \
        else scan.noise_cov
    assert np.array_equal(frame.p_cov, g @ r @ g.transpose(0, 2, 1))
    assert np.array_equal(frame.p_trace, frame.p_cov[:, 0, 0] + frame.p_cov[:, 1, 1])
    assert frame.m == scan.size and frame.n == frame.pred.size
