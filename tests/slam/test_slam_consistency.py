"""Consistency without truth (slam/evaluation/consistency.py): NIS bounds with and without the
gate's truncation, time windows, the verdict, and the maximum-likelihood noise calibration on a
synthetic likelihood and on the filter itself."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from slam.errors import SlamError
from slam.evaluation import run_method, summarize
from slam.evaluation.consistency import (
    PAIR_NIS_HIGH,
    PAIR_NIS_LOW,
    InnovationTotals,
    calibrate_noise,
    expected_nis_per_dof,
    monte_carlo_nis,
    nis_bounds,
    nis_verdict,
    nis_windows,
    replay_innovations,
    truncated_pair_moments,
)
from slam.evaluation.experiment import WorldConfig, build_world, simulate_task

GATE = float(chi2.ppf(0.99, 2))


def test_pair_bounds_and_truncated_moments() -> None:
    assert round(PAIR_NIS_HIGH, 4) == 7.3778
    assert round(PAIR_NIS_LOW, 6) == 0.050636
    assert truncated_pair_moments(None) == (2.0, 4.0)
    # exponential of mean 2 truncated at c: mean 2 - c q / (1 - q), q = exp(-c / 2)
    mean, var = truncated_pair_moments(GATE)
    assert mean == pytest.approx(2.0 - GATE * 0.01 / 0.99, rel=1e-12)
    assert mean == pytest.approx(1.906966, abs=1e-6) and var == pytest.approx(3.134472, abs=1e-6)
    assert expected_nis_per_dof(GATE) == pytest.approx(0.953483, abs=1e-6)
    with pytest.raises(SlamError, match="gate must be > 0"):
        truncated_pair_moments(0.0)


def test_nis_bounds_are_the_chi_square_and_cover_truncated_sums() -> None:
    lo, hi = nis_bounds(np.array([0, 24, 1200]))
    assert math.isnan(lo[0]) and math.isnan(hi[0])
    np.testing.assert_allclose([lo[1], hi[1]], chi2.ppf([0.025, 0.975], 24) / 24, rtol=1e-12)
    np.testing.assert_allclose([lo[2], hi[2]], [0.9215749, 1.0815819], atol=1e-7)
    # sums of 300 gated pairings (600 dof): the gamma bounds hold 95 % of them
    rng = np.random.default_rng(0)
    u = rng.uniform(0.0, 1.0 - math.exp(-GATE / 2), size=(20000, 300))
    sums = (-2.0 * np.log1p(-u)).sum(axis=1) / 600  # 2-dof chi-square truncated at the gate
    glo, ghi = nis_bounds(600, gate=GATE)
    inside = np.mean((sums >= glo) & (sums <= ghi))
    assert inside == pytest.approx(0.95, abs=0.005)
    assert np.mean(sums < glo) == pytest.approx(0.025, abs=0.004)
    # the ungated bounds would call 4 times too many of these consistent sums under-confident
    ulo, _ = nis_bounds(600)
    assert np.mean(sums < ulo) > 0.08


def test_windows_and_verdict() -> None:
    t = 0.2 * np.arange(1, 101)  # 20 s of scans
    nis = np.full(100, np.nan)
    dof = np.zeros(100, dtype=np.int64)
    nis[::2], dof[::2] = 4.0, 4  # every other scan an update of 2 pairings
    w = nis_windows(nis, dof, t, window_s=10.0)
    assert w.t_start_s.tolist() == pytest.approx([0.2, 10.2])
    assert w.dof.tolist() == [100, 100] and w.nis_sum.tolist() == [100.0, 100.0]
    np.testing.assert_allclose(w.per_dof, [1.0, 1.0])
    lo, hi = nis_bounds(100)
    np.testing.assert_allclose(w.lower, [lo, lo])
    assert w.fractions() == (1.0, 0.0, 0.0)
    v = nis_verdict(w)
    assert v.verdict == "consistent" and v.warning is None and v.dof == 200
    assert v.expected == 1.0
    # over- and under-confident
    over = nis_verdict(nis_windows(nis * 1.6, dof, t, 10.0))
    assert over.verdict == "over-confident" and over.windows_above == 1.0
    assert over.warning is not None and over.warning.startswith(
        "NIS says over-confident: 100 % of the windows above the 95 % bounds")
    under = nis_verdict(nis_windows(nis * 0.5, dof, t, 10.0))
    assert under.verdict == "under-confident"
    # gated pairings: 0.953 per dof is what a consistent filter gives
    gated = nis_verdict(nis_windows(nis * 0.9535, dof, t, 10.0, gate=GATE))
    assert gated.verdict == "consistent" and gated.expected == pytest.approx(0.953483, abs=1e-6)
    none = nis_verdict(nis_windows(np.full(3, np.nan), np.zeros(3, np.int64), t[:3], 10.0))
    assert none.verdict == "no updates"
    with pytest.raises(SlamError, match="window_s must be > 0"):
        nis_windows(nis, dof, t, 0.0)


def test_monte_carlo_nis() -> None:
    nis = np.array([[4.0, np.nan, 6.0], [2.0, np.nan, np.nan]])
    dof = np.array([[4, 0, 6], [2, 0, 0]])
    per_dof, lo, hi = monte_carlo_nis(nis, dof)
    np.testing.assert_allclose(per_dof[[0, 2]], [1.0, 1.0])
    assert math.isnan(per_dof[1]) and math.isnan(lo[1])
    np.testing.assert_allclose([lo[0], hi[0]], chi2.ppf([0.025, 0.975], 6) / 6)


def test_calibration_recovers_known_scales_of_a_synthetic_likelihood() -> None:
    """Scalar innovations nu_k ~ N(0, a A_k + b B_k) with a = 0.5, b = 2: the maximum
    likelihood is near them and the 95 % intervals contain them."""
    rng = np.random.default_rng(4)
    a_k = rng.uniform(0.1, 2.0, 3000)
    b_k = rng.uniform(0.1, 2.0, 3000)
    nu = rng.normal(size=3000) * np.sqrt(0.5 * a_k + 2.0 * b_k)

    def replay(a: float, b: float) -> InnovationTotals:
        s = a * a_k + b * b_k
        return InnovationTotals(float(np.sum(nu**2 / s)), float(np.sum(np.log(s))), 3000)

    cal = calibrate_noise(replay)
    lo_a, hi_a = cal.control_cov_interval
    lo_b, hi_b = cal.sensor_cov_interval
    assert lo_a < 0.5 < hi_a and lo_b < 2.0 < hi_b
    assert cal.control_cov_scale == pytest.approx(0.5, rel=0.3)
    assert cal.sensor_cov_scale == pytest.approx(2.0, rel=0.15)
    assert cal.correlation < 0  # the two sources trade off
    assert cal.nis_per_dof_after == pytest.approx(1.0, abs=0.05)
    assert cal.config() == {"control_cov_scale": round(cal.control_cov_scale, 4),
                            "sensor_cov_scale": round(cal.sensor_cov_scale, 4)}
    assert "[filter_noise]\ncontrol_cov_scale = " in cal.toml()
    with pytest.raises(SlamError, match="no innovations"):
        calibrate_noise(lambda a, b: InnovationTotals(0.0, 0.0, 0))


@pytest.fixture(scope="module")
def short_world():
    return build_world(WorldConfig(route_waypoints=4))


def test_replay_is_the_run(short_world) -> None:
    """With the run's own noise the replay of its decisions is the run: the same NIS sum."""
    sim, seed = simulate_task(short_world, "low", 0, 0)
    decisions: list = []
    run = run_method(sim, "nn", seed=seed, jacobians="fej",
                     on_scan=lambda k, e, s, r: decisions.append(r))
    tot = replay_innovations(sim, decisions, jacobians="fej")
    assert tot.nis_sum == sum(float(v) for v in run.nis[run.nis_dof > 0])  # same order
    assert tot.dof == int(run.nis_dof.sum())
    assert not tot.failed and tot.neg_log_likelihood() < math.inf


