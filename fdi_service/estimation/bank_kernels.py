"""Compiled isolation: the hypothesis bank (``isolation.HypothesisBank``) and the isolating
step of the supervisor (eqs. 21-22 with the RKF/AKF pair), per run, in place.

The numpy bank is the reference (``tests/unit/test_estimation_bank_kernels.py``, 1e-9). The
decision at the end of the window (chi-square tail probabilities, the paper's eq. 22 choice)
stays in numpy: it runs once per fault.
"""

from __future__ import annotations

import numpy as np

from fdi_service.estimation.kernels import kernel
from fdi_service.estimation.step_kernels import (
    DECIDED,
    adaptive_pair,
    begin_run,
    end_run,
    masked_rows,
    predict_covariance,
    report_active,
    unstack,
    update,
)


@kernel()
def bank_step(x, P, nqi_sum, dof_sum, z, present, u, u_var, B, R, A, Q, used, H, actuator):
    """Every hypothesis filter of one run one step on (eqs. 1-5 on the augmented state), in
    place, and its NQI (eq. 18) and channel count added to its score.

    x (K, n+2), P (K, n+2, n+2); A, Q (K, n+2, n+2) the transition and process noise of each
    hypothesis, ``actuator`` (K,) its input (-1: none), whose theta_j column is B_j u_j(k);
    ``used`` (K, N) the channels it believes; u_var (p,) the error variance of held inputs.
    """
    K, size = x.shape
    n, N = B.shape[0], z.shape[0]
    Bu = np.zeros(size)
    for i in range(n):
        for k in range(u.shape[0]):
            Bu[i] += B[i, k] * u[k]
    held = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            for k in range(u.shape[0]):
                held[i, j] += B[i, k] * u_var[k] * B[j, k]
    Hm, Rm, zm = np.empty((N, size)), np.empty((N, N)), np.empty(N)
    x_prior, P_prior = np.empty(size), np.empty((size, size))
    innovation = np.empty(N)
    mask = np.empty(N, dtype=np.bool_)
    for h in range(K):
        Ah = A[h].copy()
        if actuator[h] >= 0:
            for i in range(n):
                Ah[i, n] = u[actuator[h]] * B[i, actuator[h]]
        for i in range(size):
            total = 0.0
            for k in range(size):
                total += Ah[i, k] * x[h, k]
            x_prior[i] = total + Bu[i]
        predict_covariance(P[h], Ah, Q[h], P_prior)
        for i in range(n):
            for j in range(n):
                P_prior[i, j] += held[i, j]
        for i in range(N):
            mask[i] = present[i] and used[h, i]
        dof = masked_rows(H, R, z, mask, Hm, Rm, zm)
        _, nqi = update(x_prior, P_prior, zm, Hm, Rm, x[h], P[h], innovation)
        nqi_sum[h] += nqi
        dof_sum[h] += dof


@kernel()
def bank_start(x, P, nqi_sum, dof_sum, x0, P0, pad_variance):
    """Every hypothesis from the detecting filter's x(j/j), P(j/j); the two extra states at
    their prior variances (theta_j, d_j for an actuator hypothesis, inert padding otherwise)."""
    n = x0.shape[0]
    x[:] = 0.0
    P[:] = 0.0
    for h in range(x.shape[0]):
        x[h, :n] = x0
        P[h, :n, :n] = P0
        P[h, n, n] = pad_variance[h, 0]
        P[h, n + 1, n + 1] = pad_variance[h, 1]
    nqi_sum[:] = 0.0
    dof_sum[:] = 0.0


@kernel()
def bank_replay(
    r, back, x, P, nqi_sum, dof_sum, history_x, history_P, history_z, history_present,
    history_u, history_u_var, history_count, B, R, A, Q, used, H, actuator, pad_variance,
):  # fmt: skip
    """Start run r's bank ``back`` steps ago from its history ring and replay it up to the
    last step (``BatchSupervisor._start_bank``)."""
    length = history_x.shape[1]
    first = (history_count[r] - back) % length
    bank_start(x[r], P[r], nqi_sum[r], dof_sum[r], history_x[r, first], history_P[r, first],
               pad_variance)  # fmt: skip
    for step in range(back):
        s = (history_count[r] - back + step) % length
        bank_step(
            x[r], P[r], nqi_sum[r], dof_sum[r], history_z[r, s], history_present[r, s],
            history_u[r, s], history_u_var[r, s], B, R, A, Q, used, H, actuator,
        )  # fmt: skip


