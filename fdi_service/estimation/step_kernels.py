"""Compiled parts of the supervisor's steady step (numba ``njit``), one run at a time.

Each function here is the per-run twin of a numpy reference it is tested against
(``tests/unit/test_estimation_step_kernels.py``, random models, 1e-9):

- ``steady_okf``: the OKF at its Riccati fixed point, eqs. 1-5 with the steady gain, and eq. 18
  (``BatchSupervisor._steady_okf``);
- ``window_statistic``: the windowed NQI sums of eqs. 18-20 (``WindowedSum.statistic``);
- ``adaptive_pair``: one step of the RKF (eqs. 6-11) and the AKF (eqs. 12-17) side by side
  (``BatchSupervisor._adaptive_step`` with every channel present and every input known);
- ``screen`` and ``begin_screened_run``: the dropout and stuck screens' counts and the OKF over
  the channels they leave, for a nominal run whose screens count a channel without a change
  of its state (``_track_dropouts``, ``_screen_frozen``, ``_nominal_filter``);
- ``start_isolation`` and ``add_isolation_terms``: the start of an isolation at an alarm and
  one more step of eq. 22's evidence (``_start_isolation``, ``_add_isolation_terms``).

``fused_step.steady_step`` runs the whole step of the runs in a compiled case (``case``): STEADY
or SCREENED; the rest (an uninitialised run, an unknown input, a refused value, a screen's
transition, a channel missing while a fault is handled) is the numpy general step's.

Loops over 9x9 matrices: BLAS calls cost more than the arithmetic at this size. The sums run in
another order than numpy's, so results agree to rounding (1e-12 relative), not bit for bit.
"""

from __future__ import annotations

import numpy as np

from fdi_service.estimation.kernels import SUMS, glr_run, kernel  # sets NUMBA_CACHE_DIR first
from fdi_service.estimation.transitions import ACTUATOR_FAULT, AKF, NOMINAL, RKF


@kernel()
def copy_vector(source, out):
    """out = source, element by element. The kernels copy arrays by loops rather than
    ``out[:] = source``: numba compiles every assignment of an array into a slice with a shape
    check whose error message (the shapes formatted as strings) was a large part of the
    kernels' compile."""
    for i in range(source.shape[0]):
        out[i] = source[i]


@kernel()
def copy_matrix(source, out):
    """out = source for matrices (see :func:`copy_vector`)."""
    for i in range(source.shape[0]):
        for j in range(source.shape[1]):
            out[i, j] = source[i, j]


@kernel(fastmath=SUMS)
def _matvec(M, v, out):
    for i in range(M.shape[0]):
        total = 0.0
        for k in range(M.shape[1]):
            total += M[i, k] * v[k]
        out[i] = total


@kernel(fastmath=SUMS)
def _matmul(X, Y, out):
    """out = X Y; the inner loop runs along rows of Y and out, which vectorises."""
    for i in range(X.shape[0]):
        for j in range(Y.shape[1]):
            out[i, j] = 0.0
        for k in range(X.shape[1]):
            a = X[i, k]
            for j in range(Y.shape[1]):
                out[i, j] += a * Y[k, j]


@kernel(fastmath=SUMS)
def _matmul_t(X, Y, out):
    """out = X Y^T, as dot products of rows (both contiguous): no transposed copy."""
    for i in range(X.shape[0]):
        for j in range(Y.shape[0]):
            total = 0.0
            for k in range(X.shape[1]):
                total += X[i, k] * Y[j, k]
            out[i, j] = total


@kernel()
def is_identity(M):
    """M is exactly the identity: H on an airframe that measures its states directly (the
    ZAGI's), whose products need no arithmetic."""
    rows, columns = M.shape
    if rows != columns:
        return False
    for i in range(rows):
        for j in range(columns):
            if M[i, j] != (1.0 if i == j else 0.0):
                return False
    return True


@kernel()
def is_diagonal(M):
    """M is square with exact zeros off the diagonal (R, and eq. 11's S* R, when the sensors'
    noises are independent)."""
    rows, columns = M.shape
    if rows != columns:
        return False
    for i in range(rows):
        for j in range(columns):
            if i != j and M[i, j] != 0.0:
                return False
    return True


@kernel()
def picked_states(H, columns):
    """Whether H only picks states: every row zero (a channel left out, ``masked_rows``) or a
    unit row (a channel that measures one state, as each of the ZAGI's does; the bank's H
    padded with zero columns). Writes columns[i], the state row i picks (-1: none). Products
    with such an H are copies of entries, without arithmetic (the same numbers)."""
    for i in range(H.shape[0]):
        columns[i] = -1
        for j in range(H.shape[1]):
            h = H[i, j]
            if h == 0.0:
                continue
            if h != 1.0 or columns[i] >= 0:
                return False
            columns[i] = j
    return True


@kernel()
def _times_picked_t(M, columns, out):
    """out = M H^T for the H that picks ``columns``."""
    for a in range(M.shape[0]):
        for i in range(columns.shape[0]):
            out[a, i] = M[a, columns[i]] if columns[i] >= 0 else 0.0