def test_calibration_of_a_misspecified_filter() -> None:
    """The filter assumes 4 Q (the truth is drawn with Q): the calibration suggests about 1/4
    for Q and 1 for R, with intervals that hold them; the mean NIS alone barely moves."""
    world = build_world(WorldConfig(route_waypoints=3))
    sim, seed = simulate_task(world, "low", 0, 0, filter_noise_scale=(4.0, 1.0))
    decisions: list = []
    run_method(sim, "known", seed=seed, jacobians="fej",
               on_scan=lambda k, e, s, r: decisions.append(r))
    cal = calibrate_noise(lambda a, b: replay_innovations(
        sim, decisions, jacobians="fej", control_cov_scale=a, sensor_cov_scale=b))
    lo_q, hi_q = cal.control_cov_interval
    lo_r, hi_r = cal.sensor_cov_interval
    assert lo_q < 0.25 < hi_q and hi_q < 0.6  # the given 4 Q is refused
    assert lo_r < 1.0 < hi_r and hi_r - lo_r < 0.12
    assert cal.nis_per_dof_before > 0.9  # the mean NIS is dominated by R
    assert cal.nis_per_dof_after == pytest.approx(1.0, abs=0.02)


def test_summary_carries_the_nis(short_world) -> None:
    runs = {}
    for method in ("known", "nn"):
        runs[method] = [
            run_method(simulate_task(short_world, "low", r, 0)[0], method, run_index=r,
                       jacobians="fej")
            for r in range(2)
        ]
    known = summarize(runs["known"], short_world.landmarks)
    nn = summarize(runs["nn"], short_world.landmarks)
    assert runs["known"][0].nis_gate is None and runs["nn"][0].nis_gate == pytest.approx(GATE)
    assert known.nis_verdict is not None and known.nis_verdict.expected == 1.0
    assert nn.nis_verdict is not None
    assert nn.nis_verdict.expected == pytest.approx(expected_nis_per_dof(GATE))
    # every pairing of known is a true match: its mean NIS is near 2, nn's gated mean below
    assert known.pair_nis_mean == pytest.approx(2.0, abs=0.1)
    assert nn.pair_nis_mean == pytest.approx(1.907, abs=0.1)
    assert 0.0 < known.pair_over_gate < 0.03 and nn.pair_over_gate == 0.0
    assert known.mc_nis.size == short_world.visibility.counts.size
    f = known.mc_nis_fractions()
    assert f.inside + f.above + f.below == pytest.approx(1.0) and f.inside > 0.8
