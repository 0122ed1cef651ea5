"""Kalman filter steps, paper eqs. 1-5 and 18 (fdi_service/estimation/kalman.py).

Small cases are computed by hand; larger ones against a plain loop-and-inverse Kalman filter
written here, which drops missing channels by deleting rows instead of masking them.
"""

from __future__ import annotations

import numpy as np
import pytest
from _compare import assert_close, assert_equal
from hypothesis import given, settings
from hypothesis import strategies as st

from fdi_service.estimation.kalman import (
    masked_noise,
    predict_covariance,
    predict_state,
    robust_solve,
    update,
)

FAST = settings(max_examples=25, deadline=None)


def reference_update(x_prior, P_prior, z, present, H, R):
    """Textbook update over the present rows only: K = P H^T (H P H^T + R)^-1 (eqs. 1-4)."""
    rows = np.flatnonzero(present)
    Hp, Rp = H[rows], R[np.ix_(rows, rows)]
    innovation = z[rows] - Hp @ x_prior
    S = Hp @ P_prior @ Hp.T + Rp
    S_inv = np.linalg.inv(S)
    K = P_prior @ Hp.T @ S_inv
    x = x_prior + K @ innovation
    P = (np.eye(len(x_prior)) - K @ Hp) @ P_prior
    nqi = float(innovation @ S_inv @ innovation)
    return x, 0.5 * (P + P.T), innovation, nqi


def random_spd(rng, n, scale=1.0):
    M = rng.normal(size=(n, n))
    return scale * (M @ M.T + n * np.eye(n))


# ----------------------------------------------------------------------------- by hand


def test_one_state_update_by_hand():
    # x(j/j-1) = 1, P(j/j-1) = 2, z = 3, H = 1, R = 1:
    # Delta = 2, P_Delta = 3, K = 2/3, x = 1 + 4/3, P = (1 - K) P = 2/3, NQI = 4/3.
    out = update(
        np.array([1.0]),
        np.array([[2.0]]),
        np.array([3.0]),
        np.array([True]),
        np.array([[1.0]]),
        np.array([[1.0]]),
    )
    assert out.innovation == pytest.approx([2.0])
    assert out.x == pytest.approx([7.0 / 3.0])
    assert out.P[0, 0] == pytest.approx(2.0 / 3.0)
    assert float(out.nqi) == pytest.approx(4.0 / 3.0)
    assert out.correction == pytest.approx([4.0 / 3.0])
    assert float(out.dof) == 1


def two_state_prior():
    # A = [[1, 1], [0, 1]], B = [0, 1]^T, x(j-1/j-1) = [1, 0], u = 1, P(j-1/j-1) = I,
    # G Q G^T = diag(0, 1):  x(j/j-1) = [1, 1],  P(j/j-1) = A A^T + D = [[2, 1], [1, 2]].
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.0], [1.0]])
    x_prior = predict_state(np.array([1.0, 0.0]), A, B @ np.array([1.0]))
    P_prior = predict_covariance(np.eye(2), A, np.diag([0.0, 1.0]))
    return x_prior, P_prior


def test_prediction_eq5_by_hand():
    x_prior, P_prior = two_state_prior()
    assert x_prior == pytest.approx([1.0, 1.0])
    np.testing.assert_allclose(P_prior, [[2.0, 1.0], [1.0, 2.0]])


def test_two_state_one_sensor_by_hand():
    # H = [1, 0], R = 1, z = 2: Delta = 1, P_Delta = 3, K = [2, 1]/3,
    # x = [5/3, 4/3], P = P - K P_Delta K^T = [[2/3, 1/3], [1/3, 5/3]], NQI = 1/3.
    x_prior, P_prior = two_state_prior()
    out = update(
        x_prior, P_prior, np.array([2.0]), np.array([True]), np.array([[1.0, 0.0]]), np.eye(1)
    )
    assert out.x == pytest.approx([5.0 / 3.0, 4.0 / 3.0])
    np.testing.assert_allclose(out.P, [[2 / 3, 1 / 3], [1 / 3, 5 / 3]], atol=1e-14)
    assert float(out.nqi) == pytest.approx(1.0 / 3.0)