@kernel()
def _picked_times(columns, M, out):
    """out = H M for the H that picks ``columns``."""
    for i in range(columns.shape[0]):
        for b in range(M.shape[1]):
            out[i, b] = M[columns[i], b] if columns[i] >= 0 else 0.0


@kernel()
def _times_picked(M, columns, out):
    """out = M H for the H that picks ``columns`` (rows picking the same state add up)."""
    out[:] = 0.0
    for i in range(columns.shape[0]):
        if columns[i] >= 0:
            for a in range(M.shape[0]):
                out[a, columns[i]] += M[a, i]


@kernel(fastmath=SUMS)
def sandwich(X, P, out):
    """X P X^T. The products with exact zeros are left out, which changes no number (to the
    order of the sums): X = I gives P itself (H P H^T on the ZAGI), and a diagonal P (R in
    K R K^T of the Joseph form) the sum over its diagonal, one triangle of a symmetric result."""
    if is_identity(X):
        copy_matrix(P, out)
        return
    if is_diagonal(P):
        for i in range(X.shape[0]):
            for j in range(i + 1):
                total = 0.0
                for k in range(P.shape[0]):
                    total += X[i, k] * P[k, k] * X[j, k]
                out[i, j] = out[j, i] = total
        return
    XP = np.empty((X.shape[0], P.shape[1]))
    _matmul(X, P, XP)
    _matmul_t(XP, X, out)


@kernel()
def steady_okf(x_before, z, u, A, B, H, K, S_inv, x, innovation, whitened):
    """Eqs. 1-5 with the steady gain K and eq. 18 for one run: writes the posterior ``x``, the
    innovation Delta, the whitened S^-1 Delta, and returns the NQI Delta^T S^-1 Delta."""
    n, N = A.shape[0], H.shape[0]
    x_prior = np.empty(n)
    Bu = np.empty(n)
    _matvec(A, x_before, x_prior)
    _matvec(B, u, Bu)
    for i in range(n):
        x_prior[i] += Bu[i]
    for i in range(N):
        predicted = 0.0
        for k in range(n):
            predicted += H[i, k] * x_prior[k]
        innovation[i] = z[i] - predicted
    _matvec(S_inv, innovation, whitened)
    nqi = 0.0
    for i in range(N):
        nqi += innovation[i] * whitened[i]
    _matvec(K, innovation, x)
    for i in range(n):
        x[i] += x_prior[i]
    return nqi


@kernel()
def window_push(nqi_window, dof_window, nqi, dof):
    """Shift one run's NQI window by one step and append this step (``WindowedSum.push``)."""
    width = nqi_window.shape[0]
    for k in range(width - 1):
        nqi_window[k] = nqi_window[k + 1]
        dof_window[k] = dof_window[k + 1]
    nqi_window[width - 1] = nqi
    dof_window[width - 1] = dof


@kernel()
def window_statistic(nqi_window, dof_window, widths, tables):
    """The sum of the last w NQI (eq. 18) of one run for each width w, tested against
    chi2.ppf(1 - p, sum of dof) (eq. 19): the sum, threshold and width of the window closest to
    (or over) its threshold. ``tables`` (widths, max dof + 1), inf-padded."""
    last = nqi_window.shape[0]
    best_stat, best_thr, best_width = 0.0, np.inf, 0
    for w in range(widths.shape[0]):
        width = widths[w]
        stat, dof = 0.0, 0
        for k in range(last - width, last):
            stat += nqi_window[k]
            dof += dof_window[k]
        thr = tables[w, dof]
        if w == 0 or stat * best_thr > best_stat * thr:  # NaN from 0 * inf: not closer
            best_stat, best_thr, best_width = stat, thr, width
    return best_stat, best_thr, best_width


@kernel(fastmath=SUMS)
def _window_covariance(values, present, out, counts):
    """Eq. 6 for one filter: (1/M) sum Delta Delta^T over the samples that had both channels.
    One triangle is summed and mirrored (the same products in the same order), and the counts
    are M throughout when every sample had every channel."""
    M, N = values.shape
    out[:] = 0.0
    complete = True
    for k in range(M):
        for i in range(N):
            complete = complete and present[k, i]
    if complete:
        counts[:] = M
    else:
        counts[:] = 0.0
        for k in range(M):
            for i in range(N):
                for j in range(N):
                    counts[i, j] += 1.0 if present[k, i] and present[k, j] else 0.0
    for k in range(M):
        for i in range(N):
            for j in range(i + 1):
                out[i, j] += values[k, i] * values[k, j]
    for i in range(N):
        for j in range(i + 1):
            out[i, j] /= max(counts[i, j], 1.0)
            out[j, i] = out[i, j]


@kernel()
def _push_innovation(values, present, innovation):
    M, N = values.shape
    for k in range(M - 1):
        for i in range(N):
            values[k, i] = values[k + 1, i]
            present[k, i] = present[k + 1, i]
    for i in range(N):
        values[M - 1, i] = innovation[i]
        present[M - 1, i] = True


