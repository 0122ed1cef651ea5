"""GLR step-bias test (fdi_service/estimation/glr.py), beyond the paper.

The innovation signatures are checked against a steady-state Kalman filter run on noise-free
data with a step bias, and the statistic against its chi-square(1) law under no fault.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from fdi_service.estimation.glr import BiasGLR, signatures
from fdi_service.model.linear_model import LinearModel


def small_model(H: np.ndarray | None = None) -> LinearModel:
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.1], [0.05, 0.0, 0.95]])
    B = np.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.05, 0.1, 0.0]])  # input 2 moves nothing
    H = np.eye(3) if H is None else H
    N = H.shape[0]
    return LinearModel(
        A=A,
        B=B,
        G=np.eye(3),
        H=H,
        Q=np.diag([1e-3, 2e-3, 1e-3]),
        R=np.diag(np.linspace(1e-2, 2e-2, N)),
        dt=0.1,
        state_names=("a", "b", "c"),
        input_names=("e", "t", "dead"),
        measurement_names=tuple(f"s{i}" for i in range(N)),
    )


def steady_gain(model):
    """Steady-state gain and innovation covariance by iterating the Riccati recursion."""
    A, H, R, D = model.A, model.H, model.R, model.process_noise
    P = np.eye(model.n_states)
    for _ in range(3000):
        prior = A @ P @ A.T + D
        S = H @ prior @ H.T + R
        K = prior @ H.T @ np.linalg.inv(S)
        P = (np.eye(model.n_states) - K @ H) @ prior
    prior = A @ P @ A.T + D
    S = H @ prior @ H.T + R
    return prior @ H.T @ np.linalg.inv(S), S


def innovations_of_a_step_bias(model, K, length, sensor=None, actuator=None):
    """Run the steady-state filter on noise-free data: truth 0 plus a unit bias from t = 0.

    A sensor bias adds e_i to z(t); an input bias adds B_j over every interval, the first one
    ending at t = 0 (so x(0) = B_j already)."""
    n = model.n_states
    x = model.B[:, actuator].copy() if actuator is not None else np.zeros(n)
    estimate = np.zeros(n)  # x(t/t-1)
    out = []
    for _ in range(length):
        z = model.H @ x
        if sensor is not None:
            z[sensor] += 1.0
        innovation = z - model.H @ estimate
        out.append(innovation)
        estimate = model.A @ (estimate + K @ innovation)
        if actuator is not None:
            x = model.A @ x + model.B[:, actuator]
    return np.array(out)


@pytest.mark.parametrize(
    "H",
    [None, np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]])],
    ids=["H=I", "tall H"],
)
def test_signatures_are_the_innovations_of_a_step_bias(H):
    model = small_model(H)
    K, _ = steady_gain(model)
    length = 15
    sig, names = signatures(model, K, length)
    N = model.n_measurements
    assert names == [*model.measurement_names, "e", "t"]  # no signature for a dead input
    for i in range(N):
        np.testing.assert_allclose(
            sig[i], innovations_of_a_step_bias(model, K, length, sensor=i), atol=1e-12
        )
    for h, j in enumerate((0, 1)):
        np.testing.assert_allclose(
            sig[N + h], innovations_of_a_step_bias(model, K, length, actuator=j), atol=1e-12
        )


def test_glr_finds_a_noise_free_bias_with_its_onset_age():
    model = small_model()
    K, S = steady_gain(model)
    S_inv = np.linalg.inv(S)
    length = 12
    glr = BiasGLR.create(model, K, S_inv, runs=2, length=length, probability=1e-6)
    # run 0: channel s1 biased by 0.3 from the first push; run 1: input t by 0.5
    sensor = 0.3 * innovations_of_a_step_bias(model, K, length, sensor=1)
    actuator = 0.5 * innovations_of_a_step_bias(model, K, length, actuator=1)
    for step in range(7):
        whitened = np.stack([sensor[step], actuator[step]]) @ S_inv
        statistic, hypothesis, age = glr.push(np.arange(2), whitened)
    np.testing.assert_array_equal(hypothesis, [1, 4])  # s1; e, t follow the 3 sensors
    np.testing.assert_array_equal(age, [7, 7])
    d = glr.information[[1, 4], 6]
    np.testing.assert_allclose(statistic, [0.3**2 * d[0], 0.5**2 * d[1]], rtol=1e-10)


def test_glr_threshold_shares_the_probability_over_hypotheses_and_ages():
    model = small_model()
    K, S = steady_gain(model)
    glr = BiasGLR.create(model, K, np.linalg.inv(S), runs=1, length=20, probability=1e-7)
    assert glr.threshold == pytest.approx(chi2.isf(1e-7 / (5 * 20), 1))


def test_glr_statistic_is_chi2_one_under_no_fault():
    model = small_model()
    K, S = steady_gain(model)
    S_inv = np.linalg.inv(S)
    runs, length = 4000, 6
    glr = BiasGLR.create(model, K, S_inv, runs=runs, length=length, probability=1e-3)
    rng = np.random.default_rng(0)
    L = np.linalg.cholesky(S)
    everyone = np.arange(runs)
    for _ in range(length):
        innovation = rng.normal(size=(runs, 3)) @ L.T  # white, covariance S
        glr.push(everyone, innovation @ S_inv)
    per_test = glr.correlation**2 / glr.information  # (runs, hypotheses, ages)
    means = per_test.mean(axis=0)
    np.testing.assert_allclose(means, 1.0, atol=0.1)  # chi2(1) has mean 1
    rate = np.mean(per_test[:, 0, -1] > chi2.isf(0.05, 1))
    assert 0.04 < rate < 0.06


def test_reset_forgets_only_the_runs_given():
    model = small_model()
    K, S = steady_gain(model)
    glr = BiasGLR.create(model, K, np.linalg.inv(S), runs=2, length=5, probability=1e-3)
    glr.push(np.arange(2), np.ones((2, 3)))
    glr.reset(np.array([0]))
    assert np.all(glr.correlation[0] == 0) and np.any(glr.correlation[1] != 0)
    np.testing.assert_array_equal(glr.age, [0, 1])
    _, _, age = glr.push(np.arange(2), np.ones((2, 3)))
    assert age[0] == 1  # run 0: only the newest onset is valid after the reset
    assert age[1] in (1, 2)
