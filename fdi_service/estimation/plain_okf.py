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

from fdi_service.estimation.kernels import SUMS, kernel
from fdi_service.estimation.step_kernels import (
    _matvec,
    _solve_spd,
    innovation_covariance,
    joseph_covariance,
    masked_rows,
    picked_states,
    predict_covariance,
)


@kernel(fastmath=SUMS)
def gain_and_covariance(P_prior, H, R, gain, P):
    """Eq. 2's gain K = P H^T P_Delta^-1 with eq. 4's P_Delta = H P H^T + R (solved by
    Cholesky), into ``gain``, and P(j/j) in Joseph form (I - K H) P (I - K H)^T + K R K^T,
    symmetrised, into ``P`` (which may not be ``P_prior``)."""
    n, N = P_prior.shape[0], H.shape[0]
    columns = np.empty(N, dtype=np.int64)
    picks = picked_states(H, columns)  # then P H^T, H P H^T and K H are copies
    PHt = np.empty((n, N))
    S = np.empty((N, N))
    innovation_covariance(P_prior, H, R, picks, columns, PHt, S)
    solution = _solve_spd(S, np.ascontiguousarray(PHt.T))
    for i in range(n):
        for j in range(N):
            gain[i, j] = solution[j, i]
    joseph_covariance(gain, H, R, picks, columns, P_prior, P)


@kernel(fastmath=SUMS)
def correct(x_prior, z, H, gain, x):
    """Eqs. 1 and 3: x(j/j) = x(j/j-1) + K (z - H x(j/j-1)), into ``x``."""
    n, N = x_prior.shape[0], H.shape[0]
    innovation = np.empty(N)
    for i in range(N):
        predicted = 0.0
        for k in range(n):
            predicted += H[i, k] * x_prior[k]
        innovation[i] = z[i] - predicted
    for i in range(n):
        total = 0.0
        for k in range(N):
            total += gain[i, k] * innovation[k]
        x[i] = x_prior[i] + total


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
    mask, zm = np.empty(N, dtype=np.bool_), np.empty(N)
    Hm, Rm = np.empty((N, H.shape[1])), np.empty((N, N))
    for j in range(steps):
        shared_left = False
        for r in range(runs):
            if not own[r] and not np.isfinite(measurement[j, r]).all():
                own[r] = True
                own_P[r] = shared_P
            shared_left = shared_left or not own[r]
        if shared_left:
            if j:
                predict_covariance(shared_P, A, D, prior_P)
            else:
                prior_P[:] = shared_P
            gain_and_covariance(prior_P, H, R, shared_gain, shared_P)
        for r in range(runs):
            x_prior[:] = x[r]
            if j:
                _matvec(A, x[r], x_prior)
                _matvec(B, command[j - 1, r], Bu)
                for i in range(n):
                    x_prior[i] += Bu[i]
            if not own[r]:
                correct(x_prior, measurement[j, r], H, shared_gain, x[r])
            else:
                if j:
                    predict_covariance(own_P[r], A, D, prior_P)
                else:
                    prior_P[:] = own_P[r]
                for i in range(N):
                    mask[i] = np.isfinite(measurement[j, r, i])
                masked_rows(H, R, measurement[j, r], mask, Hm, Rm, zm)
                gain_and_covariance(prior_P, Hm, Rm, own_gain, own_P[r])
                correct(x_prior, zm, Hm, own_gain, x[r])
            estimates[j, r] = x[r]


def plain_okf_estimates(measurement: np.ndarray, command: np.ndarray, A, B, H, R, D) -> np.ndarray:
    """x(j/j) of the plain OKF (steps, runs, n) over ``measurement`` with ``command``."""
    steps, runs, _ = measurement.shape
    estimates = np.zeros((steps, runs, A.shape[0]))
    c = np.ascontiguousarray
    plain_okf(c(measurement), c(command, dtype=float), c(A), c(B), c(H), c(R), c(D), estimates)
    return estimates