@kernel()
def _solve_spd(S, rhs):
    """S X = rhs by Cholesky for a symmetric positive definite S (S Delta of eq. 4 always is,
    R being); LU (numpy's solve) if rounding made it indefinite."""
    N, columns = rhs.shape
    L = np.zeros((N, N))
    for i in range(N):
        for j in range(i + 1):
            total = S[i, j]
            for k in range(j):
                total -= L[i, k] * L[j, k]
            if i == j:
                if total <= 0.0:
                    return _solve_pivoted(S, rhs)
                L[i, i] = np.sqrt(total)
            else:
                L[i, j] = total / L[j, j]
    X = rhs.copy()
    # every column at once: the updates of a row are independent (no chain of dependent sums)
    for i in range(N):  # L Y = rhs
        for k in range(i):
            for c in range(columns):
                X[i, c] -= L[i, k] * X[k, c]
        for c in range(columns):
            X[i, c] /= L[i, i]
    for i in range(N - 1, -1, -1):  # L^T X = Y
        for k in range(i + 1, N):
            for c in range(columns):
                X[i, c] -= L[k, i] * X[k, c]
        for c in range(columns):
            X[i, c] /= L[i, i]
    return X


@kernel()
def _solve_pivoted(S, rhs):
    """S X = rhs by Gaussian elimination with partial pivoting (as LAPACK's gesv, numpy's
    solve): for an S that rounding made indefinite. A singular S gives inf or NaN (numpy's
    error model) instead of an exception."""
    N, columns = rhs.shape
    LU, X = S.copy(), rhs.copy()
    for k in range(N):
        pivot_row, largest = k, abs(LU[k, k])
        for i in range(k + 1, N):
            if abs(LU[i, k]) > largest:
                pivot_row, largest = i, abs(LU[i, k])
        if pivot_row != k:
            for j in range(N):
                LU[k, j], LU[pivot_row, j] = LU[pivot_row, j], LU[k, j]
            for c in range(columns):
                X[k, c], X[pivot_row, c] = X[pivot_row, c], X[k, c]
        for i in range(k + 1, N):
            factor = LU[i, k] / LU[k, k]
            for j in range(k + 1, N):
                LU[i, j] -= factor * LU[k, j]
            for c in range(columns):
                X[i, c] -= factor * X[k, c]
    for i in range(N - 1, -1, -1):
        for k in range(i + 1, N):
            for c in range(columns):
                X[i, c] -= LU[i, k] * X[k, c]
        for c in range(columns):
            X[i, c] /= LU[i, i]
    return X


@kernel()
def masked_rows(H, R, z, mask, Hm, Rm, zm):
    """H, R and z for ``update`` with only the channels in ``mask``: a missing channel gets a
    zero row in H, an identity block in R and zero in z (``kalman.masked_noise``). Returns
    the channel count."""
    N = z.shape[0]
    count = 0
    for i in range(N):
        count += 1 if mask[i] else 0
        zm[i] = z[i] if mask[i] else 0.0
        for j in range(H.shape[1]):
            Hm[i, j] = H[i, j] if mask[i] else 0.0
        for j in range(N):
            Rm[i, j] = R[i, j] if mask[i] and mask[j] else (1.0 if i == j else 0.0)
    return count


@kernel()
def _symmetrise(M):
    """M = (M + M^T) / 2, in place (each pair averaged once, both entries set)."""
    for i in range(M.shape[0]):
        for j in range(i):
            M[i, j] = M[j, i] = 0.5 * (M[i, j] + M[j, i])


