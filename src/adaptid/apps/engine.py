"""The distributed engine of fleets and studies: dask.distributed when installed.

``dask_client`` gives a Client of an existing cluster (a scheduler's address) or of a new
LocalCluster: one worker process per core, one thread each (the fits are single-threaded C
and NumPy; the workers' nannies also set OPENBLAS_NUM_THREADS=1). Its workers start without
the nanny's MALLOC_TRIM_THRESHOLD_ = 65536 (WORKER_CONFIG): with it glibc maps and unmaps
every array above 64 KiB afresh, and a fit of a 10,001-sample record took about twice as
long in a worker as beside it (time one with MALLOC_TRIM_THRESHOLD_=65536 in the
environment and without). Workers of an existing cluster
get the same with DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON__MALLOC_TRIM_THRESHOLD_=None in
the environment of `dask worker` (docs/fleet.md). Dask is the optional extra
``adaptid[fleet]``; without it fleets run on local processes and studies on local threads.
"""

from __future__ import annotations

import contextlib
import os

from ..errors import ConfigError

INSTALL = "pip install 'adaptid[fleet]' (dask[distributed])"
WORKER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,  # glibc's own, dynamic thresholds (above)
    "distributed.worker.profile.enabled": False,  # its stack sampling every 10 ms takes the fit's thread's GIL
}


def have_dask() -> bool:
    """dask.distributed can be imported."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def dask_client(scheduler: str | None, workers: int | None):
    """(client, cluster): a Client of the scheduler at ``scheduler``, or of a new LocalCluster of
    ``workers`` (default: the cores) single-threaded worker processes; cluster is None for an
    existing one. Close both when done (client first)."""
    import logging

    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(f"the Dask engine needs Dask: {INSTALL}") from None
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    import dask

    with dask.config.set(WORKER_CONFIG):  # read by the nannies as they start their workers
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


@contextlib.contextmanager
def dask_session(client=None, scheduler: str | None = None, workers: int | None = None):
    """The ``client`` given (left open), or one of dask_client(scheduler, workers), closed with
    its cluster when the body ends."""
    if client is not None:
        yield client
        return
    client, cluster = dask_client(scheduler, workers)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_count(client) -> int:
    """Workers the client's scheduler has now (at least 1)."""
    return max(len(client.scheduler_info().get("workers", {})), 1)


__all__ = ["INSTALL", "WORKER_CONFIG", "dask_client", "dask_session", "have_dask", "worker_count"]