@kernel()
def isolating_step(
    j, m, use_bank, runs, z, u, matrices, has_noise, fixed_P, P_scale,
    mode, age, okf_x, okf_P, okf_steady, okf_innovation, okf_whitened, okf_nqi, okf_dof,
    okf_fast_path,
    pair_x, pair_P, window_values, window_present, pair_innovation, correction_sq,
    scale, fading,
    last_z, seen, u_last,
    history_x, history_P, history_z, history_present, history_u, history_u_var,
    history_innovation, history_count,
    tau, eps_sum, eps_terms, eps, scale_sum, fading_sum, bank_backlog,
    bank_x, bank_P, bank_nqi_sum, bank_dof_sum,
    bank_A, bank_Q, bank_used, bank_H, bank_actuator, bank_pad_variance,
    x_before, P_before, flags, steady_std, active_x, active_std, active_innovation,
):  # fmt: skip
    """The steady step of the isolating ``runs`` (``steady_step`` checked the case): OKF from
    the RKF's estimate, the RKF/AKF pair (eqs. 6-17), eq. 22's running mean of eq. 21 and
    the sums naming the channel, the bank (replaying its backlog first). A run whose window of
    m + 1 terms is full is flagged DECIDED for the shell's decision."""
    A, B, H, K, S_inv, D, R, R_pinv, H_pinv, DHt_pinv = unstack(matrices, okf_x, z, u)
    no_input_error = np.zeros(u.shape[1])
    for r in runs:
        begin_run(
            r, z, u, A, B, H, K, S_inv, D, R, fixed_P, P_scale, mode, age, x_before,
            P_before, okf_x, okf_P, okf_steady, okf_innovation, okf_whitened, okf_nqi, okf_dof,
            okf_fast_path, pair_x, last_z, seen, u_last,
        )  # fmt: skip
        adaptive_pair(
            pair_x[r], pair_P[r], window_values[r], window_present[r], z[r], u[r],
            A, B, H, D, R, R_pinv, H_pinv, DHt_pinv, has_noise,
            pair_innovation[r], correction_sq[r], scale[r], fading[r],
        )  # fmt: skip
        eps_sum[r] += correction_sq[r]
        scale_sum[r] += scale[r]
        fading_sum[r] += fading[r]
        if use_bank and tau[r] < j:
            if bank_backlog[r] > 0:
                bank_replay(
                    r, bank_backlog[r], bank_x, bank_P, bank_nqi_sum, bank_dof_sum,
                    history_x, history_P, history_z, history_present, history_u, history_u_var,
                    history_count, B, R, bank_A, bank_Q, bank_used, bank_H, bank_actuator,
                    bank_pad_variance,
                )  # fmt: skip
                bank_backlog[r] = 0
            bank_step(
                bank_x[r], bank_P[r], bank_nqi_sum[r], bank_dof_sum[r], z[r], present_all(z[r]),
                u[r], no_input_error, B, R, bank_A, bank_Q, bank_used, bank_H, bank_actuator,
            )  # fmt: skip
        eps_terms[r] += 1
        eps[r] = eps_sum[r] / eps_terms[r]
        if eps_terms[r] == m + 1:
            flags[r] = DECIDED
        end_run(
            r, z, u, x_before, P_before, okf_innovation, history_x, history_P, history_z,
            history_present, history_u, history_u_var, history_innovation, history_count,
        )  # fmt: skip
        report_active(
            r, mode[r], okf_x, okf_P, okf_steady, okf_innovation, pair_x, pair_P,
            pair_innovation, steady_std, active_x, active_std, active_innovation,
        )  # fmt: skip


@kernel()
def present_all(z):
    return np.ones(z.shape[0], dtype=np.bool_)