def test_missing_channel_is_removed_exactly():
    # H = I, R = diag(1, 4) with channel 2 missing is the one-sensor case above; the missing
    # channel's value (here a NaN) must not leak anywhere, its innovation reads 0.
    x_prior, P_prior = two_state_prior()
    R = np.array([[1.0, 0.5], [0.5, 4.0]])  # the cross term must go with the missing channel
    out = update(x_prior, P_prior, np.array([2.0, np.nan]), np.array([True, False]), np.eye(2), R)
    assert out.x == pytest.approx([5.0 / 3.0, 4.0 / 3.0])
    np.testing.assert_allclose(out.P, [[2 / 3, 1 / 3], [1 / 3, 5 / 3]], atol=1e-14)
    assert out.innovation == pytest.approx([1.0, 0.0])
    assert float(out.nqi) == pytest.approx(1.0 / 3.0)
    assert float(out.dof) == 1


def test_all_channels_missing_is_a_pure_prediction():
    x_prior, P_prior = two_state_prior()
    out = update(
        x_prior, P_prior, np.array([np.nan, np.nan]), np.zeros(2, bool), np.eye(2), np.eye(2)
    )
    np.testing.assert_array_equal(out.x, x_prior)
    np.testing.assert_allclose(out.P, P_prior)
    assert float(out.nqi) == 0.0 and float(out.dof) == 0


def test_masked_noise_puts_identity_on_missing_rows():
    R = np.array([[1.0, 0.2, 0.3], [0.2, 2.0, 0.4], [0.3, 0.4, 3.0]])
    out = masked_noise(R, np.array([True, False, True]))
    expected = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, 0.0], [0.3, 0.0, 3.0]])
    np.testing.assert_array_equal(out, expected)


def test_joseph_form_equals_the_textbook_forms_for_the_optimal_gain():
    rng = np.random.default_rng(3)
    n, N = 4, 3
    P_prior = random_spd(rng, n)
    H = rng.normal(size=(N, n))
    R = random_spd(rng, N, 0.1)
    x_prior = rng.normal(size=n)
    z = rng.normal(size=N)
    out = update(x_prior, P_prior, z, np.ones(N, bool), H, R)
    S = H @ P_prior @ H.T + R
    K = P_prior @ H.T @ np.linalg.inv(S)
    I_KH = np.eye(n) - K @ H
    np.testing.assert_allclose(out.P, I_KH @ P_prior @ I_KH.T + K @ R @ K.T, rtol=1e-10)
    np.testing.assert_allclose(out.P, I_KH @ P_prior, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.x, x_prior + K @ (z - H @ x_prior), rtol=1e-10)


