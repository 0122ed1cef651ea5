"""Compiled isolation: the hypothesis bank (``isolation.HypothesisBank``) of the isolating
step (eq. 22 with the bank; ``fused_step.isolate``), per run, in place.

The numpy bank is the reference (``tests/unit/test_estimation_bank_kernels.py``, 1e-9). The
decision at the end of the window (chi-square tail probabilities, the paper's eq. 22 choice)
stays in numpy: it runs once per fault. In a batch, the hypotheses without an input follow the
covariance schedule (``state.BankSchedule``: ``start_schedule``, ``extend_schedule``,
``run_bank_step``), whose covariances every run starting from the same P shares.
"""

from __future__ import annotations

import numpy as np

from fdi_service.estimation.kernels import kernel
from fdi_service.estimation.step_kernels import (
    _solve_spd,
    copy_matrix,
    copy_vector,
    correct,
    gain_of,
    innovation_covariance,
    joseph_covariance,
    masked_rows,
    picked_states,
    predict_covariance,
    update,
)


@kernel()
def bank_step(
    x, P, nqi_sum, dof_sum, z, present, u, u_var, B, R, A, Q, used, H, actuator,
    scheduled, gain, whitening,
):  # fmt: skip
    """Every hypothesis filter of one run one step on (eqs. 1-5 on the augmented state), in
    place, and its NQI (eq. 18) and channel count added to its score.

    x (K, n+2), P (K, n+2, n+2); A, Q (K, n+2, n+2) the transition and process noise of each
    hypothesis, ``actuator`` (K,) its input (-1: none), whose theta_j column is B_j u_j(k);
    ``used`` (K, N) the channels it believes; u_var (p,) the error variance of held inputs.
    ``scheduled``: the run is on the covariance schedule (``run_bank_step``; every channel
    present, every input known), so the hypotheses without an input take this step's gain
    (K, n+2, N) and P_Delta^-1 (K, N, N) from it and leave their P as it was; otherwise those
    two arguments are not read.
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
        for i in range(N):
            mask[i] = present[i] and used[h, i]
        dof = masked_rows(H, R, z, mask, Hm, Rm, zm)
        if scheduled and actuator[h] < 0:
            correct(x_prior, zm, Hm, gain[h], x[h], innovation)
            nqi = _quadratic(innovation, whitening[h])
        else:
            predict_covariance(P[h], Ah, Q[h], P_prior)
            for i in range(n):
                for j in range(n):
                    P_prior[i, j] += held[i, j]
            _, nqi = update(x_prior, P_prior, zm, Hm, Rm, x[h], P[h], innovation)
        nqi_sum[h] += nqi
        dof_sum[h] += dof


@kernel()
def _quadratic(v, M):
    """v^T M v."""
    total = 0.0
    for i in range(v.shape[0]):
        row = 0.0
        for j in range(v.shape[0]):
            row += M[i, j] * v[j]
        total += v[i] * row
    return total


@kernel()
def start_schedule(origin, P0, pad_variance, P, built):
    """The covariance schedule (``state.BankSchedule``) from P(0) = ``P0`` (n, n): the bank's
    start covariance, padded, into P[0]; no step computed yet."""
    copy_matrix(P0, origin)
    K, size = P.shape[1], P.shape[2]
    x, nqi_sum, dof_sum = np.zeros((K, size)), np.zeros(K), np.zeros(K)
    bank_start(x, P[0], nqi_sum, dof_sum, np.zeros(P0.shape[0]), P0, pad_variance)
    built[0] = 0


@kernel()
def extend_schedule(R, A, Q, used, H, actuator, P, gain, whitening, built):
    """The schedule's next step k = ``built[0]``, for the hypotheses without an input ("none"
    and the sensor ones): with every channel present and every input known their P, gain and
    P_Delta depend only on P(0) and k, not on the data. From P[k] (K, n+2, n+2), the gain
    (K, n+2, N), P_Delta^-1 (K, N, N) of step k and P[k+1]: about the work of one step of
    those filters, done once for every run on the schedule."""
    k = built[0]
    K, size, N = A.shape[0], A.shape[1], H.shape[0]
    Hm, Rm, no_z = np.empty((N, size)), np.empty((N, N)), np.zeros(N)
    P_prior, PHt, S = np.empty((size, size)), np.empty((size, N)), np.empty((N, N))
    columns = np.empty(N, dtype=np.int64)
    for h in range(K):
        if actuator[h] >= 0:
            continue
        masked_rows(H, R, no_z, used[h], Hm, Rm, no_z)
        predict_covariance(P[k, h], A[h], Q[h], P_prior)
        picks = picked_states(Hm, columns)
        innovation_covariance(P_prior, Hm, Rm, picks, columns, PHt, S)
        copy_matrix(_solve_spd(S, np.eye(N)), whitening[k, h])
        gain_of(PHt, S, gain[k, h])  # from the same P_Delta, as gain_and_covariance would
        joseph_covariance(gain[k, h], Hm, Rm, picks, columns, P_prior, P[k + 1, h])
    built[0] = k + 1


@kernel()
def joins_schedule(r, first, back, history_P, history_present, history_u_var, origin, built):
    """Run r's bank, started from history slot ``first`` and replaying ``back`` slots, can
    follow the schedule: it starts from the schedule's own P(0), bit for bit, and every
    replayed step had every channel and every input."""
    if built[0] < 0:
        return False
    start = history_P[r, first]
    for i in range(origin.shape[0]):
        for j in range(origin.shape[1]):
            if start[i, j] != origin[i, j]:
                return False
    slots = history_present.shape[1]
    for step in range(back):
        s = (first + step) % slots
        for i in range(history_present.shape[2]):
            if not history_present[r, s, i]:
                return False
        for k in range(history_u_var.shape[2]):
            if history_u_var[r, s, k] != 0.0:
                return False
    return True


@kernel(inline=True)
def run_bank_step(
    r, x, P, nqi_sum, dof_sum, z, present, u, u_var, B, R, A, Q, used, H, actuator,
    schedule_P, schedule_gain, schedule_whitening, schedule_built, schedule_step,
):  # fmt: skip
    """``bank_step`` of run r, on the schedule while ``schedule_step[r]`` (steps taken on it)
    is not -1. The first run to need a step of the schedule computes it; past the schedule's
    capacity the hypotheses take their P from it and go on alone."""
    k = schedule_step[r]
    if k >= 0 and k == schedule_built[0]:
        if k < schedule_gain.shape[0]:
            extend_schedule(
                R, A, Q, used, H, actuator, schedule_P, schedule_gain, schedule_whitening,
                schedule_built,
            )  # fmt: skip
        else:
            leave_schedule(P[r], schedule_P[k], actuator)
            k = schedule_step[r] = -1
    scheduled = k >= 0
    bank_step(
        x[r], P[r], nqi_sum[r], dof_sum[r], z, present, u, u_var, B, R, A, Q, used, H,
        actuator, scheduled, schedule_gain[max(k, 0)], schedule_whitening[max(k, 0)],
    )  # fmt: skip
    if scheduled:
        schedule_step[r] = k + 1


@kernel()
def leave_schedule(P, scheduled_P, actuator):
    """The hypotheses on the schedule take its P for the step they are at (P (K, n+2, n+2))."""
    for h in range(P.shape[0]):
        if actuator[h] < 0:
            copy_matrix(scheduled_P[h], P[h])


@kernel()
def bank_start(x, P, nqi_sum, dof_sum, x0, P0, pad_variance):
    """Every hypothesis from the detecting filter's x(j/j), P(j/j); the two extra states at
    their prior variances (theta_j, d_j for an actuator hypothesis, inert padding otherwise)."""
    n = x0.shape[0]
    x[:] = 0.0
    P[:] = 0.0
    for h in range(x.shape[0]):
        copy_vector(x0, x[h, :n])
        copy_matrix(P0, P[h, :n, :n])
        P[h, n, n] = pad_variance[h, 0]
        P[h, n + 1, n + 1] = pad_variance[h, 1]
    nqi_sum[:] = 0.0
    dof_sum[:] = 0.0


@kernel(inline=True)
def bank_replay(
    r, back, x, P, nqi_sum, dof_sum, history_x, history_P, history_z, history_present,
    history_u, history_u_var, history_count, B, R, A, Q, used, H, actuator, pad_variance,
    schedule_origin, schedule_P, schedule_gain, schedule_whitening, schedule_built,
    schedule_step, fixed_P, P_scale,
):  # fmt: skip
    """Start run r's bank ``back`` steps ago from its history ring and replay it up to the
    last step (``BatchSupervisor._start_bank``), on the covariance schedule if it can be. The
    first bank to start from the OKF's fixed point (as ``begin_run`` tests it: the P every
    run that has had all its channels shares, bit for bit) starts the schedule there."""
    length = history_x.shape[1]
    first = (history_count[r] - back) % length
    # the history's rows copied (C-contiguous, as the step's own arrays): the bank's kernels
    # then take the same types from the replay as from the step, one compiled version each
    x0, P0 = history_x[r, first].copy(), history_P[r, first].copy()
    bank_start(x[r], P[r], nqi_sum[r], dof_sum[r], x0, P0, pad_variance)
    at_fixed_point = np.abs(P0 - fixed_P).max() <= 1e-9 * P_scale
    if schedule_built[0] == -1 and at_fixed_point:  # not started (-2: off)
        start_schedule(schedule_origin, P0, pad_variance, schedule_P, schedule_built)
    joins = joins_schedule(
        r, first, back, history_P, history_present, history_u_var, schedule_origin,
        schedule_built,
    )  # fmt: skip
    schedule_step[r] = 0 if joins else -1
    for step in range(back):
        s = (history_count[r] - back + step) % length
        run_bank_step(
            r, x, P, nqi_sum, dof_sum, history_z[r, s].copy(), history_present[r, s].copy(),
            history_u[r, s].copy(), history_u_var[r, s].copy(), B, R, A, Q, used, H, actuator,
            schedule_P, schedule_gain, schedule_whitening, schedule_built, schedule_step,
        )  # fmt: skip


@kernel()
def present_all(z):
    return np.ones(z.shape[0], dtype=np.bool_)
