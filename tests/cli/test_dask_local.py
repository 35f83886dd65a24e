"""The local cluster of ``--workers N``: single-threaded worker processes whose statistical
profiler is off (hil.dask_local)."""

from __future__ import annotations

from typing import Any

import dask
from distributed import Client

from hil.dask_local import local_cluster


def test_local_workers_run_one_thread_without_the_profiler() -> None:
    def _worker_settings(dask_worker: Any) -> tuple[bool, int]:
        # defined here: pickled by value (the workers cannot import the tests)
        import dask

        return (bool(dask.config.get("distributed.worker.profile.enabled")),
                dask_worker.state.nthreads)

    assert dask.config.get("distributed.worker.profile.enabled") is True  # the default here
    with local_cluster(2, silence_logs=50) as cluster, Client(cluster) as client:
        settings = client.run(_worker_settings)
    assert len(settings) == 2
    assert all(v == (False, 1) for v in settings.values())
    assert dask.config.get("distributed.worker.profile.enabled") is True  # left as it was
