"""SLAM tests run BLAS on one thread: the filter's matrices are small, and on a shared 2-core
machine OpenBLAS threads waiting on each other make a run many times slower."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="session")
def _one_blas_thread() -> Iterator[None]:
    with threadpool_limits(limits=1, user_api="blas"):
        yield
