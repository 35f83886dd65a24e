"""slam.linalg.mahalanobis2's plain-float path (up to 12 distances of float64 arrays of one
shape) against the array code of a9d3323 (the reference below): the same bytes, NaN, inf,
signed zeros and non-positive-definite covariances included; other inputs take the arrays."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from slam.linalg import mahalanobis2


def reference(nu: np.ndarray, cov: np.ndarray) -> np.ndarray:
    a, b, c, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 0], cov[..., 1, 1]
    det = a * d - b * c
    n0, n1 = nu[..., 0], nu[..., 1]
    num = d * n0**2 - (b + c) * n0 * n1 + a * n1**2
    out = np.full(num.shape, np.inf)
    np.divide(num, det, out=out, where=det > 0.0)
    return out


_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e3, 1e3),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e-300, 1e300]),
)
_shapes = st.sampled_from([(), (0,), (1,), (3,), (12,), (13,), (2, 3), (3, 4), (4, 4), (1, 1, 5)])


@settings(max_examples=600, deadline=None)
@given(_shapes.flatmap(lambda shape: st.tuples(
    st.just(shape),
    st.lists(_values, min_size=2 * int(np.prod(shape)), max_size=2 * int(np.prod(shape))),
    st.lists(_values, min_size=4 * int(np.prod(shape)), max_size=4 * int(np.prod(shape))))))
def test_the_plain_float_path_gives_the_array_codes_bytes(data) -> None:
    shape, nu_list, cov_list = data
    nu = np.array(nu_list, dtype=float).reshape(shape + (2,))
    cov = np.array(cov_list, dtype=float).reshape(shape + (2, 2))
    with np.errstate(all="ignore"):
        want, got = reference(nu, cov), mahalanobis2(nu, cov)
    assert got.shape == want.shape and got.dtype == want.dtype
    assert got.tobytes() == want.tobytes()


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12))
def test_covariances_of_real_scans(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 2, 2))
    cov = a @ a.transpose(0, 2, 1) + rng.uniform(0.0, 0.1) * np.eye(2)
    nu = rng.normal(scale=rng.uniform(0.01, 10.0), size=(n, 2))
    assert mahalanobis2(nu, cov).tobytes() == reference(nu, cov).tobytes()
    # views and transposed (non-contiguous) inputs
    big = rng.normal(size=(2, n, 2))
    assert mahalanobis2(big[1], cov.transpose(0, 2, 1)).tobytes() == reference(
        big[1], cov.transpose(0, 2, 1)).tobytes()


def test_broadcast_and_other_dtypes_take_the_array_path() -> None:
    nu = np.array([[1.0, 2.0], [3.0, -1.0]])
    cov = np.array([[2.0, 0.5], [0.5, 1.0]])  # one covariance for both: broadcast
    assert mahalanobis2(nu, cov).tobytes() == reference(nu, cov).tobytes()
    nu32, cov32 = nu.astype(np.float32), np.broadcast_to(cov, (2, 2, 2)).astype(np.float32)
    got = mahalanobis2(nu32, cov32)
    assert got.dtype == reference(nu32, cov32).dtype
    assert got.tobytes() == reference(nu32, cov32).tobytes()
    # worked example: diag(4, 1), nu (2, 1): 4/4 + 1/1 = 2; a singular covariance: inf
    assert mahalanobis2(np.array([[2.0, 1.0]]), np.array([[[4.0, 0.0], [0.0, 1.0]]])).tolist() \
        == [2.0]
    assert mahalanobis2(np.array([[2.0, 1.0]]), np.zeros((1, 2, 2))).tolist() == [np.inf]
