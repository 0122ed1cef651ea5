"""Chi-square and normal tail functions from scipy.special.

scipy.stats would give the same numbers, but importing it slows every start of the service
and of each replay, and holds about 23 MB of the daemon's memory; the special functions it
wraps import in a fraction of that.
"""

from __future__ import annotations

import numpy as np
from scipy.special import gammaincc, gammainccinv, log_ndtr, ndtr, ndtri


def chi2_isf(probability, dof):
    """x with P(chi2(dof) > x) = probability (the threshold of eq. 19)."""
    return 2.0 * gammainccinv(np.asarray(dof) / 2.0, probability)


def chi2_logsf(x, dof):
    """log P(chi2(dof) > x); -inf where it underflows (callers handle the far tail)."""
    with np.errstate(divide="ignore"):
        return np.log(gammaincc(np.asarray(dof) / 2.0, np.asarray(x) / 2.0))


def normal_logsf(x):
    """log P(N(0, 1) > x), accurate far in the tail."""
    return log_ndtr(-np.asarray(x))


class StandardNormal:
    """The tails of N(0, 1) that callers take from ``scipy.stats.norm``, computed as it computes
    them (``sf(x) = ndtr(-x)``, ``isf(q) = -ndtri(q)``) without importing scipy.stats."""

    @staticmethod
    def sf(x):
        """P(N(0, 1) > x)."""
        return ndtr(-np.asarray(x, dtype=float))

    @staticmethod
    def isf(q):
        """x with P(N(0, 1) > x) = q (NaN outside [0, 1], +-inf at its ends)."""
        return -ndtri(np.asarray(q, dtype=float))


norm = StandardNormal()
