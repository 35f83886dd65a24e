"""The local Dask cluster of ``hil eval paper --workers N`` and ``hil batch --workers N``: one
single-threaded worker process per core asked for.

The workers' statistical profiler (``distributed.worker.profile.enabled``: a thread sampling the
running task's stack every 10 ms) is off: nothing here reads its profiles. Dask's other worker
defaults are kept, ``MALLOC_TRIM_THRESHOLD_=65536`` included: without it one experiment task in
one process took 19-26 % less CPU, but the whole 50-run experiment on two workers did not get
faster (docs/results.md, "Budget"), so Dask's memory trimming for long-running workers stays.
A user's own ``--scheduler`` keeps its workers' configuration.
"""

from __future__ import annotations

import logging
from typing import Any

#: the Dask configuration the local workers start with (passed to them by their nannies)
WORKER_CONFIG: dict[str, Any] = {"distributed.worker.profile.enabled": False}


class LocalClusterError(RuntimeError):
    """The local worker processes could not start (e.g. no POSIX semaphores for this user,
    a full ``/dev/shm``, a process limit): the callers run in their own process instead."""


#: what a failing start is reported as, in one line
FALLBACK = "running in this process instead (as --workers 0)"


def local_cluster(workers: int, *, silence_logs: int) -> Any:
    """A ``distributed.LocalCluster`` of ``workers`` processes with one thread each, its
    dashboard on a free port. :class:`LocalClusterError` (with the first reason found) when
    it cannot start; the nannies' tracebacks of that start are logged only with ``-v``."""
    import dask
    from distributed import LocalCluster

    dlog = logging.getLogger("distributed")
    level = dlog.level
    if not dlog.isEnabledFor(logging.INFO):
        dlog.setLevel(logging.CRITICAL)
    try:
        with dask.config.set(WORKER_CONFIG):
            return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                dashboard_address=":0", silence_logs=silence_logs)
    except Exception as exc:  # distributed wraps a nanny's failure in RuntimeError
        cause: BaseException = exc
        while cause.__cause__ is not None or cause.__context__ is not None:
            cause = cause.__cause__ or cause.__context__  # type: ignore[assignment]
        reason = str(cause) or type(cause).__name__
        raise LocalClusterError(f"cannot start {workers} local Dask worker process(es) "
                                f"({reason})") from exc
    finally:
        dlog.setLevel(level)
