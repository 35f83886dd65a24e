"""The local Dask cluster of ``hil eval paper --workers N`` and ``hil batch --workers N``: one
single-threaded worker process per core asked for.

Two of Dask's worker defaults are changed, because they slowed the experiment's tasks
(measured: docs/results.md, "Budget"):

- ``MALLOC_TRIM_THRESHOLD_=65536``, which Dask puts in a worker's environment so that freed
  memory goes back to the system at once: a filter's update frees and allocates covariance-sized
  temporaries (5 MB at 400 landmarks) hundreds of times per run, and each came back as fresh
  pages (page faults). A task of the experiment took 19-26 % more CPU time with it (one task,
  in one process, with and without the variable). Not set here: glibc's default applies, as in
  the ``hil`` process itself.
- the statistical profiler (``distributed.worker.profile.enabled``), a thread that samples the
  running task's stack every 10 ms under the GIL.

A user's own ``--scheduler`` keeps its workers' configuration.
"""

from __future__ import annotations

from typing import Any

#: the Dask configuration the local workers start with (passed to them by their nannies)
WORKER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    # None: not set in the worker's environment (glibc's default then applies, as in `hil`)
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


def local_cluster(workers: int, *, silence_logs: int) -> Any:
    """A ``distributed.LocalCluster`` of ``workers`` processes with one thread each, its
    dashboard on a free port."""
    import dask
    from distributed import LocalCluster

    with dask.config.set(WORKER_CONFIG):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=silence_logs)
