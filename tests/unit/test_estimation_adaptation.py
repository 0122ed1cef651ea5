"""R- and Q-adaptation, paper eqs. 6-17 (fdi_service/estimation/adaptation.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fdi_service.estimation.adaptation import (
    InnovationWindow,
    fading_factors,
    scale_factors,
    scaled_noise,
)

FAST = settings(max_examples=40, deadline=None)


def full_counts(N: int, M: int) -> np.ndarray:
    return np.full((N, N), float(M))


# ------------------------------------------------------------------------------ eq. 6


def test_window_sample_covariance_eq6_by_hand():
    window = InnovationWindow.empty((), width=2, channels=2)
    window.push(np.array([1.0, 2.0]), np.array([True, True]))
    window.push(np.array([3.0, -1.0]), np.array([True, True]))
    cov, counts = window.sample_covariance()
    # ([1 2; 2 4] + [9 -3; -3 1]) / 2
    np.testing.assert_allclose(cov, [[5.0, -0.5], [-0.5, 2.5]])
    np.testing.assert_array_equal(counts, full_counts(2, 2))


def test_window_slides_and_forgets_the_oldest():
    window = InnovationWindow.empty((), width=2, channels=1)
    for value in (10.0, 1.0, 3.0):
        window.push(np.array([value]), np.array([True]))
    cov, _ = window.sample_covariance()
    assert cov[0, 0] == pytest.approx((1.0 + 9.0) / 2.0)


def test_window_with_missing_channel_averages_over_samples_present():
    window = InnovationWindow.empty((), width=2, channels=2)
    window.push(np.array([1.0, 2.0]), np.array([True, True]))
    window.push(np.array([3.0, 99.0]), np.array([True, False]))  # 99 must be ignored
    cov, counts = window.sample_covariance()
    np.testing.assert_allclose(cov, [[5.0, 2.0], [2.0, 4.0]])
    np.testing.assert_array_equal(counts, [[2.0, 1.0], [1.0, 1.0]])


def test_window_is_batched_per_member():
    window = InnovationWindow.empty((2, 3), width=4, channels=2)
    rng = np.random.default_rng(0)
    pushed = rng.normal(size=(5, 2, 3, 2))
    for innovation in pushed:
        window.push(innovation, np.ones((2, 3, 2), bool))
    cov, _ = window.sample_covariance()
    for a in range(2):
        for b in range(3):
            last = pushed[-4:, a, b]
            np.testing.assert_allclose(cov[a, b], last.T @ last / 4, rtol=1e-12)


# --------------------------------------------------------------------------- eqs. 8-10


def test_scale_factors_eq8_to_10_by_hand():
    sample = np.array([[5.0, -0.5], [-0.5, 2.5]])
    predicted = np.eye(2)  # H P(j/j-1) H^T
    R = np.diag([2.0, 0.5])
    s = scale_factors(sample, full_counts(2, 2), predicted, np.linalg.inv(R))
    # (5 - 1) / 2 = 2, (2.5 - 1) / 0.5 = 3
    np.testing.assert_allclose(s, [2.0, 3.0])


def test_scale_factors_are_floored_at_one_eq10():
    sample = np.diag([1.2, 0.1])  # S_11 = 0.2 / 1 < 1, S_22 negative
    s = scale_factors(sample, full_counts(2, 5), np.eye(2), np.eye(2))
    np.testing.assert_array_equal(s, [1.0, 1.0])


def test_scale_factors_with_correlated_noise_match_eq8_literally():
    rng = np.random.default_rng(1)
    N = 3
    M = rng.normal(size=(N, N))
    R = M @ M.T + np.eye(N)
    predicted = np.diag([0.3, 0.2, 0.1])
    innovations = rng.normal(size=(10, N)) * 3.0
    sample = innovations.T @ innovations / 10
    S = (sample - predicted) @ np.linalg.inv(R)
    expected = np.maximum(1.0, np.diag(S))
    got = scale_factors(sample, full_counts(N, 10), predicted, np.linalg.pinv(R))
    np.testing.assert_allclose(got, expected, rtol=1e-10)


def test_scale_factor_of_channel_without_data_or_noise_is_one():
    sample = np.diag([9.0, 9.0, 9.0])
    counts = np.diag([4.0, 0.0, 4.0])  # channel 1: no sample in the window
    R_pinv = np.linalg.pinv(np.diag([1.0, 1.0, 0.0]))  # channel 2: zero noise, cannot scale
    s = scale_factors(sample, counts, np.zeros((3, 3)), R_pinv)
    np.testing.assert_array_equal(s, [9.0, 1.0, 1.0])


def test_scale_factor_recovers_the_scale_of_eq7():
    # If the sample covariance is exactly H P H^T + s R (eq. 7), eq. 8 gives back s.
    R = np.diag([0.5, 2.0, 1.0])
    predicted = np.diag([0.1, 0.4, 0.2])
    true_s = np.array([1.0, 7.5, 30.0])
    sample = predicted + np.diag(true_s) @ R
    s = scale_factors(sample, full_counts(3, 10), predicted, np.linalg.inv(R))
    np.testing.assert_allclose(s, true_s, rtol=1e-12)


# -------------------------------------------------------------------------- eqs. 13-16


def eq14(sample, APA, R, D):
    """Eq. 14 with plain inverses: Psi = [S_Delta - A P A^T - R] (G Q G^T)^-1."""
    return (sample - APA - R) @ np.linalg.inv(D)


def test_fading_factors_eq14_by_hand():
    sample = np.diag([3.0, 1.2])
    APA = np.eye(2)
    R = np.diag([0.5, 0.5])
    D = np.diag([0.25, 1.0])
    H = np.eye(2)
    phi = fading_factors(
        sample, full_counts(2, 10), APA, R, np.linalg.pinv(H), np.linalg.pinv(D @ H.T), np.diag(D)
    )
    # (3 - 1 - 0.5) / 0.25 = 6; (1.2 - 1 - 0.5) / 1 < 1 -> 1
    np.testing.assert_allclose(phi, [6.0, 1.0])


def test_eq13_with_identity_H_is_eq14():
    rng = np.random.default_rng(2)
    n = 4
    H = np.eye(n)
    M = rng.normal(size=(n, n))
    D = M @ M.T + np.eye(n)
    APA = np.diag(rng.uniform(0.1, 1.0, n))
    R = np.diag(rng.uniform(0.1, 1.0, n))
    sample = APA + R + np.diag(rng.uniform(0.0, 20.0, n))
    phi = fading_factors(
        sample, full_counts(n, 10), APA, R, np.linalg.pinv(H), np.linalg.pinv(D @ H.T), np.diag(D)
    )
    expected = np.maximum(1.0, np.diag(eq14(sample, APA, R, D)))
    np.testing.assert_allclose(phi, expected, rtol=1e-10)


def test_eq13_with_square_invertible_H_uses_plain_inverses():
    rng = np.random.default_rng(3)
    n = 3
    H = rng.normal(size=(n, n)) + 2 * np.eye(n)
    D = np.diag(rng.uniform(0.1, 1.0, n))
    APA = np.diag(rng.uniform(0.1, 1.0, n))
    R = np.diag(rng.uniform(0.1, 1.0, n))
    HAPAH = H @ APA @ H.T
    sample = HAPAH + R + 5.0 * np.eye(n)
    Psi = np.linalg.inv(H) @ (sample - HAPAH - R) @ np.linalg.inv(D @ H.T)
    phi = fading_factors(
        sample,
        full_counts(n, 10),
        HAPAH,
        R,
        np.linalg.pinv(H),
        np.linalg.pinv(D @ H.T),
        np.diag(D),
    )
    np.testing.assert_allclose(phi, np.maximum(1.0, np.diag(Psi)), rtol=1e-9)


def test_eq13_with_fewer_sensors_than_states_by_hand():
    # H measures states 0 and 1 of 3. H^+ = H^T, (D H^T)^+ = [[1/d0, 0, 0], [0, 1/d1, 0]], so
    # Psi_ii = X_ii / d_i for the measured states and 0 (factor 1) for the unmeasured one.
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    D = np.diag([0.5, 0.25, 2.0])
    X = np.array([[3.0, 0.7], [0.7, 1.0]])  # S_Delta - H A P A^T H^T - R
    R = np.diag([0.1, 0.1])
    propagated = np.diag([0.2, 0.3])
    sample = X + propagated + R
    phi = fading_factors(
        sample,
        full_counts(2, 10),
        propagated,
        R,
        np.linalg.pinv(H),
        np.linalg.pinv(D @ H.T),
        np.diag(D),
    )
    np.testing.assert_allclose(phi, [6.0, 4.0, 1.0], rtol=1e-12)


def test_eq13_with_more_sensors_than_states_recovers_the_fading_matrix():
    # Tall full-column-rank H: if S_Delta = H (A P A^T + Psi D) H^T + R (eq. 12) with diagonal
    # Psi, the least-squares inverses of eq. 13 give Psi back exactly.
    rng = np.random.default_rng(4)
    n, N = 3, 5
    H = rng.normal(size=(N, n))
    D = np.diag([0.2, 0.5, 1.0])
    APA = np.diag([0.3, 0.1, 0.2])
    R = np.diag(rng.uniform(0.1, 0.5, N))
    true_phi = np.array([1.0, 4.0, 12.0])
    sample = H @ (APA + np.diag(true_phi) @ D) @ H.T + R
    phi = fading_factors(
        sample,
        full_counts(N, 10),
        H @ APA @ H.T,
        R,
        np.linalg.pinv(H),
        np.linalg.pinv(D @ H.T),
        np.diag(D),
    )
    np.testing.assert_allclose(phi, true_phi, rtol=1e-9)


def test_fading_factor_of_state_without_process_noise_is_one():
    D = np.diag([1.0, 0.0])
    H = np.eye(2)
    sample = np.diag([10.0, 10.0])
    phi = fading_factors(
        sample,
        full_counts(2, 10),
        np.zeros((2, 2)),
        np.zeros((2, 2)),
        np.linalg.pinv(H),
        np.linalg.pinv(D @ H.T),
        np.diag(D),
    )
    np.testing.assert_array_equal(phi, [10.0, 1.0])


def test_fading_factors_are_one_with_an_empty_window():
    H = np.eye(2)
    D = np.eye(2)
    phi = fading_factors(
        np.zeros((2, 2)),
        np.zeros((2, 2)),
        -5 * np.eye(2),  # would give Psi = 5 if the empty window were used
        np.zeros((2, 2)),
        H,
        D,
        np.diag(D),
    )
    np.testing.assert_array_equal(phi, [1.0, 1.0])


# ---------------------------------------------------------------------- eqs. 11, 17


def test_scaled_noise_is_the_product_for_diagonal_covariance():
    R = np.diag([0.5, 2.0, 1.0])
    f = np.array([3.0, 1.0, 10.0])
    np.testing.assert_allclose(scaled_noise(R, f), np.diag(f) @ R)


def test_scaled_noise_is_symmetric_for_full_covariance():
    C = np.array([[1.0, 0.5], [0.5, 2.0]])
    out = scaled_noise(C, np.array([4.0, 1.0]))
    np.testing.assert_allclose(out, [[4.0, 1.0], [1.0, 2.0]])


# -------------------------------------------------------------------------- properties

finite = st.floats(-1e6, 1e6, allow_nan=False)


@FAST
@given(
    arrays(float, (6, 3), elements=finite),
    arrays(float, (3, 3), elements=finite),
    arrays(bool, (6, 3)),
    # zero noise (pinv gives 0) or a sane variance; a subnormal one overflows 1/R to inf
    arrays(float, 3, elements=st.one_of(st.just(0.0), st.floats(1e-12, 1e3))),
)
def test_scale_factors_are_at_least_one(innovations, predicted, present, r_diag):
    window = InnovationWindow.empty((), width=6, channels=3)
    for value, mask in zip(innovations, present, strict=True):
        window.push(value, mask)
    cov, counts = window.sample_covariance()
    s = scale_factors(cov, counts, predicted, np.linalg.pinv(np.diag(r_diag)))
    assert s.shape == (3,)
    assert np.all(s >= 1.0)


@FAST
@given(
    arrays(float, (6, 2), elements=finite),
    arrays(float, (2, 2), elements=finite),
    arrays(bool, (6, 2)),
    arrays(float, (3, 3), elements=st.floats(-3.0, 3.0)),
    arrays(float, (2, 3), elements=st.floats(-3.0, 3.0)),
)
def test_fading_factors_are_at_least_one(innovations, propagated, present, G, H):
    window = InnovationWindow.empty((), width=6, channels=2)
    for value, mask in zip(innovations, present, strict=True):
        window.push(value, mask)
    cov, counts = window.sample_covariance()
    D = G @ G.T
    # the model's H and D H^T are fixed and sane: full rank at a scale a model has (an H of
    # subnormal entries, which hypothesis draws now and then, is well conditioned but has a
    # pseudo-inverse near 1e300 whose products overflow)
    smallest = [np.linalg.svd(m, compute_uv=False).min() for m in (H, D @ H.T)]
    assume(min(smallest) > 1e-6)
    phi = fading_factors(
        cov,
        counts,
        propagated,
        0.1 * np.eye(2),
        np.linalg.pinv(H),
        np.linalg.pinv(D @ H.T),
        np.diag(D),
    )
    assert phi.shape == (3,)
    assert np.all(phi >= 1.0)  # also false for NaN


@FAST
@given(
    arrays(float, 3, elements=st.floats(1.0, 1e4)),
    st.integers(0, 2**32 - 1),
)
def test_scaled_noise_stays_positive_semidefinite(factors, seed):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(3, 3))
    C = M @ M.T
    out = scaled_noise(C, factors)
    np.testing.assert_allclose(out, out.T, rtol=1e-14)
    assert np.linalg.eigvalsh(out).min() >= -1e-9 * np.abs(out).max()
