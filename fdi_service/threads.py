"""One thread of numpy's BLAS per process, for the command line (imported before numpy).

The monitor's arrays are small (9 to 14 states): OpenBLAS's threads gain nothing on them and
cost CPU, most of all where processes already share the cores (fleet workers, the Monte Carlo).
Measured on 200 fleet logs on 2 cores: one worker 79.5 s with one thread against 89.8 s with
OpenBLAS's default; the Monte Carlo the same either way. A value the operator set is kept.
"""

from __future__ import annotations

import os

SINGLE_THREADED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def single_threaded_defaults() -> None:
    for key, value in SINGLE_THREADED.items():
        os.environ.setdefault(key, value)
