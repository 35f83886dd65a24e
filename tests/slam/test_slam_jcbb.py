"""JCBB against an exhaustive search, its incremental joint NIS, its node budget."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from slam.association import make_associator
from slam.association._lsda_scenes import make_scene, score
from slam.association.base import Fallback
from slam.association.jcbb import JcbbAssociator, jcbb_search
from slam.association.nn import NearestNeighbourAssociator
from slam.association.prediction import (
    CHI2_2_GATE,
    chi2_gate,
    individual_compatibility,
    joint_nis,
    predict_landmarks,
)
from slam.models import SensorFov


def _exhaustive(ekf, scan, pred, dist) -> tuple[int, float]:
    """(pairings, joint NIS) of the best jointly compatible one-to-one hypothesis."""
    m = scan.size
    options = [[None, *np.flatnonzero(dist[i] < CHI2_2_GATE).tolist()] for i in range(m)]
    best = (0, 0.0)
    for choice in itertools.product(*options):
        cols = [c for c in choice if c is not None]
        if len(set(cols)) != len(cols) or len(cols) < best[0]:
            continue
        pairs = [(i, int(pred.slots[c])) for i, c in enumerate(choice) if c is not None]
        if not pairs:
            continue
        nis = joint_nis(ekf, scan, pairs)
        if nis >= chi2_gate(2 * len(pairs)):
            continue
        if len(pairs) > best[0] or nis < best[1]:
            best = (len(pairs), nis)
    return best


@pytest.mark.parametrize("seed", range(8))
def test_jcbb_equals_exhaustive_search(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ekf, scan, _ = make_scene(
        rng, pose_sigma_m=1.5, heading_sigma_rad=math.radians(8), max_observations=6
    )
    pred = predict_landmarks(ekf, SensorFov())
    dist = individual_compatibility(ekf, scan, pred)
    out = jcbb_search(ekf, scan, pred, dist, node_budget=10**7)
    k, nis = _exhaustive(ekf, scan, pred, dist)
    assert len(out.pairs) == k
    assert out.joint_nis == pytest.approx(nis, rel=1e-9, abs=1e-12)
    assert not out.budget_hit


@pytest.mark.parametrize("sigma", [(0.1, 1.0), (2.0, 10.0), (5.0, 30.0)])
def test_incremental_joint_nis_equals_the_full_one(sigma) -> None:
    for seed in range(6):
        ekf, scan, _ = make_scene(
            np.random.default_rng(seed), pose_sigma_m=sigma[0],
            heading_sigma_rad=math.radians(sigma[1]),
        )
        result = JcbbAssociator().associate(ekf, scan)
        result.check(scan.size)
        full = joint_nis(ekf, scan, result.pairs)
        assert result.diagnostics.joint_nis == pytest.approx(full, rel=1e-8, abs=1e-10)
        if result.pairs:
            assert full < chi2_gate(2 * len(result.pairs))


def test_node_budget_is_reported_and_the_result_stays_valid() -> None:
    ekf, scan, _ = make_scene(
        np.random.default_rng(3), pose_sigma_m=5.0, heading_sigma_rad=math.radians(30)
    )
    full = JcbbAssociator().associate(ekf, scan)
    assert full.diagnostics.extra["jcbb_nodes"] > 25
    small = JcbbAssociator(node_budget=25).associate(ekf, scan)
    small.check(scan.size)
    assert small.diagnostics.fallbacks == [Fallback("jcbb", "node_budget", {"nodes": 25})]
    assert small.diagnostics.fallbacks[0].key == "jcbb.node_budget"
    assert small.diagnostics.fallbacks[0].action == "best_so_far"
    assert small.diagnostics.extra["jcbb_nodes"] == 25
    if small.pairs:
        assert joint_nis(ekf, scan, small.pairs) < chi2_gate(2 * len(small.pairs))
    assert len(small.pairs) <= len(full.pairs)
    assert full.diagnostics.fallbacks == []


def test_jcbb_beats_nn_under_large_pose_uncertainty() -> None:
    counts = {"nn": [0, 0, 0], "jcbb": [0, 0, 0]}
    for seed in range(30):
        ekf, scan, truth = make_scene(
            np.random.default_rng(seed), pose_sigma_m=2.0, heading_sigma_rad=math.radians(10)
        )
        for name, assoc in (("nn", NearestNeighbourAssociator()), ("jcbb", JcbbAssociator())):
            res = assoc.associate(ekf, scan)
            res.check(scan.size)
            s = score(res, truth)
            counts[name][0] += s.ok
            counts[name][1] += s.false_pairs
            counts[name][2] += s.mapped
    nn_fp = counts["nn"][1] / counts["nn"][2]
    jcbb_fp = counts["jcbb"][1] / counts["jcbb"][2]
    assert nn_fp > 0.25
    assert jcbb_fp < 0.05
    assert counts["jcbb"][0] >= 20 and counts["nn"][0] <= 12


def test_jcbb_clean_scene_and_new_landmarks() -> None:
    ekf, scan, truth = make_scene(np.random.default_rng(21), unmapped_fraction=0.3)
    res = make_associator("jcbb").associate(ekf, scan)
    res.check(scan.size)
    assert set(res.pairs) == truth.pairs
    news = [i for i, s in enumerate(truth.slot_of_obs) if s < 0]
    assert set(res.new) | set(res.discarded) == set(news)
    assert res.diagnostics.method == "jcbb"
    assert res.diagnostics.n_candidates >= len(truth.pairs)


def test_jcbb_nothing_to_pair() -> None:
    ekf, scan, _ = make_scene(np.random.default_rng(2), unmapped_fraction=1.0)
    res = JcbbAssociator().associate(ekf, scan)
    res.check(scan.size)
    assert res.pairs == [] and sorted(res.new) == list(range(scan.size))
    assert res.diagnostics.joint_nis == 0.0