@kernel()
def _add_symmetrised(out, M):
    """out = sym(out + M), in place: the tail of eqs. 4 and 5 (a noise matrix added)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] += M[i, j]
    _symmetrise(out)


@kernel(fastmath=SUMS)
def predict_covariance(P, A, D, out):
    """Eq. 5: P(j/j-1) = A P(j-1/j-1) A^T + G Q G^T (D), symmetrised, into ``out``."""
    sandwich(A, P, out)
    _add_symmetrised(out, D)


@kernel(fastmath=SUMS)
def innovation_covariance(P_prior, H, R, picks, columns, PHt, S):
    """P H^T into ``PHt`` and eq. 4's P_Delta = H P H^T + R, symmetrised, into ``S`` (copies
    where H only picks states: ``picks`` and ``columns`` of :func:`picked_states`)."""
    if picks:
        _times_picked_t(P_prior, columns, PHt)
        _picked_times(columns, PHt, S)
    else:
        _matmul_t(P_prior, H, PHt)
        _matmul(H, PHt, S)
    _add_symmetrised(S, R)


@kernel(fastmath=SUMS)
def joseph_covariance(gain, H, R, picks, columns, P_prior, P):
    """P(j/j) in Joseph form, (I - K H) P (I - K H)^T + K R K^T, symmetrised, into ``P``."""
    n = P_prior.shape[0]
    KH = np.empty((n, n))
    if picks:
        _times_picked(gain, columns, KH)
    else:
        _matmul(gain, H, KH)
    I_KH = KH  # I - K H, in place
    for i in range(n):
        for j in range(n):
            I_KH[i, j] = (1.0 if i == j else 0.0) - KH[i, j]
    joseph = np.empty((n, n))
    noise = np.empty((n, n))
    sandwich(I_KH, P_prior, joseph)
    sandwich(gain, R, noise)
    for i in range(n):
        for j in range(i + 1):
            P[i, j] = P[j, i] = 0.5 * ((joseph[i, j] + noise[i, j]) + (joseph[j, i] + noise[j, i]))


@kernel(inline=True)
def update(x_prior, P_prior, z, H, R, x, P, innovation):
    """Eqs. 1-4, Joseph form, as ``kalman.update`` (a missing channel: zero in z, a zero row in
    H and an identity block in R); returns |K Delta|^2 (eq. 21) and the NQI (eq. 18)."""
    correction = np.empty(x_prior.shape[0])
    return update_into(x_prior, P_prior, z, H, R, x, P, innovation, correction)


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
    gain_of(PHt, S, gain)
    joseph_covariance(gain, H, R, picks, columns, P_prior, P)


@kernel()
def gain_of(PHt, S, gain):
    """Eq. 2's gain K = P H^T P_Delta^-1 from P H^T and eq. 4's P_Delta (solved by Cholesky),
    into ``gain``."""
    solution = _solve_spd(S, np.ascontiguousarray(PHt.T))
    for i in range(gain.shape[0]):
        for j in range(gain.shape[1]):
            gain[i, j] = solution[j, i]


@kernel(fastmath=SUMS)
def correct(x_prior, z, H, gain, x, innovation):
    """Eqs. 1 and 3 with a known gain: x(j/j) = x(j/j-1) + K Delta, Delta = z - H x(j/j-1),
    into ``x`` and ``innovation``."""
    n, N = x_prior.shape[0], H.shape[0]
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
def masked_updates(x_prior, P_prior, z, mask, H, R, x, P, innovation, nqi, correction):
    """``kalman.update`` over a batch: member b with the channels in mask[b] only (H shared,
    R (B, N, N)); writes x, P, innovation, nqi and the correction K Delta of each member."""
    N = z.shape[1]
    Hm, Rm, zm = np.empty(H.shape), np.empty((N, N)), np.empty(N)
    for b in range(z.shape[0]):
        masked_rows(H, R[b], z[b], mask[b], Hm, Rm, zm)
        _, nqi[b] = update_into(
            x_prior[b], P_prior[b], zm, Hm, Rm, x[b], P[b], innovation[b], correction[b]
        )


@kernel(fastmath=SUMS)
def update_into(x_prior, P_prior, z, H, R, x, P, innovation, correction):
    """``update``, writing the correction K Delta (eq. 21's vector) into ``correction`` too."""
    n, N = x_prior.shape[0], H.shape[0]
    columns = np.empty(N, dtype=np.int64)
    picks = picked_states(H, columns)  # then H x, P H^T, H P H^T and K H are copies
    for i in range(N):
        predicted = 0.0
        if picks:
            predicted = x_prior[columns[i]] if columns[i] >= 0 else 0.0
        else:
            for k in range(n):
                predicted += H[i, k] * x_prior[k]
        innovation[i] = z[i] - predicted
    PHt = np.empty((n, N))
    S = np.empty((N, N))
    innovation_covariance(P_prior, H, R, picks, columns, PHt, S)
    rhs = np.empty((N, n + 1))
    for i in range(N):
        for j in range(n):
            rhs[i, j] = PHt[j, i]
        rhs[i, n] = innovation[i]
    solution = _solve_spd(S, rhs)
    gain = np.empty((n, N))
    for i in range(n):
        for j in range(N):
            gain[i, j] = solution[j, i]
    nqi = 0.0
    for i in range(N):
        nqi += innovation[i] * solution[i, n]
    correction_sq = 0.0
    for i in range(n):
        total = 0.0
        for j in range(N):
            total += gain[i, j] * innovation[j]
        correction[i] = total
        x[i] = x_prior[i] + total
        correction_sq += total * total
    joseph_covariance(gain, H, R, picks, columns, P_prior, P)
    return correction_sq, nqi


@kernel()
def adaptive_pair(
    x, P, values, present, z, u, A, B, H, D, R, R_pinv, H_pinv, DHt_pinv, has_noise,
    innovation, correction_sq, scale, fading,
):  # fmt: skip
    """One step of the RKF (slot RKF: eqs. 6-11) and the AKF (slot AKF: eqs. 12-17) of one run,
    in place, every channel present: x (2, n), P (2, n, n), the eq. 6 windows values/present
    (2, M, N); writes the innovations (2, N), eq. 21's |K Delta|^2 (2,), S* (N,), Psi* (n,)."""
    n, N = A.shape[0], H.shape[0]
    x_prior = np.empty((2, n))
    APA = np.empty((2, n, n))
    Bu = np.empty(n)
    _matvec(B, u, Bu)
    sample = np.empty((2, N, N))
    counts = np.empty((2, N, N))
    for f in range(2):
        _matvec(A, x[f], x_prior[f])
        for i in range(n):
            x_prior[f, i] += Bu[i]
        sandwich(A, P[f], APA[f])
        for i in range(N):
            predicted = 0.0
            for k in range(n):
                predicted += H[i, k] * x_prior[f, k]
            innovation[f, i] = z[i] - predicted
        _push_innovation(values[f], present[f], innovation[f])
        _window_covariance(values[f], present[f], sample[f], counts[f])
    P_prior = np.empty((2, n, n))
    for i in range(n):
        for j in range(n):
            P_prior[RKF, i, j] = APA[RKF, i, j] + D[i, j]
    predicted = np.empty((N, N))
    sandwich(H, P_prior[RKF], predicted)
    excess = sample[RKF] - predicted
    for i in range(N):  # eqs. 8-10: s*_i = max(1, [(S_Delta - H P H^T) R^-1]_ii)
        diagonal = 0.0
        for k in range(N):
            diagonal += excess[i, k] * R_pinv[k, i]
        scale[i] = max(1.0, diagonal) if counts[RKF, i, i] > 0 and not np.isnan(diagonal) else 1.0
    propagated = np.empty((N, N))
    sandwich(H, APA[AKF], propagated)
    excess = sample[AKF] - propagated - R
    enough = False
    for i in range(N):
        enough = enough or counts[AKF, i, i] > 0
    left = np.empty((n, N))
    if is_identity(H_pinv):
        copy_matrix(excess, left)
    else:
        _matmul(H_pinv, excess, left)
    for i in range(n):  # eqs. 13-16: phi*_i = max(1, [H^+ (...) (D H^T)^+]_ii)
        diagonal = 0.0
        for k in range(N):
            diagonal += left[i, k] * DHt_pinv[k, i]
        usable = has_noise[i] and enough and not np.isnan(diagonal)
        fading[i] = max(1.0, diagonal) if usable else 1.0
    root = np.sqrt(fading)
    for i in range(n):
        for j in range(n):
            P_prior[AKF, i, j] = APA[AKF, i, j] + root[i] * D[i, j] * root[j]
    for f in range(2):
        _symmetrise(P_prior[f])
    scaled_R = np.empty((N, N))
    for i in range(N):  # eq. 11: S* R
        for j in range(N):
            scaled_R[i, j] = np.sqrt(scale[i]) * R[i, j] * np.sqrt(scale[j])
    correction_sq[RKF], _ = update(
        x_prior[RKF], P_prior[RKF], z, H, scaled_R, x[RKF], P[RKF], innovation[RKF]
    )
    correction_sq[AKF], _ = update(
        x_prior[AKF], P_prior[AKF], z, H, R, x[AKF], P[AKF], innovation[AKF]
    )


# what the kernels flag for a run: the shell finishes those (an isolating run is flagged
# LEFT_ISOLATING, or DECIDED at the end of eq. 22's window). An alarm
# of a run with every channel usable is STARTED here (its isolation begun, its first adaptive
# and isolation step taken): the shell fires the transition. One whose screens leave a channel
# out is left as ALARM.
ALARM, CLEARED, LEFT_ISOLATING, DECIDED, STARTED = 1, 2, 3, 4, 5
# the compiled cases of a step (``case``)
STEADY, SCREENED = 1, 2


@kernel(inline=True)
def start_isolation(
    r, j, reach, lookback, x_before, P_before, tau, glr_correlation, glr_age,
    pair_x, pair_P, window_values, window_present, history_innovation, history_present,
    history_count, eps_sum, eps_terms, eps, scale_sum, fading_sum, bank_backlog,
):  # fmt: skip
    """Eq. 20 fired for run r at step j: ``BatchSupervisor._start_isolation`` for one run (the
    transition is the shell's). The RKF and AKF from the nominal posterior before the step,
    their eq. 6 windows seeded with the history's last M - 1 innovations, eq. 22's sums empty,
    the GLR restarted, and the bank's backlog: ``lookback`` steps before the oldest one the
    alarming test drew on (``reach`` back), at most the history's depth, and this step."""
    tau[r] = j
    glr_correlation[r] = 0.0
    glr_age[r] = 0
    for f in range(pair_x.shape[1]):
        copy_vector(x_before[r], pair_x[r, f])
        copy_matrix(P_before[r], pair_P[r, f])
    length, width = history_innovation.shape[1], window_values.shape[2]
    seed = min(width - 1, length)
    depth = min(history_count[r], length)
    window_values[r] = 0.0
    window_present[r] = False
    for k in range(seed):
        slot = (history_count[r] + length - seed + k) % length  # oldest of the last seed first
        valid = k >= seed - depth
        for f in range(window_values.shape[1]):
            copy_vector(history_innovation[r, slot], window_values[r, f, width - seed + k])
            for i in range(window_present.shape[3]):
                window_present[r, f, width - seed + k, i] = valid and history_present[r, slot, i]
    eps_sum[r] = 0.0
    eps_terms[r] = 0
    eps[r] = np.nan
    scale_sum[r] = 0.0
    fading_sum[r] = 0.0
    bank_backlog[r] = min(reach - 1 + lookback, depth) + 1  # this step joins the history too


@kernel(inline=True)
def isolating_pair(
    r, z, u, A, B, H, D, R, R_pinv, H_pinv, DHt_pinv, has_noise, pair_x, pair_P,
    window_values, window_present, pair_innovation, correction_sq, scale, fading,
    eps_sum, scale_sum, fading_sum, eps_terms, eps,
):  # fmt: skip
    """The RKF/AKF step of isolating run r (``adaptive_pair``, eqs. 6-17) and the evidence it
    adds (``add_isolation_terms``)."""
    adaptive_pair(
        pair_x[r], pair_P[r], window_values[r], window_present[r], z[r], u[r],
        A, B, H, D, R, R_pinv, H_pinv, DHt_pinv, has_noise,
        pair_innovation[r], correction_sq[r], scale[r], fading[r],
    )  # fmt: skip
    add_isolation_terms(
        r, correction_sq, scale, fading, eps_sum, scale_sum, fading_sum, eps_terms, eps
    )


@kernel(inline=True)
def add_isolation_terms(
    r, correction_sq, scale, fading, eps_sum, scale_sum, fading_sum, eps_terms, eps
):  # fmt: skip
    """One more step of isolation evidence for run r (``BatchSupervisor._isolate``): eq. 21
    of the RKF and AKF into eq. 22's running mean, and the sums that name the channel in
    "paper" mode."""
    eps_terms[r] += 1
    for f in range(eps_sum.shape[1]):
        eps_sum[r, f] += correction_sq[r, f]
        eps[r, f] = eps_sum[r, f] / eps_terms[r]
    for i in range(scale_sum.shape[1]):
        scale_sum[r, i] += scale[r, i]
    for i in range(fading_sum.shape[1]):
        fading_sum[r, i] += fading[r, i]


@kernel()
def _slab(matrices, start, rows, columns):
    """The C-contiguous (rows, columns) view of ``matrices`` from ``start``, and its end."""
    end = start + rows * columns
    return matrices[start:end].reshape((rows, columns)), end


@kernel(inline=True)
def unstack(matrices, x, z, u):
    """A, B, H, K, S_inv, D, R, R_pinv, H_pinv, DHt_pinv: views of the flat buffer that holds
    them one after the other, each in C order (``compiled_step.Constants``), without copies."""
    n, N, p = x.shape[1], z.shape[1], u.shape[1]
    A, at = _slab(matrices, 0, n, n)
    B, at = _slab(matrices, at, n, p)
    H, at = _slab(matrices, at, N, n)
    K, at = _slab(matrices, at, n, N)
    S_inv, at = _slab(matrices, at, N, N)
    D, at = _slab(matrices, at, n, n)
    R, at = _slab(matrices, at, N, N)
    R_pinv, at = _slab(matrices, at, N, N)
    H_pinv, at = _slab(matrices, at, n, N)
    DHt_pinv, _ = _slab(matrices, at, N, n)
    return A, B, H, K, S_inv, D, R, R_pinv, H_pinv, DHt_pinv


@kernel()
def case(
    r, z, u, limit, initialised, mode, unknown_steps, last_z, seen, missing_steps,
    frozen_steps, dropout_limit, frozen_limit,
):  # fmt: skip
    """Which compiled case run r's step is, checked before any state changes: STEADY (every
    channel present, in range and moving, none counted by a screen), SCREENED (a nominal run
    whose dropout or stuck screen counts a channel, missing or repeating, without changing any
    channel's state this step: no dropout, stuck or restored to report), or 0 (the general
    step's, in numpy). Both need the run initialised and every input known and in range;
    NaN is a missing channel, any other value beyond ``limit`` a refused step."""
    if not initialised[r]:
        return 0
    for k in range(u.shape[1]):
        if not abs(u[r, k]) <= limit or unknown_steps[r, k] != 0:
            return 0
    steady = True
    for i in range(z.shape[1]):
        value = z[r, i]
        if value != value:
            steady = False
        elif not abs(value) <= limit:
            return 0
        elif value == last_z[r, i] or missing_steps[r, i] != 0 or frozen_steps[r, i] != 0:
            steady = False
    if steady:
        return STEADY
    if mode[r] != NOMINAL or _screens_change(
        r, z, last_z, seen, missing_steps, frozen_steps, dropout_limit, frozen_limit
    ):
        return 0
    return SCREENED


@kernel()
def _counts_after(value, last_value, seen, missing, frozen):
    """A channel's dropout and stuck counts after a step with ``value`` (NaN: missing), as
    ``BatchSupervisor._track_dropouts`` and ``_screen_frozen`` count: steps missing since it
    was first seen, and steps repeating the last value exactly."""
    present = value == value
    return (
        missing + 1 if not present and seen else 0,
        frozen + 1 if present and value == last_value else 0,
    )


@kernel()
def _fires(before, after, limit):
    """A count reaching its limit (dropout, stuck), or ending after it (restored), as
    ``BatchSupervisor._count_condition``."""
    return after == limit or (before >= limit and after == 0)


@kernel()
def _screens_change(r, z, last_z, seen, missing_steps, frozen_steps, dropout_limit, frozen_limit):
    """Whether a screen would fire for run r this step."""
    for i in range(z.shape[1]):
        missing, frozen = _counts_after(
            z[r, i], last_z[r, i], seen[r, i], missing_steps[r, i], frozen_steps[r, i]
        )
        if _fires(missing_steps[r, i], missing, dropout_limit):
            return True
        if frozen_limit and _fires(frozen_steps[r, i], frozen, frozen_limit):
            return True
    return False


@kernel()
def ready_runs(
    z, u, limit, initialised, mode, unknown_steps, last_z, seen, missing_steps, frozen_steps,
    dropout_limit, frozen_limit,
):  # fmt: skip
    """The runs in a compiled case (see ``case``), as indices."""
    chosen = np.empty(z.shape[0], dtype=np.int64)
    count = 0
    for r in range(z.shape[0]):
        if case(
            r, z, u, limit, initialised, mode, unknown_steps, last_z, seen, missing_steps,
            frozen_steps, dropout_limit, frozen_limit,
        ):  # fmt: skip
            chosen[count] = r
            count += 1
    return chosen[:count]


@kernel(inline=True)
def screen(r, z, last_z, seen, missing_steps, frozen_steps, frozen_limit, usable):
    """A SCREENED step's screens (``BatchSupervisor._track_dropouts``, ``_screen_frozen``;
    ``case`` checked that no channel changes state): the counts, the channels seen and the
    last values of run r; the channels usable this step (present, not stuck) into ``usable``."""
    for i in range(z.shape[1]):
        value = z[r, i]
        present = value == value
        missing, frozen = _counts_after(
            value, last_z[r, i], seen[r, i], missing_steps[r, i], frozen_steps[r, i]
        )
        seen[r, i] = seen[r, i] or present
        missing_steps[r, i] = missing
        usable[i] = present
        if frozen_limit:
            last_z[r, i] = value if present else np.nan
            frozen_steps[r, i] = frozen
            usable[i] = present and frozen < frozen_limit


@kernel(inline=True)
def begin_run(
    r, z, u, A, B, H, K, S_inv, D, R, fixed_P, P_scale, mode, age, x_before, P_before,
    okf_x, okf_P, okf_steady, okf_innovation, okf_whitened, okf_nqi, okf_dof, okf_fast_path,
    pair_x, last_z, seen, u_last,
):  # fmt: skip
    """What every steady run does first: count the step, keep the inputs, screen the values,
    and run the OKF (from the active filter's estimate while a fault is handled, which is the
    clearing test's restart): with the steady gain at the Riccati fixed point, else the full
    covariance update until P reaches it (``_nominal_filter``). Returns its NQI (eq. 18);
    x_before[r], P_before[r] keep the start point."""
    age[r] += 1
    copy_vector(u[r], u_last[r])  # the last known input, held if lost (``state.Inputs``)
    if mode[r] == NOMINAL:
        copy_vector(okf_x[r], x_before[r])
    else:  # the RKF while isolating, as the reported estimate
        copy_vector(pair_x[r, AKF if mode[r] == ACTUATOR_FAULT else RKF], x_before[r])
    copy_matrix(okf_P[r], P_before[r])
    fast = okf_steady[r]  # the fast path this step: P at the fixed point before it
    if fast:
        nqi = steady_okf(
            x_before[r], z[r], u[r], A, B, H, K, S_inv, okf_x[r], okf_innovation[r],
            okf_whitened[r],
        )  # fmt: skip
    else:
        nqi = converging_okf(
            x_before[r], P_before[r], z[r], u[r], A, B, H, D, R, okf_x[r], okf_P[r],
            okf_innovation[r],
        )  # fmt: skip
        okf_steady[r] = np.abs(okf_P[r] - fixed_P).max() <= 1e-9 * P_scale
    okf_nqi[r], okf_dof[r], okf_fast_path[r] = nqi, z.shape[1], fast
    for i in range(z.shape[1]):
        last_z[r, i] = z[r, i]
        seen[r, i] = True
    return nqi


@kernel(inline=True)
def begin_screened_run(
    r, z, u, A, B, H, K, S_inv, D, R, fixed_P, P_scale, age, x_before, P_before,
    okf_x, okf_P, okf_steady, okf_innovation, okf_whitened, okf_nqi, okf_dof, okf_fast_path,
    u_last, usable,
):  # fmt: skip
    """``begin_run`` of a SCREENED run (nominal, its screens counted by ``screen``) over the
    ``usable`` channels: with the steady gain at the fixed point while every channel is usable
    (one that repeats, still counted), else the full covariance update over those channels, as
    ``_nominal_filter``. Returns its NQI and channel count. (A function of its own: a mask
    argument in ``begin_run`` made the steady kernel 13 to 18 % slower for every run, the
    arithmetic the same; measure the steady kernel after changing either.)"""
    age[r] += 1
    copy_vector(u[r], u_last[r])
    copy_vector(okf_x[r], x_before[r])
    copy_matrix(okf_P[r], P_before[r])
    if okf_steady[r] and usable.all():
        nqi = steady_okf(
            x_before[r], z[r], u[r], A, B, H, K, S_inv, okf_x[r], okf_innovation[r],
            okf_whitened[r],
        )  # fmt: skip
        okf_nqi[r], okf_dof[r], okf_fast_path[r] = nqi, z.shape[1], True
        return nqi, z.shape[1]
    x_prior, P_prior = okf_prior(x_before[r], P_before[r], u[r], A, B, D)
    N = z.shape[1]
    Hm, Rm, zm = np.empty(H.shape), np.empty((N, N)), np.empty(N)
    dof = masked_rows(H, R, z[r], usable, Hm, Rm, zm)
    _, nqi = update(x_prior, P_prior, zm, Hm, Rm, okf_x[r], okf_P[r], okf_innovation[r])
    okf_steady[r] = np.abs(okf_P[r] - fixed_P).max() <= 1e-9 * P_scale
    okf_nqi[r], okf_dof[r], okf_fast_path[r] = nqi, dof, False
    return nqi, dof


@kernel(inline=True)
def detect(
    r, nqi, dof, detector_nqi, detector_dof, detector_widths, detector_tables,
    glr_threshold, glr_correlation, glr_age, glr_signature, glr_inverse_information, glr_work,
    whitened, fast_path, statistic, threshold,
):  # fmt: skip
    """Eqs. 18-20 for nominal run r: its NQI into the windows, their sums and the GLR, whichever
    is nearer its threshold, into statistic[r], threshold[r]; returns how many steps back the
    evidence reaches (window width or GLR onset age)."""
    window_push(detector_nqi[r], detector_dof[r], nqi, dof)
    stat, thr, reach = window_statistic(
        detector_nqi[r], detector_dof[r], detector_widths, detector_tables
    )
    if glr_correlation.shape[2] and not fast_path[r]:
        # the GLR's signatures assume the steady gain: off the fast path it restarts
        glr_correlation[r] = 0.0
        glr_age[r] = 0
    elif glr_correlation.shape[2]:
        glr_age[r] += 1
        glr_stat, _, onset = glr_run(
            glr_correlation[r], glr_age[r], whitened[r], glr_signature, glr_inverse_information,
            glr_work,
        )  # fmt: skip
        if glr_stat * thr > stat * glr_threshold:  # NaN (0 * inf): not closer
            stat, thr, reach = glr_stat, glr_threshold, onset
    statistic[r], threshold[r] = stat, thr
    return reach


@kernel(inline=True)
def converging_okf(x_before, P_before, z, u, A, B, H, D, R, x, P, innovation):
    """Eqs. 1-5 with the full covariance update, every channel present; returns the NQI."""
    x_prior, P_prior = okf_prior(x_before, P_before, u, A, B, D)
    _, nqi = update(x_prior, P_prior, z, H, R, x, P, innovation)
    return nqi


@kernel(inline=True)
def okf_prior(x_before, P_before, u, A, B, D):
    """Eqs. 1 and 5: x(j/j-1) = A x + B u, P(j/j-1) = A P A^T + D."""
    n = A.shape[0]
    x_prior, Bu, P_prior = np.empty(n), np.empty(n), np.empty((n, n))
    _matvec(A, x_before, x_prior)
    _matvec(B, u, Bu)
    for i in range(n):
        x_prior[i] += Bu[i]
    predict_covariance(P_before, A, D, P_prior)
    return x_prior, P_prior


@kernel(inline=True)
def end_run(
    r, z, u, x_before, P_before, okf_innovation, history_x, history_P, history_z,
    history_present, history_u, history_u_var, history_innovation, history_count,
):  # fmt: skip
    """The step joins the run's history ring (what the bank replays and eq. 6's windows are
    seeded from)."""
    slot = history_count[r] % history_x.shape[1]
    copy_vector(x_before[r], history_x[r, slot])
    copy_matrix(P_before[r], history_P[r, slot])
    copy_vector(z[r], history_z[r, slot])
    history_present[r, slot] = True
    copy_vector(u[r], history_u[r, slot])
    history_u_var[r, slot] = 0.0
    copy_vector(okf_innovation[r], history_innovation[r, slot])
    history_count[r] += 1


@kernel(inline=True)
def leave_out_unusable(r, z, history_z, history_present, history_count, usable):
    """After ``end_run`` of a SCREENED run: its history entry without the channels it left out
    (zero in z, not present)."""
    slot = (history_count[r] - 1) % history_z.shape[1]
    for i in range(z.shape[1]):
        if not usable[i]:
            history_z[r, slot, i] = 0.0
            history_present[r, slot, i] = False


@kernel()
def report_active(
    r, code, okf_x, okf_P, okf_steady, okf_innovation, pair_x, pair_P, pair_innovation,
    steady_std, active_x, active_std, active_innovation,
):  # fmt: skip
    """The estimate, std and innovation of the filter in use (the result's view of run r)."""
    if code == NOMINAL:
        copy_vector(okf_x[r], active_x[r])
        copy_vector(okf_innovation[r], active_innovation[r])
        if okf_steady[r]:
            copy_vector(steady_std, active_std[r])
            return
        for i in range(active_std.shape[1]):
            active_std[r, i] = np.sqrt(max(okf_P[r, i, i], 0.0))
        return
    slot = AKF if code == ACTUATOR_FAULT else RKF
    copy_vector(pair_x[r, slot], active_x[r])
    copy_vector(pair_innovation[r, slot], active_innovation[r])
    for i in range(active_std.shape[1]):
        active_std[r, i] = np.sqrt(max(pair_P[r, slot, i, i], 0.0))
