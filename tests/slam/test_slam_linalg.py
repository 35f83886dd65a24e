"""The shared filter maths: the vectorised helpers of slam/linalg.py against plain loops and
dense formulas, and EkfSlam's joint innovation and trial update (it equals a copy + update and
leaves the filter untouched)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from slam.association import Scan
from slam.association.prediction import joint_innovation, joint_nis, predict_landmarks
from slam.ekf import EkfSlam, StaleTrialError
from slam.errors import CovarianceError
from slam.linalg import (
    block_diag2,
    blocks2,
    mahalanobis2,
    marginal_innovation_covariances,
    pair_indices,
    semidefinite_problem,
    semidefinite_problem3,
    stacked_jacobian,
    symmetrise,
)
from slam.models import BicycleModel, CartesianPointModel, RangeBearingModel


def _spd(rng: np.random.Generator, n: int, k: int = 0) -> np.ndarray:
    a = rng.normal(size=(k, n, n) if k else (n, n))
    return a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(n)


def _random_filter(rng: np.random.Generator, n_lm: int, form: str = "cholesky", model=None):
    model = RangeBearingModel() if model is None else model
    n = 3 + 2 * n_lm
    ekf = EkfSlam(np.zeros(3), np.eye(3) * 0.01, BicycleModel(4.0), model, update_form=form)  # type: ignore[arg-type]
    ekf.x = np.concatenate(([1.0, 2.0, 0.3], rng.uniform(-20, 20, 2 * n_lm)))
    a = rng.normal(size=(n, n)) * 0.1
    ekf.P = a @ a.T + 0.05 * np.eye(n)
    ekf.reset_linearisation()
    return ekf


# ---- helpers against loops -------------------------------------------------------------
@pytest.mark.parametrize("k", [0, 1, 2, 7])
def test_block_diag2_and_stacked_jacobian_equal_their_loops(k: int) -> None:
    rng = np.random.default_rng(k)
    blocks = rng.normal(size=(k, 2, 2))
    h_pose, h_lm = rng.normal(size=(k, 2, 3)), rng.normal(size=(k, 2, 2))
    bd = np.zeros((2 * k, 2 * k))
    hc = np.zeros((2 * k, 3 + 2 * k))
    for i in range(k):
        bd[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = blocks[i]
        hc[2 * i : 2 * i + 2, :3] = h_pose[i]
        hc[2 * i : 2 * i + 2, 3 + 2 * i : 5 + 2 * i] = h_lm[i]
    np.testing.assert_array_equal(block_diag2(blocks), bd)
    np.testing.assert_array_equal(stacked_jacobian(h_pose, h_lm), hc)
    if k:
        np.testing.assert_array_equal(block_diag2(blocks), scipy.linalg.block_diag(*blocks))


def test_blocks2_pair_indices_symmetrise() -> None:
    rng = np.random.default_rng(3)
    p = rng.normal(size=(11, 11))
    first = np.array([3, 9, 5, 3])
    got = blocks2(p, first)
    for t, f in enumerate(first):
        np.testing.assert_array_equal(got[t], p[f : f + 2, f : f + 2])
    np.testing.assert_array_equal(pair_indices(first), [3, 4, 9, 10, 5, 6, 3, 4])
    assert blocks2(p, np.zeros(0, dtype=int)).shape == (0, 2, 2)
    stack = rng.normal(size=(4, 3, 3))
    np.testing.assert_array_equal(symmetrise(stack)[2], 0.5 * (stack[2] + stack[2].T))


def test_mahalanobis2_equals_a_solve_and_rejects_non_pd() -> None:
    rng = np.random.default_rng(4)
    cov = _spd(rng, 2, 30)
    nu = rng.normal(size=(5, 30, 2))  # broadcast against (30, 2, 2)
    got = mahalanobis2(nu, cov)
    assert got.shape == (5, 30)
    for a in range(5):
        for b in range(30):
            want = nu[a, b] @ np.linalg.solve(cov[b], nu[a, b])
            assert got[a, b] == pytest.approx(want, rel=1e-12)
    bad = np.array([[[1.0, 2.0], [2.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]])  # det -3 and 0
    assert np.all(np.isinf(mahalanobis2(np.ones((2, 2)), bad)))


def test_marginal_innovation_covariances_equal_dense_hph() -> None:
    rng = np.random.default_rng(5)
    ekf = _random_filter(rng, 9)
    slots = np.array([4, 0, 8])
    zhat, hp, hl = ekf.predict_measurements(slots)
    cols = 3 + 2 * slots
    p = ekf.P
    p_rl = np.stack((p[:3, cols], p[:3, cols + 1]), axis=-1).transpose(1, 0, 2)
    got = marginal_innovation_covariances(hp, hl, p[:3, :3], p_rl, blocks2(p, cols))
    for t, s in enumerate(slots):
        idx = ekf.state_indices([int(s)])
        h = np.hstack((hp[t], hl[t]))
        np.testing.assert_allclose(got[t], h @ p[np.ix_(idx, idx)] @ h.T, rtol=1e-12)
        np.testing.assert_array_equal(got[t], got[t].T)
    pred = predict_landmarks(ekf, None)
    np.testing.assert_array_equal(pred.zhat[slots], zhat)


# ---- the joint innovation and the trial update ------------------------------------------
def _observe(ekf: EkfSlam, rng: np.random.Generator, slots: list[int]):
    zhat, _, _ = ekf.predict_measurements(slots)
    z = zhat + rng.normal(scale=0.05, size=zhat.shape)
    return z, np.diag([0.04, 0.001])


def test_joint_innovation_is_the_one_the_update_uses() -> None:
    rng = np.random.default_rng(6)
    ekf = _random_filter(rng, 10)
    slots = [2, 7, 5]
    z, r = _observe(ekf, rng, slots)
    inn = ekf.joint_innovation(z, r, slots)
    zhat, hp, hl = ekf.observation.predict_batch(ekf.pose, ekf.landmarks[slots])
    np.testing.assert_array_equal(inn.idx, ekf.state_indices(slots))
    np.testing.assert_allclose(inn.nu, ekf.observation.residual(z, zhat).reshape(-1))
    h = stacked_jacobian(hp, hl)
    np.testing.assert_allclose(
        inn.S, h @ ekf.P[np.ix_(inn.idx, inn.idx)] @ h.T + np.kron(np.eye(3), r), rtol=1e-12
    )
    scan = Scan(z=z, noise_cov=r)
    pairs = [(0, 2), (1, 7), (2, 5)]
    nu, s = joint_innovation(ekf, scan, pairs)
    np.testing.assert_array_equal(nu, inn.nu)
    np.testing.assert_array_equal(s, inn.S)
    assert ekf.trial_update(z, r, slots).nis == pytest.approx(joint_nis(ekf, scan, pairs))
    empty = ekf.joint_innovation(np.zeros((0, 2)), r, [])
    assert empty.size == 0 and empty.S.shape == (0, 0)


@pytest.mark.parametrize("form", ["cholesky", "joseph"])
@pytest.mark.parametrize("model", [RangeBearingModel(), CartesianPointModel()], ids=["rb", "xy"])
def test_trial_update_equals_copy_and_update(form: str, model) -> None:
    rng = np.random.default_rng(7)
    ekf = _random_filter(rng, 12, form, model)
    slots = [3, 0, 7, 11]
    z, r = _observe(ekf, rng, slots)
    x0, p0, rev = ekf.x, ekf.P, ekf.revision
    x_copy, p_copy = ekf.x.copy(), ekf.P.copy()
    trial = ekf.trial_update(z, r, slots)
    other = ekf.copy()
    other.update(z, r, slots)
    np.testing.assert_allclose(trial.state(), other.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trial.covariance(), other.P, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trial.pose, other.pose, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trial.pose_cov, other.pose_cov, rtol=0, atol=1e-12)
    some = np.array([11, 4, 0])
    means, p_rl, p_ll = trial.landmark_posterior(some)
    for t, s in enumerate(some):
        np.testing.assert_allclose(means[t], other.landmark(int(s)), atol=1e-12)
        np.testing.assert_allclose(p_rl[t], other.P[:3, 3 + 2 * s : 5 + 2 * s], atol=1e-12)
        np.testing.assert_allclose(p_ll[t], other.landmark_cov(int(s)), atol=1e-12)
    # the filter was not touched: same arrays, same values, same revision
    assert ekf.x is x0 and ekf.P is p0 and ekf.revision == rev
    np.testing.assert_array_equal(ekf.x, x_copy)
    np.testing.assert_array_equal(ekf.P, p_copy)


def test_trial_update_linearised_at_a_corrected_pose() -> None:
    """``nu* = z - h(x*) - H*(x_hat - x*)``, ``K* = P H*' S*^-1``: the dense formula."""
    rng = np.random.default_rng(8)
    ekf = _random_filter(rng, 6)
    slots = [1, 4, 5]
    z, r = _observe(ekf, rng, slots)
    x_star = ekf.pose + np.array([0.4, -0.3, math.radians(8.0)])
    trial = ekf.trial_update(z, r, slots, linearisation_pose=x_star)
    zhat, hp, hl = ekf.observation.predict_batch(x_star, ekf.landmarks[slots])
    n = ekf.x.size
    h = np.zeros((6, n))
    for i, s in enumerate(slots):
        h[2 * i : 2 * i + 2, :3] = hp[i]
        h[2 * i : 2 * i + 2, 3 + 2 * s : 5 + 2 * s] = hl[i]
    d = ekf.pose - x_star
    nu = ekf.observation.residual(ekf.observation.residual(z, zhat), hp @ d).reshape(-1)
    s_mat = h @ ekf.P @ h.T + np.kron(np.eye(3), r)
    gain = ekf.P @ h.T @ np.linalg.inv(s_mat)
    np.testing.assert_allclose(trial.innovation.nu, nu, atol=1e-12)
    np.testing.assert_allclose(trial.innovation.S, s_mat, rtol=1e-12)
    np.testing.assert_allclose(trial.state(), ekf.x + gain @ nu, atol=1e-10)
    np.testing.assert_allclose(trial.covariance(), ekf.P - gain @ s_mat @ gain.T, atol=1e-10)
    assert trial.nis == pytest.approx(nu @ np.linalg.solve(s_mat, nu), rel=1e-10)


