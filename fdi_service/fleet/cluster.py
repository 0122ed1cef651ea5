"""Dask settings for a fleet run: whole-log tasks need none of Dask's fine-grained housekeeping.

Measured on an idle 2-worker LocalCluster (docs/figures.md, "Screening a fleet's logs"), Dask's
periodic callbacks burn about 10 % of one core (driver 4 %, workers 6 %) with nothing to do; on
a 2-core machine that is taken from the replays. With :data:`QUIET` it is about 1 %. The
settings apply where the Dask servers run, not in the client: :func:`local_cluster` sets them
for a cluster on this machine; for a remote cluster the operator exports :func:`environment`
(``python -m fdi_service.fleet.cluster`` prints it) before starting ``dask scheduler`` and
``dask worker``.
"""

from __future__ import annotations

from typing import Any

QUIET: dict[str, Any] = {
    # every server's event-loop watchdog runs at 50 Hz; it only warns about blocked loops
    "distributed.admin.tick.interval": "1s",
    # the stack sampler behind the dashboard's profile: every 10 ms, inside each worker
    "distributed.worker.profile.enabled": False,
    # the dashboard's CPU / memory / network history
    "distributed.admin.system-monitor.interval": "10s",
    # the memory limits still hold, checked once a second instead of ten times
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.memory-monitor-interval": "1s",
    # tasks are whole logs sent largest first: nothing is gained by moving them between workers
    "distributed.scheduler.work-stealing": False,
}


def environment(settings: dict[str, Any] = QUIET) -> dict[str, str]:
    """The settings as the DASK_* environment variables Dask reads at start."""
    return {
        "DASK_" + key.upper().replace(".", "__").replace("-", "_"): str(value)
        for key, value in settings.items()
    }


def local_cluster(workers: int, settings: dict[str, Any] = QUIET) -> Any:
    """A LocalCluster of ``workers`` single-threaded worker processes on 127.0.0.1."""
    import dask
    from distributed import LocalCluster

    with dask.config.set(settings):  # the worker processes are given the config at spawn
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            timeout=60,
        )


if __name__ == "__main__":
    for name, value in environment().items():
        print(f"{name}={value}")
