"""Isolation: eq. 22 and the hypothesis bank (fdi_service/estimation/isolation.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import block_diag

from fdi_service.estimation.isolation import (
    HypothesisBank,
    actuator_from_fading,
    log_sum_exp,
    paper_criterion,
)
from fdi_service.estimation.types import FaultClass
from fdi_service.model.linear_model import LinearModel

BIAS_STD, BIAS_INITIAL_STD = 0.05, 0.3


def small_model(extra_dead_input: bool = False) -> LinearModel:
    """3 states, 3 sensors (H = I), 2 inputs; optionally a third input that moves nothing."""
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.1], [0.05, 0.0, 0.95]])
    B = np.array([[0.1, 0.0], [0.0, 0.2], [0.05, 0.1]])
    inputs = ("e", "t")
    if extra_dead_input:
        B = np.concatenate([B, np.zeros((3, 1))], axis=1)
        inputs = ("e", "t", "dead")
    return LinearModel(
        A=A,
        B=B,
        G=np.eye(3),
        H=np.eye(3),
        Q=np.diag([1e-3, 2e-3, 1e-3]),
        R=np.diag([1e-2, 1e-2, 2e-2]),
        dt=0.1,
        state_names=("a", "b", "c"),
        input_names=inputs,
        measurement_names=("a", "b", "c"),
    )


def simulate(model, steps, seed, sensor_bias=None, input_gain=None, input_offset=None, start=0):
    """z[j] = H x(j) + v, u[j] = u(j-1) (white N(0, 1) commands). From step ``start`` on:
    sensor_bias=(channel, value) adds to z, input_gain=(input, k) scales B's column (loss of
    effectiveness), input_offset=(input, value) adds to the applied input (a surface offset)."""
    rng = np.random.default_rng(seed)
    n, p = model.n_states, model.n_inputs
    x = np.zeros(n)
    zs, us, u_prev = [], [], np.zeros(p)
    for j in range(steps):
        z = model.H @ x + rng.multivariate_normal(np.zeros(model.n_measurements), model.R)
        if sensor_bias and j >= start:
            z[sensor_bias[0]] += sensor_bias[1]
        zs.append(z)
        us.append(u_prev)
        u = rng.normal(0.0, 1.0, p)
        B, applied = model.B.copy(), u.copy()
        if input_gain and j >= start:
            B[:, input_gain[0]] *= input_gain[1]
        if input_offset and j >= start:
            applied[input_offset[0]] += input_offset[1]
        noise = rng.multivariate_normal(np.zeros(n), model.process_noise)
        x = model.A @ x + B @ applied + noise
        u_prev = u
    return np.array(zs), np.array(us)


def reference_filter(A_seq, Bu_seq, D, H, R, x0, P0, zs, used):
    """Plain KF over the channels in ``used``; returns x, P and the summed NQI and dof.

    ``A_seq`` is one transition matrix, or one per step (a time-varying model)."""
    x, P, nqi_sum, dof_sum = x0.copy(), P0.copy(), 0.0, 0
    rows = np.flatnonzero(used)
    Hp, Rp = H[rows], R[np.ix_(rows, rows)]
    if np.ndim(A_seq) == 2:
        A_seq = [A_seq] * len(zs)
    for A, Bu, z in zip(A_seq, Bu_seq, zs, strict=True):
        x, P = A @ x + Bu, A @ P @ A.T + D
        innovation = z[rows] - Hp @ x
        S_inv = np.linalg.inv(Hp @ P @ Hp.T + Rp)
        K = P @ Hp.T @ S_inv
        x, P = x + K @ innovation, (np.eye(len(x)) - K @ Hp) @ P
        nqi_sum += innovation @ S_inv @ innovation
        dof_sum += len(rows)
    return x, P, nqi_sum, dof_sum


# ---------------------------------------------------------------------------- eq. 22


def test_paper_criterion_eq22_divides_m_plus_one_terms_by_m():
    # eq. 22: (1/m) sum_{k=tau}^{tau+m} eps(k): m + 1 terms over m
    terms = np.arange(1.0, 22.0)  # 21 terms for m = 20
    assert paper_criterion(np.array(terms.sum()), 20) == pytest.approx(terms.sum() / 20)


def test_actuator_from_fading_picks_the_matching_column():
    B = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 1.0, 0.0]])  # input 2 moves nothing
    fading = np.array([[1.0, 6.0, 3.0], [4.0, 1.0, 1.0], [9.0, 9.0, 9.0]])
    np.testing.assert_array_equal(actuator_from_fading(fading, B), [1, 0, 1])


# ------------------------------------------------------------------------------ bank


def test_bank_hypotheses_are_none_each_sensor_and_each_live_input():
    bank = HypothesisBank(small_model(extra_dead_input=True), BIAS_STD, BIAS_INITIAL_STD)
    names = [(h.fault_class, h.name) for h in bank.hypotheses]
    assert names == [
        (None, "none"),
        (FaultClass.SENSOR, "a"),
        (FaultClass.SENSOR, "b"),
        (FaultClass.SENSOR, "c"),
        (FaultClass.ACTUATOR, "e"),
        (FaultClass.ACTUATOR, "t"),
    ]


def test_bank_filters_equal_their_reference_filters():
    model = small_model()
    zs, us = simulate(model, 30, seed=11)
    rng = np.random.default_rng(12)
    x0 = rng.normal(size=3) * 0.1
    P0 = np.diag([0.02, 0.03, 0.01])
    bank = HypothesisBank(model, BIAS_STD, BIAS_INITIAL_STD)
    state = bank.start(x0[None], P0[None])
    for z, u in zip(zs, us, strict=True):
        bank.step(state, z[None], np.ones((1, 3), bool), u[None])
    D, H, R = model.process_noise, model.H, model.R
    Bu = us @ model.B.T
    for k, hypothesis in enumerate(bank.hypotheses):
        if hypothesis.fault_class is FaultClass.ACTUATOR:
            # augmented state [x, theta_j, d_j]: the plant gets (1 + theta) u_j + d through B_j
            col = model.B[:, [hypothesis.index]]
            A_seq = [
                np.block([[model.A, col * u[hypothesis.index], col], [np.zeros((2, 3)), np.eye(2)]])
                for u in us
            ]
            ref = reference_filter(
                A_seq,
                np.concatenate([Bu, np.zeros((len(Bu), 2))], axis=1),
                block_diag(D, 0.01**2, BIAS_STD**2),
                np.concatenate([H, np.zeros((3, 2))], axis=1),
                R,
                np.append(x0, [0.0, 0.0]),
                block_diag(P0, 1.0, BIAS_INITIAL_STD**2),
                zs,
                np.ones(3, bool),
            )
            x_ref, P_ref = ref[0], ref[1]
        else:
            used = np.ones(3, bool)
            if hypothesis.fault_class is FaultClass.SENSOR:
                used[hypothesis.index] = False
            ref = reference_filter(model.A, Bu, D, H, R, x0, P0, zs, used)
            x_ref, P_ref = ref[0], ref[1]
            # the pad states of non-actuator hypotheses are inert
            assert np.all(state.x[0, k, 3:] == 0.0)
        np.testing.assert_allclose(state.x[0, k, : len(x_ref)], x_ref, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(
            state.P[0, k, : len(x_ref), : len(x_ref)], P_ref, rtol=1e-8, atol=1e-12
        )
        assert state.nqi_sum[0, k] == pytest.approx(ref[2], rel=1e-8)
        assert state.dof_sum[0, k] == ref[3]


def run_bank(model, zs, us):
    bank = HypothesisBank(model, BIAS_STD, BIAS_INITIAL_STD)
    # start from the truth-ish state of a converged filter: zero state, small covariance
    state = bank.start(np.zeros((1, 3)), np.diag([0.01, 0.01, 0.01])[None])
    for z, u in zip(zs, us, strict=True):
        bank.step(state, z[None], np.ones((1, 3), bool), u[None])
    best, confidence = bank.decide(state.nqi_sum, state.dof_sum)
    return bank.hypotheses[int(best[0])], float(confidence[0])


@pytest.mark.parametrize("channel", [0, 1, 2])
def test_bank_names_a_biased_sensor(channel):
    model = small_model()
    zs, us = simulate(model, 21, seed=20 + channel, sensor_bias=(channel, 0.8))
    hypothesis, confidence = run_bank(model, zs, us)
    assert (hypothesis.fault_class, hypothesis.index) == (FaultClass.SENSOR, channel)
    assert confidence > 0.9


@pytest.mark.parametrize("actuator", [0, 1])
def test_bank_names_an_actuator_with_an_offset(actuator):
    # A surface offset (hard-over, stuck at a constant while commanded about zero) adds
    # B_j d with constant d: exactly the bias hypothesis.
    model = small_model()
    for seed in range(5):
        zs, us = simulate(model, 21, seed=30 + seed, input_offset=(actuator, 1.0))
        hypothesis, confidence = run_bank(model, zs, us)
        assert (hypothesis.fault_class, hypothesis.index) == (FaultClass.ACTUATOR, actuator)
        assert confidence > 0.9


@pytest.mark.parametrize("actuator", [0, 1])
def test_bank_names_an_actuator_losing_effectiveness(actuator):
    model = small_model()
    correct = 0
    for seed in range(10):
        zs, us = simulate(model, 21, seed=50 + seed, input_gain=(actuator, 0.001))
        hypothesis, _ = run_bank(model, zs, us)
        correct += (hypothesis.fault_class, hypothesis.index) == (FaultClass.ACTUATOR, actuator)
    # Over 21 steps of this 3-state toy, input t (B column [0, 0.2, 0.1]) mostly moves state b,
    # so "sensor b is wrong" competes with it; measured: 10/10 for input e, 8/10 for input t.
    assert correct >= 8, f"named the actuator in {correct} of 10 runs"


def test_bank_confidence_is_low_without_a_fault():
    model = small_model()
    confidences = []
    for seed in range(5):
        zs, us = simulate(model, 21, seed=40 + seed)
        confidences.append(run_bank(model, zs, us)[1])
    # the nominal model explains fault-free data as well as any fault hypothesis does
    assert max(confidences) < 0.5


def test_bank_decision_survives_large_nqi_sums():
    dof = np.full((1, 6), 200.0)
    # none, sensors a b c, actuators e t: sensor c is by far the least inconsistent
    nqi = np.array([[9000.0, 8000.0, 7000.0, 2500.0, 6000.0, 5000.0]])
    with np.errstate(invalid="ignore"):
        best, confidence = HypothesisBank.decide(nqi, dof)
    assert int(best[0]) == 3
    assert np.isfinite(confidence[0]) and confidence[0] > 0.99


def test_bank_ranking_is_monotone_across_the_logsf_underflow_seam():
    # chi2.logsf(x, 200) is finite up to x = 2091 and -inf from 2092. Whatever replaces the
    # -inf values must keep the order: for equal dof a larger NQI sum is never more probable.
    # (A Wilson-Hilferty fallback gives log p = -662 at 2152 against the exact -716 at 2091.)
    dof = np.full((1, 6), 200.0)
    nqi = np.array([[9000.0, 8000.0, 7000.0, 2091.0, 2152.0, 5000.0]])
    with np.errstate(invalid="ignore"):
        best, _ = HypothesisBank.decide(nqi, dof)
    assert int(best[0]) == 3


def test_log_sum_exp_is_scipys_over_the_tail_scales():
    from scipy.special import logsumexp

    rng = np.random.default_rng(4)
    for scale in (1.0, 100.0, 1e4):  # tail log probabilities run from 0 to about -1e4
        log_p = rng.normal(size=(50, 13)) * scale - scale
        np.testing.assert_allclose(log_sum_exp(log_p), logsumexp(log_p, axis=-1), rtol=1e-13)
    log_p = np.array([[-np.inf, -np.inf], [-np.inf, -3.0]])
    np.testing.assert_array_equal(log_sum_exp(log_p), [-np.inf, -3.0])