def test_trial_update_errors() -> None:
    rng = np.random.default_rng(9)
    ekf = _random_filter(rng, 4)
    z, r = _observe(ekf, rng, [0, 2])
    with pytest.raises(CovarianceError, match="not positive definite"):
        ekf.trial_update(z, -10.0 * np.eye(2), [0, 2])
    trial = ekf.trial_update(z, r, [0, 2])
    assert trial.nis >= 0.0
    ekf.predict(np.array([3.0, 0.1]), np.diag([0.09, 0.003]), 0.025)
    with pytest.raises(StaleTrialError):
        trial.state()
    with pytest.raises(StaleTrialError):
        trial.landmark_posterior(np.array([1]))
    fresh = ekf.trial_update(z, r, [0, 2])
    ekf.augment(np.array([[5.0, 0.1]]), r)
    with pytest.raises(StaleTrialError):
        _ = fresh.pose


def _reference_problem(q: np.ndarray, rtol: float = 1e-9) -> str | None:
    """The check spelled out with eigenvalues only (what the Cholesky shortcut must agree with)."""
    if not np.all(np.isfinite(q)):
        return "not finite"
    scale = max(1e-300, float(np.max(np.abs(q), initial=0.0)))
    if float(np.max(np.abs(q - q.T), initial=0.0)) > rtol * scale:
        return "not symmetric"
    w = float(np.linalg.eigvalsh(0.5 * (q + q.T))[0])
    return "not positive semi-definite" if w < -rtol * scale else None


