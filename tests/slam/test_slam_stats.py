"""slam.stats against the libraries it stands in for: scipy.stats' chi2 and gamma quantiles
(bit for bit) and filterpy's NEES (to rounding), and the import it saves."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from filterpy.stats import NEES
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2, gamma

from slam.stats import chi2_ppf, gamma_ppf, nees

probability = st.floats(0.0, 1.0, allow_nan=False)


@given(probability, st.integers(1, 400))
@settings(max_examples=300, deadline=None)
def test_chi2_ppf_is_scipy_bit_for_bit(p: float, dof: int) -> None:
    expected = chi2.ppf(p, dof)
    assert np.array_equal(chi2_ppf(p, dof), expected, equal_nan=True)


@given(probability, st.floats(0.05, 500.0), st.floats(0.01, 100.0))
@settings(max_examples=300, deadline=None)
def test_gamma_ppf_is_scipy_bit_for_bit(q: float, shape: float, scale: float) -> None:
    expected = gamma.ppf(q, shape, scale=scale)
    assert np.array_equal(gamma_ppf(q, shape, scale), expected, equal_nan=True)


def test_quantiles_broadcast_and_give_nan_outside_the_domain() -> None:
    dof = np.array([1, 2, 3, 150])
    assert np.array_equal(chi2_ppf(0.975, dof), chi2.ppf(0.975, dof))
    assert np.array_equal(chi2_ppf([0.025, 0.975], 150), chi2.ppf([0.025, 0.975], 150))
    assert float(chi2_ppf(0.99, 2)) == pytest.approx(9.2103404, abs=1e-7)
    for p, k in ((-0.1, 2), (1.5, 2), (0.5, 0), (0.5, -1)):
        assert np.isnan(chi2_ppf(p, k)) and np.isnan(chi2.ppf(p, k))
    with np.errstate(invalid="ignore"):
        for q, a, s in ((0.5, 0.0, 1.0), (0.5, 1.0, 0.0), (2.0, 1.0, 1.0)):
            assert np.isnan(gamma_ppf(q, a, s)) and np.isnan(gamma.ppf(q, a, scale=s))


@pytest.mark.parametrize("n", [2, 3, 5])
def test_nees_equals_filterpy(n: int) -> None:
    rng = np.random.default_rng(n)
    a = rng.normal(size=(400, n, n))
    covs = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(n)
    errors = rng.normal(size=(400, n))
    expected = np.asarray(NEES(errors, np.zeros_like(errors), covs))
    np.testing.assert_allclose(nees(errors, covs), expected, rtol=1e-12, atol=0)
    assert nees(np.zeros((0, n)), np.zeros((0, n, n))).shape == (0,)


def test_nees_of_a_known_case() -> None:
    covs = np.array([np.diag([4.0, 1.0, 0.25])])
    assert nees(np.array([[2.0, 1.0, 0.5]]), covs)[0] == pytest.approx(3.0, abs=1e-15)


def test_the_replay_path_does_not_import_scipy_stats() -> None:
    code = ("import sys, hil.pipeline.slam_stage, hil.pipeline.stages, slam.evaluation; "
            "print(sorted(m for m in sys.modules if m.startswith(('scipy.stats', 'filterpy'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
