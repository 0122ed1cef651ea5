"""The plain OKF the Monte Carlo compares the monitor's RMSE with (eqs. 1-5, full covariance
update, no detection, no switch), compiled; ``montecarlo.nominal_filter_estimates`` is the
numpy reference it is tested against."""

from __future__ import annotations

import numpy as np
from numba import njit

from fdi_service.estimation.step_kernels import masked_rows, sandwich, update


@njit(cache=True)
def okf_estimates(A, B, H, Q, R, measurement, command):
    """x(j/j) (steps, runs, n) of the OKF from x = 0, P = I over measurement (steps, runs, N)
    (NaN: missing) and command (steps, runs, p), u(j-1) driving step j."""
    steps, runs, N = measurement.shape
    n = A.shape[0]
    out = np.zeros((steps, runs, n))
    Hm, Rm, zm = np.empty((N, n)), np.empty((N, N)), np.empty(N)
    x_prior, P_prior = np.empty(n), np.empty((n, n))
    innovation = np.empty(N)
    for r in range(runs):
        x, P = np.zeros(n), np.eye(n)
        for j in range(steps):
            if j:
                for i in range(n):
                    total = 0.0
                    for k in range(n):
                        total += A[i, k] * x[k]
                    drive = 0.0
                    for k in range(B.shape[1]):
                        drive += command[j - 1, r, k] * B[i, k]
                    x_prior[i] = total + drive
                sandwich(A, P, P_prior)
                P_prior += Q
                for i in range(n):
                    for m in range(i):
                        P_prior[i, m] = P_prior[m, i] = 0.5 * (P_prior[i, m] + P_prior[m, i])
            else:
                x_prior[:] = x
                P_prior[:] = P
            z = measurement[j, r]
            masked_rows(H, R, z, np.isfinite(z), Hm, Rm, zm)
            update(x_prior, P_prior, zm, Hm, Rm, x, P, innovation)
            out[j, r] = x
    return out
