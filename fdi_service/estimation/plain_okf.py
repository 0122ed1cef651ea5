"""The plain OKF over recorded flights, compiled: the Monte Carlo's yardstick for the RMSE
(``montecarlo.nominal_filter_estimates`` is its numpy reference, tested at 1e-9).

No detection and no switch: eqs. 1-5 with the full covariance update in Joseph form, from
x(0/0) = 0, P = I, the first measurement applied without a prediction. P and the gain do not
depend on the data, only on which channels were present at each step: every run that has had
all its channels so far shares one covariance, computed once a step; a run leaves that group
at its first missing channel and carries its own covariance from then on. The numbers are the
ones each run would get alone (to rounding).
"""

from __future__ import annotations

import numpy as np

from fdi_service.estimation.kernels import kernel
from fdi_service.estimation.step_kernels import (
    _matvec,
    copy_matrix,
    copy_vector,
    correct,
    gain_and_covariance,
    masked_rows,
    predict_covariance,
)


@kernel()
def plain_okf(measurement, command, A, B, H, R, D, estimates):
    """The OKF of every run over every step, x(j/j) into ``estimates`` (steps, runs, n).

    measurement (steps, runs, N), NaN or inf where a channel is missing; command (steps, runs,
    p), u(j - 1) propagating step j. A run with a missing channel uses the rows present only
    (a zero row in H, an identity block in R, ``step_kernels.masked_rows``).
    """
    steps, runs, N = measurement.shape
    n = A.shape[0]
    x = np.zeros((runs, n))
    x_prior, Bu = np.empty(n), np.empty(n)
    shared_P, prior_P = np.eye(n), np.empty((n, n))
    shared_gain, own_gain = np.empty((n, N)), np.empty((n, N))
    own = np.zeros(runs, dtype=np.bool_)
    own_P = np.empty((runs, n, n))
    mask, zm, innovation = np.empty(N, dtype=np.bool_), np.empty(N), np.empty(N)
    Hm, Rm = np.empty((N, H.shape[1])), np.empty((N, N))
    for j in range(steps):
        shared_left = False
        for r in range(runs):
            if not own[r] and not np.isfinite(measurement[j, r]).all():
                own[r] = True
                copy_matrix(shared_P, own_P[r])
            shared_left = shared_left or not own[r]
        if shared_left:
            if j:
                predict_covariance(shared_P, A, D, prior_P)
            else:
                copy_matrix(shared_P, prior_P)
            gain_and_covariance(prior_P, H, R, shared_gain, shared_P)
        for r in range(runs):
            copy_vector(x[r], x_prior)
            if j:
                _matvec(A, x[r], x_prior)
                _matvec(B, command[j - 1, r], Bu)
                for i in range(n):
                    x_prior[i] += Bu[i]
            if not own[r]:
                correct(x_prior, measurement[j, r], H, shared_gain, x[r], innovation)
            else:
                if j:
                    predict_covariance(own_P[r], A, D, prior_P)
                else:
                    copy_matrix(own_P[r], prior_P)
                for i in range(N):
                    mask[i] = np.isfinite(measurement[j, r, i])
                masked_rows(H, R, measurement[j, r], mask, Hm, Rm, zm)
                gain_and_covariance(prior_P, Hm, Rm, own_gain, own_P[r])
                correct(x_prior, zm, Hm, own_gain, x[r], innovation)
            copy_vector(x[r], estimates[j, r])


def plain_okf_estimates(measurement: np.ndarray, command: np.ndarray, A, B, H, R, D) -> np.ndarray:
    """x(j/j) of the plain OKF (steps, runs, n) over ``measurement`` with ``command``."""
    steps, runs, _ = measurement.shape
    estimates = np.zeros((steps, runs, A.shape[0]))
    c = np.ascontiguousarray
    plain_okf(c(measurement), c(command, dtype=float), c(A), c(B), c(H), c(R), c(D), estimates)
    return estimates