def test_semidefinite_problem_agrees_with_the_eigenvalues() -> None:
    rng = np.random.default_rng(7)
    cases = [np.zeros((3, 3)), np.diag([1.0, 0.0, 2.0]), np.diag([1.0, -1e-12, 1.0]),
             np.diag([1.0, -1e-6, 1.0]), np.array([[1.0, 2.0], [0.0, 1.0]]),
             np.array([[np.nan, 0.0], [0.0, 1.0]]), np.array([[1.0, 1.0], [1.0, 1.0]])]
    for _ in range(300):
        n = int(rng.integers(1, 5))
        a = rng.normal(size=(n, n))
        rank = int(rng.integers(0, n + 1))
        v = rng.normal(size=(n, rank))
        cases += [a @ a.T, v @ v.T, 0.5 * (a + a.T), v @ v.T - 1e-3 * np.eye(n)]
    kinds = {None: 0, "not finite": 0, "not symmetric": 0, "not positive semi-definite": 0}
    for q in cases:
        got = semidefinite_problem(q)
        want = _reference_problem(q)
        assert (got or "").split(" (")[0] == (want or ""), q
        kinds[want] += 1
    assert min(kinds.values()) >= 1  # every outcome was exercised


_FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@st.composite
def _covariance_like_3x3(draw: st.DrawFn) -> np.ndarray:
    """3 x 3 matrices around the boundaries the check decides: low-rank PSD (an odometry
    covariance has rank 2), slightly indefinite, slightly asymmetric, zeros, NaN and inf."""
    v = np.array(draw(st.lists(_FINITE, min_size=9, max_size=9))).reshape(3, 3)
    kind = draw(st.sampled_from(["rank", "shift", "asym", "raw", "special", "tiny"]))
    if kind == "rank":
        r = draw(st.integers(0, 3))
        q = v[:, :r] @ v[:, :r].T
    elif kind == "shift":
        q = v @ v.T - draw(st.floats(-1e-6, 1e-6)) * max(1.0, float(np.abs(v).max())) ** 2 \
            * np.eye(3)
    elif kind == "asym":
        q = v @ v.T
        i, j = draw(st.sampled_from([(0, 1), (0, 2), (1, 2), (1, 0), (2, 0), (2, 1)]))
        q[i, j] += draw(st.floats(-1e-6, 1e-6)) * max(1.0, float(np.abs(q).max()))
    elif kind == "special":
        q = v @ v.T
        i, j = draw(st.integers(0, 2)), draw(st.integers(0, 2))
        q[i, j] = draw(st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e308]))
    elif kind == "tiny":
        q = v @ v.T * 1e-300
    else:
        q = v
    return np.asarray(q, dtype=float)


