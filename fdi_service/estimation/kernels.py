"""Compiled per-step kernels (numba ``njit``), each the twin of a numpy reference it is tested
against (``tests/unit/test_estimation_kernels.py``, random models, 1e-9).

Compiled code is cached on disk so only the first start pays for compilation. numba's default
cache sits next to this file, which a read-only install (a system package, a container image)
cannot write; unless NUMBA_CACHE_DIR is set, the cache goes to the user's cache directory
instead ($XDG_CACHE_HOME/fdi-service/numba, else ~/.cache/fdi-service/numba). ``warm()``
compiles the kernels of this module; ``python -m fdi_service.commands.warm`` compiles every
kernel of the supervisor, for an install step (deploy/install-onboard.sh, deploy/setup-venv.sh).
"""

from __future__ import annotations

from fdi_service.estimation.kernel_cache import set_numba_environment

set_numba_environment()  # before numba is imported: it reads its settings then

import numpy as np  # noqa: E402 -- after numba's settings
from numba import njit  # noqa: E402

# sums of products may be reassociated (vectorised) and fused; NaN and inf keep their meaning
SUMS = {"reassoc", "contract"}


def kernel(fastmath: set[str] | bool = False, inline: bool = False):
    """``njit`` as every estimation kernel is compiled: cached on disk, and with numpy's error
    model, so that a division by zero gives inf or NaN as the numpy reference does, instead of
    a check before every division for a Python exception (measured: the Monte Carlo's
    supervisor 4 % faster, every run of ``evaluate --runs 1000 --seed 0`` the same).

    ``inline``: a kernel called from other kernels is typed into each of them instead of being
    compiled as a function of its own (which numba would then link into every caller and
    optimise again with it). Only for kernels without fastmath flags called from kernels
    without them, so the arithmetic is compiled under the same flags either way."""
    return njit(
        cache=True, error_model="numpy", fastmath=fastmath, inline="always" if inline else "never"
    )


@kernel()
def glr_step(correlation, age, whitened, signature, inverse_information):
    """One step of the Willsky-Jones bias GLR for R runs, in place (see ``glr.BiasGLR``).

    correlation (R, Hyp, L): c_a of each hypothesis and onset age a + 1, shifted one age and
    added the projection G(a)^T S^-1 Delta(j) of this step's whitened innovation (R, N) on the
    signature, stored channel by channel (N, Hyp * L); age (R,) steps since the last reset,
    incremented. Returns per run
    the largest c_a^2 / d_a over the onsets since the reset, its hypothesis and its onset age
    (ties go to the first in hypothesis-major order, as numpy's argmax).
    """
    runs, hypotheses, length = correlation.shape
    work = np.empty(hypotheses * length)
    best_stat = np.empty(runs)
    best_hypothesis = np.empty(runs, dtype=np.int64)
    best_onset = np.empty(runs, dtype=np.int64)
    for r in range(runs):
        age[r] += 1
        best_stat[r], best_hypothesis[r], best_onset[r] = glr_run(
            correlation[r], age[r], whitened[r], signature, inverse_information, work
        )
    return best_stat, best_hypothesis, best_onset


@kernel()
def glr_run(correlation, age, whitened, signature, inverse_information, work):
    """``glr_step`` for one run whose age is already incremented: (statistic, hypothesis,
    onset age) of the largest c_a^2 / d_a. ``work`` (Hyp * L) is scratch space."""
    hypotheses, length = correlation.shape
    rows = hypotheses * length
    # the projections G(a)^T S^-1 Delta, channel by channel over every row (contiguous): each
    # row's sum runs in the same order as a row-by-row dot product (the same numbers)
    w = whitened[0]
    for row in range(rows):
        work[row] = w * signature[0, row]
    for i in range(1, whitened.shape[0]):
        w = whitened[i]
        for row in range(rows):
            work[row] += w * signature[i, row]
    # c_a += projection, one age older (oldest first: c[a - 1] is still last step's); then
    # the statistic replaces the projection, 0 for onsets before the reset
    valid = min(age, length)
    for h in range(hypotheses):
        first = h * length
        for a in range(length - 1, 0, -1):
            correlation[h, a] = correlation[h, a - 1] + work[first + a]
        correlation[h, 0] = work[first]
        for a in range(valid):
            c = correlation[h, a]
            work[first + a] = c * c * inverse_information[h, a]
        for a in range(valid, length):
            work[first + a] = 0.0
    best, best_index = -1.0, 0  # the first of equal maxima (numpy's argmax); NaN never wins
    for row in range(rows):
        if work[row] > best:
            best, best_index = work[row], row
    return best, best_index // length, best_index % length + 1


def warm() -> None:
    """Compile (or load from the cache) every kernel once."""
    age = np.zeros(1, dtype=np.int64)
    glr_step(np.zeros((1, 1, 2)), age, np.zeros((1, 1)), np.zeros((1, 2)), np.ones((1, 2)))