def test_non_square_measurement_matrix_matches_reference():
    rng = np.random.default_rng(4)
    for n, N in ((3, 2), (2, 4)):
        P_prior = random_spd(rng, n)
        H = rng.normal(size=(N, n))
        R = random_spd(rng, N, 0.2)
        x_prior, z = rng.normal(size=n), rng.normal(size=N)
        present = np.ones(N, bool)
        present[0] = False
        out = update(x_prior, P_prior, z, present, H, R)
        x, P, innovation, nqi = reference_update(x_prior, P_prior, z, present, H, R)
        np.testing.assert_allclose(out.x, x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(out.P, P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out.innovation[present], innovation, rtol=1e-12)
        assert float(out.nqi) == pytest.approx(nqi, rel=1e-10)


def test_robust_solve_falls_back_per_member_when_one_is_singular():
    good = np.array([[2.0, 0.0], [0.0, 4.0]])
    singular = np.array([[1.0, 1.0], [1.0, 1.0]])
    S = np.stack([good, singular])
    rhs = np.array([[[2.0], [4.0]], [[2.0], [2.0]]])
    out = robust_solve(S, rhs)
    np.testing.assert_allclose(out[0], [[1.0], [1.0]])
    # minimum-norm least-squares solution of x1 + x2 = 2
    np.testing.assert_allclose(out[1], [[1.0], [1.0]])


def test_zero_noise_singular_innovation_covariance_gives_finite_result():
    # R = 0 and a P that does not see channel 2: P_Delta singular; the step must stay finite.
    P_prior = np.diag([1.0, 0.0])
    out = update(
        np.zeros(2), P_prior, np.array([1.0, 0.0]), np.ones(2, bool), np.eye(2), 0 * P_prior
    )
    assert np.all(np.isfinite(out.x)) and np.all(np.isfinite(out.P))
    assert out.x[0] == pytest.approx(1.0)


def test_batched_update_equals_member_by_member():
    rng = np.random.default_rng(5)
    runs, n, N = 4, 3, 3
    P = np.stack([random_spd(rng, n) for _ in range(runs)])
    x, z = rng.normal(size=(runs, n)), rng.normal(size=(runs, N))
    mask = rng.random((runs, N)) > 0.3
    H, R = rng.normal(size=(N, n)), random_spd(rng, N, 0.1)
    batch = update(x, P, z, mask, H, R)
    for r in range(runs):
        one = update(x[r], P[r], z[r], mask[r], H, R)
        np.testing.assert_allclose(batch.x[r], one.x, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(batch.P[r], one.P, rtol=1e-12, atol=1e-14)
        assert float(batch.nqi[r]) == pytest.approx(float(one.nqi), rel=1e-12)


# ------------------------------------------------------------------------- properties


@st.composite
def filter_problems(draw):
    n = draw(st.integers(1, 4))
    N = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2**32 - 1))
    steps = draw(st.integers(50, 300))
    missing_rate = draw(st.sampled_from([0.0, 0.2, 0.6]))
    return n, N, seed, steps, missing_rate


@FAST
@given(filter_problems())
def test_covariance_stays_symmetric_positive_definite_and_matches_reference(problem):
    n, N, seed, steps, missing_rate = problem
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 1.05 / max(np.abs(np.linalg.eigvals(A)).max(), 1e-9)  # slightly unstable on purpose
    H = rng.normal(size=(N, n))
    D = np.diag(rng.uniform(1e-4, 1e-1, n))
    R = np.diag(rng.uniform(1e-3, 1.0, N))
    x, P = np.zeros(n), np.eye(n)
    x_ref, P_ref = x.copy(), P.copy()
    truth = rng.normal(size=n)
    for j in range(steps):
        truth = A @ truth + rng.multivariate_normal(np.zeros(n), D)
        z = H @ truth + rng.normal(size=N) * np.sqrt(np.diag(R))
        if 100 <= j < 150:
            z[0] += 50.0  # a large sensor fault: the innovations are wild, P must not care
        present = rng.random(N) >= missing_rate
        z[~present] = np.nan
        out = update(predict_state(x, A, 0.0), predict_covariance(P, A, D), z, present, H, R)
        x, P = out.x, out.P
        assert_equal(P, P.T)
        np.linalg.cholesky(P)  # raises if not positive definite
        if present.any():
            ref = reference_update(A @ x_ref, A @ P_ref @ A.T + D, z, present, H, R)
            x_ref, P_ref = ref[0], ref[1]
            assert float(out.nqi) == pytest.approx(ref[3], rel=1e-6, abs=1e-9)
        else:
            x_ref, P_ref = A @ x_ref, A @ P_ref @ A.T + D
        scale = max(np.abs(P_ref).max(), 1.0)
        assert_close(P, P_ref, rtol=1e-6, atol=1e-9 * scale)
        x_scale = max(np.abs(x_ref).max(), 1.0)
        assert_close(x, x_ref, rtol=1e-6, atol=1e-8 * x_scale)