@settings(max_examples=600, deadline=None)
@given(_covariance_like_3x3())
def test_semidefinite_problem3_equals_the_general_check(q: np.ndarray) -> None:
    assert semidefinite_problem3(q) == semidefinite_problem(q)
    assert semidefinite_problem3(q, 1e-6) == semidefinite_problem(q, 1e-6)


def test_semidefinite_problem3_decides_the_odometry_cases_itself(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The common case never reaches numpy; the others reach the general check."""
    import slam.linalg as linalg

    calls: list[np.ndarray] = []
    general = linalg.semidefinite_problem
    monkeypatch.setattr(linalg, "semidefinite_problem",
                        lambda q, rtol=1e-9: calls.append(q) or general(q, rtol))
    v = np.array([[1e-2, 0.0], [0.0, 1e-2], [3e-3, 1e-3]])  # rank 2, as odometry's
    assert linalg.semidefinite_problem3(v @ v.T) is None
    assert linalg.semidefinite_problem3(np.diag([1e-4, 2e-4, 1e-5])) is None
    assert linalg.semidefinite_problem3(np.array([[1.0, 0.5, 0], [0.4, 1, 0], [0, 0, 1]])) == (
        "not symmetric")
    assert calls == []
    assert linalg.semidefinite_problem3(np.diag([1.0, -1e-3, 1.0])).startswith(
        "not positive semi-definite")
    assert linalg.semidefinite_problem3(np.diag([1.0, math.nan, 1.0])) == "not finite"
    assert linalg.semidefinite_problem3(np.zeros((3, 3))) is None
    assert linalg.semidefinite_problem3(np.eye(2)) is None
    assert len(calls) == 4


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 8), st.integers(0, 40), st.integers(0, 2**32 - 1),
       st.sampled_from(["pd", "singular", "nan", "fortran", "list"]))
def test_whitened_gain_is_scipys_bit_for_bit(k: int, n: int, seed: int, kind: str) -> None:
    """The direct LAPACK path gives the bytes scipy.linalg gives (the same calls), and the
    same errors: CovarianceError for a non positive definite S, scipy's for the rest."""
    from slam.linalg import _whitened_gain_scipy, whitened_gain

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(k, k))
    s: object = a @ a.T + (0.0 if kind == "singular" and k > 1 else 0.1) * np.eye(k)
    if kind == "singular" and k > 1:
        s = a[:, :1] @ a[:, :1].T  # rank 1
    pht: object = rng.normal(size=(n, k))
    nu = rng.normal(size=k)
    if kind == "nan":
        nu[0] = math.nan
    if kind == "fortran":
        s = np.asfortranarray(s)
    if kind == "list":
        pht = np.asarray(pht).tolist()
    try:
        want = _whitened_gain_scipy(s, pht, nu, "not pd")  # type: ignore[arg-type]
    except Exception as exc:
        with pytest.raises(type(exc)):
            whitened_gain(s, pht, nu, "not pd")  # type: ignore[arg-type]
        return
    got = whitened_gain(s, pht, nu, "not pd")  # type: ignore[arg-type]
    for x, y in zip(got, want, strict=True):
        assert x.shape == y.shape and x.strides == y.strides and x.tobytes() == y.tobytes()


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 10), st.integers(0, 2**32 - 1),
       st.sampled_from(["pd", "singular", "indefinite", "nan", "list"]))
