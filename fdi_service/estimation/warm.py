"""Compile every kernel into the numba cache, so the daemon's first start does not.

    python -m fdi_service.estimation.warm

Run at install time (deploy/install-onboard.sh, deploy/setup-venv.sh) as, or with the cache
directory of, the user the service runs as: the systemd unit points NUMBA_CACHE_DIR at its
CacheDirectory (/var/cache/fdi-service/numba). Without NUMBA_CACHE_DIR the cache goes to the
user's cache directory (``kernels.cache_dir``), never beside a read-only install. Building a
supervisor compiles (or loads) its kernels: their types do not depend on the configuration,
but do on the number of runs (the history rings, stored slot by slot, are C-contiguous for one
run only), so one is built for the daemon's single run and one for a Monte Carlo batch;
replaying a few seconds of a simulator .tlog compiles the fast log path's (fdi_service.ingest);
the Monte Carlo's plain OKF (``plain_okf``) is compiled on two steps of zeros.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from fdi_service.estimation import kernel_cache, kernels


def warm(airframe: str = "zagi") -> float:
    """Compile or load every kernel; returns the seconds it took."""
    from fdi_service.estimation.supervisor import BatchSupervisor
    from fdi_service.model import load_model

    started = time.perf_counter()
    os.environ[kernel_cache.ENVIRONMENT] = "compiled"  # the log path too, whatever [kernels] says
    model = load_model(airframe)
    BatchSupervisor(model)  # the daemon, replay
    BatchSupervisor(model, runs=2)  # evaluate's batches
    warm_plain_okf(model)
    warm_log_path()
    return time.perf_counter() - started


def warm_plain_okf(model) -> None:
    """Two steps of one run of the plain OKF (``evaluate``'s yardstick for the RMSE)."""
    from fdi_service.estimation.plain_okf import plain_okf_estimates

    z, u = np.zeros((2, 1, model.n_measurements)), np.zeros((2, 1, model.n_inputs))
    plain_okf_estimates(z, u, model.A, model.B, model.H, model.R, model.process_noise)


def warm_log_path() -> None:
    """A 3 s simulator flight written as a .tlog and replayed by the batch route."""
    from fdi_service.replay import replay_log
    from sim_bridge.cli import main as sim_main

    with tempfile.TemporaryDirectory() as folder:
        tlog = Path(folder) / "warm.tlog"
        sim_main(
            ["run", "--fast", "--udp", "off", "--quiet", "--duration", "3", "--tlog", str(tlog)]
        )
        replay_log(tlog)


def main() -> int:
    seconds = warm()
    kernel_cache.mark_ready()  # a run under [kernels] "auto" takes them from now on
    print(f"numba cache {kernels.cache_dir()} ready ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
