"""slam.ekf.block_nis (each pairing's NIS under its 2 x 2 block of S, in plain floats for a
scan's few pairings) against the array code it replaced (the reference below, the code of
a9d3323's UpdateInnovation.pair_nis): the same bytes, NaN, inf and signed zeros included."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from slam.ekf import UpdateInnovation, block_nis
from slam.linalg import mahalanobis2


def reference(nu: np.ndarray, s: np.ndarray) -> np.ndarray:
    k = nu.shape[0] // 2
    blocks = s.reshape(k, 2, k, 2)[np.arange(k), :, np.arange(k), :]
    return mahalanobis2(nu.reshape(k, 2), blocks)


_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e3, 1e3),
    st.sampled_from([0.0, -0.0, 1.0, 1e-300, 1e300]),
)


@settings(max_examples=500, deadline=None)
@given(st.integers(1, 10).flatmap(lambda k: st.tuples(
    st.lists(_values, min_size=2 * k, max_size=2 * k),
    st.lists(_values, min_size=4 * k * k, max_size=4 * k * k))))
def test_block_nis_is_the_array_codes_bytes(data: tuple[list[float], list[float]]) -> None:
    nu_list, s_list = data
    k = len(nu_list) // 2
    nu, s = np.array(nu_list), np.array(s_list).reshape(2 * k, 2 * k)
    with np.errstate(all="ignore"):
        want = reference(nu, s)
        got = block_nis(nu, s)
    assert got.dtype == want.dtype and got.shape == want.shape == (k,)
    assert got.tobytes() == want.tobytes()


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 8), st.integers(0, 2**32 - 1))
def test_block_nis_of_real_covariances(k: int, seed: int) -> None:
    """Random positive definite S (an update's) and innovations: bit for bit."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2 * k, 2 * k))
    s = a @ a.T + 0.1 * np.eye(2 * k)
    s = 0.5 * (s + s.T)
    nu = rng.normal(scale=rng.uniform(0.01, 10.0), size=2 * k)
    assert block_nis(nu, s).tobytes() == reference(nu, s).tobytes()
    inn = UpdateInnovation(nu=nu, S=s, nis=0.0)
    assert inn.pair_nis().tobytes() == reference(nu, s).tobytes()
    assert inn.pair_nis() is not inn.pair_nis()  # a fresh copy each call


def test_large_and_non_float_inputs_take_the_array_path() -> None:
    k = 9  # above the plain-float limit
    s = np.eye(2 * k) * 2.0
    nu = np.arange(2 * k, dtype=float)
    assert block_nis(nu, s).tobytes() == reference(nu, s).tobytes()
    s32, nu32 = s[:4, :4].astype(np.float32), nu[:4].astype(np.float32)
    assert block_nis(nu32, s32).tobytes() == reference(nu32, s32).tobytes()
    assert block_nis(np.zeros(0), np.zeros((0, 0))).shape == (0,)