def test_inverse_quadratic_form_is_scipys_cho_solve_bit_for_bit(
        k: int, seed: int, kind: str) -> None:
    from slam.linalg import inverse_quadratic_form

    def reference(s: object, nu: object) -> float:
        try:
            factor = scipy.linalg.cho_factor(s, lower=True)
        except np.linalg.LinAlgError:
            return math.inf
        return float(np.asarray(nu) @ scipy.linalg.cho_solve(factor, nu))

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(k, k))
    s: object = {"pd": a @ a.T + 0.1 * np.eye(k), "singular": a[:, :1] @ a[:, :1].T,
                 "indefinite": 0.5 * (a + a.T), "nan": a @ a.T, "list": a @ a.T}[kind]
    nu: object = rng.normal(size=k)
    if kind == "nan":
        np.asarray(s)[0, 0] = math.nan
    if kind == "list":
        s = np.asarray(s).tolist()
    try:
        want = reference(s, nu)
    except Exception as exc:
        with pytest.raises(type(exc)):
            inverse_quadratic_form(s, nu)  # type: ignore[arg-type]
        return
    got = inverse_quadratic_form(s, nu)  # type: ignore[arg-type]
    assert got == want or (math.isnan(got) and math.isnan(want))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 12), st.lists(st.integers(0, 11), max_size=8),
       st.lists(st.integers(0, 11), max_size=8), st.sampled_from(["array", "list", "mask"]))
def test_submatrix_is_np_ix_s_gather(n: int, rows: list[int], cols: list[int],
                                     kind: str) -> None:
    from slam.linalg import submatrix

    a = np.arange(float(n * n)).reshape(n, n)
    r, c = [i % n for i in rows], [j % n for j in cols]
    args: tuple[object, object] = (np.array(r, dtype=np.intp), np.array(c, dtype=np.intp))
    if kind == "list":
        args = (r, c)
    elif kind == "mask":
        args = (np.isin(np.arange(n), r), np.isin(np.arange(n), c))
    want = a[np.ix_(*args)]
    got = submatrix(a, *args)
    assert got.shape == want.shape and got.dtype == want.dtype
    assert got.tobytes() == want.tobytes() and got.strides == want.strides
