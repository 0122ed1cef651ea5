"""The Fig. B-1 supervisor (fdi_service/estimation/supervisor.py) on small linear models.

The nominal filter, the RKF/AKF pair and the detectors are checked against straightforward
loop-and-inverse implementations of eqs. 1-22 written here.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from fdi_service.config import ConfigError
from fdi_service.estimation import BatchSupervisor, Mode, Supervisor, SupervisorConfig
from fdi_service.estimation.types import FaultClass
from fdi_service.model.linear_model import LinearModel

SLOW_EXAMPLES = settings(max_examples=8, deadline=None)
SLOWEST_EXAMPLES = settings(max_examples=5, deadline=None)  # a few thousand steps each


def small_model(H: np.ndarray | None = None) -> LinearModel:
    """3 states, 2 inputs; H = I (3 sensors) unless given."""
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.1], [0.05, 0.0, 0.95]])
    B = np.array([[0.1, 0.0], [0.0, 0.2], [0.05, 0.1]])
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
        input_names=("e", "t"),
        measurement_names=tuple(f"s{i}" for i in range(N)) if N != 3 else ("a", "b", "c"),
    )


class Close:
    """Numbers of every step held against their references at the end, all steps at once,
    each by the tolerances of a step-by-step ``assert_allclose`` (which costs more a call than
    a step of these small models). Copies are kept: a result may hold the supervisor's arrays."""

    def __init__(self, **tolerances: dict[str, float]) -> None:
        self.tolerances = tolerances
        self.pairs: dict[str, tuple[list, list]] = {name: ([], []) for name in tolerances}

    def add(self, name: str, got, want) -> None:
        mine, theirs = self.pairs[name]
        mine.append(np.array(got, dtype=float))
        theirs.append(np.array(want, dtype=float))

    def check(self) -> None:
        for name, (mine, theirs) in self.pairs.items():
            if mine:
                got, want = np.stack(mine), np.stack(theirs)
                np.testing.assert_allclose(got, want, err_msg=name, **self.tolerances[name])


@functools.cache
def nqi_threshold(dof: int) -> float:
    """Eq. 19's threshold for ``dof`` channels at the 5 % level (none without a channel)."""
    return float(chi2.isf(0.05, dof)) if dof else np.inf


WIDE_H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])  # 2 sensors, 3 states
TALL_H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]])


def simulate(model, steps, seed, sensor_bias=None, input_offset=None, window=(0, 10**9)):
    """z[j] = H x(j) + v(j) and u[j] = u(j-1); faults act for window[0] <= j < window[1]."""
    rng = np.random.default_rng(seed)
    n, N, p = model.n_states, model.n_measurements, model.n_inputs
    x, u_prev = np.zeros(n), np.zeros(p)
    zs, us = np.zeros((steps, N)), np.zeros((steps, p))
    for j in range(steps):
        active = window[0] <= j < window[1]
        zs[j] = model.H @ x + rng.multivariate_normal(np.zeros(N), model.R)
        if sensor_bias and active:
            zs[j, sensor_bias[0]] += sensor_bias[1]
        us[j] = u_prev
        u = rng.normal(0.0, 1.0, p)
        applied = u.copy()
        if input_offset and active:
            applied[input_offset[0]] += input_offset[1]
        noise = rng.multivariate_normal(np.zeros(n), model.process_noise)
        x = model.A @ x + model.B @ applied + noise
        u_prev = u
    return zs, us


# ------------------------------------------------------------- independent references


def riccati_posterior(model, iterations=3000):
    """Steady-state P(j/j) by iterating eqs. 2, 4, 5 (no scipy DARE)."""
    A, H, R, D = model.A, model.H, model.R, model.process_noise
    P = np.eye(model.n_states)
    for _ in range(iterations):
        prior = A @ P @ A.T + D
        K = prior @ H.T @ np.linalg.inv(H @ prior @ H.T + R)
        P = (np.eye(model.n_states) - K @ H) @ prior
    return 0.5 * (P + P.T)


class ReferenceOKF:
    """Eqs. 1-5 and 18 with row deletion for missing channels and plain inverses."""

    def __init__(self, model, z0):
        present = np.isfinite(z0)
        Hp = model.H[present]
        H_pinv = np.linalg.pinv(Hp)
        self.model = model
        self.x = H_pinv @ z0[present]
        self.P = riccati_posterior(model) + H_pinv @ model.R[np.ix_(present, present)] @ H_pinv.T

    def step(self, z, u):
        m = self.model
        present = np.isfinite(z)
        x_prior = m.A @ self.x + m.B @ u
        P_prior = m.A @ self.P @ m.A.T + m.process_noise
        Hp, Rp = m.H[present], m.R[np.ix_(present, present)]
        innovation = z[present] - Hp @ x_prior
        S_inv = np.linalg.inv(Hp @ P_prior @ Hp.T + Rp)
        K = P_prior @ Hp.T @ S_inv
        self.x_before = self.x
        self.P_before = self.P
        self.x = x_prior + K @ innovation
        self.P = (np.eye(len(self.x)) - K @ Hp) @ P_prior
        full = np.full(m.n_measurements, np.nan)
        full[present] = innovation
        self.innovation = full
        self.nqi = float(innovation @ S_inv @ innovation)
        self.dof = int(present.sum())
        return self


def reference_okf_run(model, zs, us):
    okf = ReferenceOKF(model, zs[0])
    out = [dict(x=okf.x.copy(), P=okf.P.copy(), innovation=None, nqi=0.0, dof=0)]
    for z, u in zip(zs[1:], us[1:], strict=True):
        okf.step(z, u)
        out.append(
            dict(
                x=okf.x.copy(),
                P=okf.P.copy(),
                x_before=okf.x_before.copy(),
                P_before=okf.P_before.copy(),
                innovation=okf.innovation.copy(),
                nqi=okf.nqi,
                dof=okf.dof,
            )
        )
    return out


def reference_adaptive(model, ref, zs, us, tau, M, m):
    """RKF (eqs. 6-11) and AKF (eqs. 12-17) from the OKF posterior at tau-1, windows seeded with
    the OKF innovations of the M-1 steps before tau; eps* of eq. 22. H = I, diagonal R, D."""
    A, B, H, R, D = model.A, model.B, model.H, model.R, model.process_noise
    seed = [ref[k]["innovation"] for k in range(tau - M + 1, tau)]
    out = {}
    for name in ("rkf", "akf"):
        x, P = ref[tau]["x_before"].copy(), ref[tau]["P_before"].copy()
        window = list(seed)
        eps_sum, factors = 0.0, []
        for k in range(tau, tau + m + 1):
            x_prior = A @ x + B @ us[k]
            APA = A @ P @ A.T
            innovation = zs[k] - H @ x_prior
            window = [*window, innovation][-M:]
            C = sum(np.outer(d, d) for d in window) / M  # eq. 6
            if name == "rkf":
                P_prior = APA + D
                S = (C - H @ P_prior @ H.T) @ np.linalg.inv(R)  # eq. 8
                f = np.maximum(1.0, np.diag(S))  # eqs. 9-10
                R_eff = np.diag(f) @ R
            else:
                Psi = (C - APA - R) @ np.linalg.inv(D)  # eq. 14
                f = np.maximum(1.0, np.diag(Psi))  # eqs. 15-16
                P_prior = APA + np.diag(f) @ D  # eq. 17
                R_eff = R
            K = P_prior @ H.T @ np.linalg.inv(H @ P_prior @ H.T + R_eff)  # eq. 11 / eq. 2
            correction = K @ innovation
            x = x_prior + correction
            P = (np.eye(len(x)) - K @ H) @ P_prior
            eps_sum += correction @ correction  # eq. 21
            factors.append(f)
        out[name] = dict(eps=eps_sum / m, factors=factors, x=x)  # eq. 22
    return out


def run(supervisor, zs, us):
    return [supervisor.step(z, u) for z, u in zip(zs, us, strict=True)]


def events_of(results):
    return [(e.type, e.step, e.fault_class, e.channel) for r in results for e in r.events]


def paper_config(**changes) -> SupervisorConfig:
    base = SupervisorConfig.from_config({"detector": "paper", "isolation": "paper"})
    return dataclasses.replace(base, **changes)


# ------------------------------------------------------------------ nominal filter


@pytest.mark.parametrize("H", [None, WIDE_H, TALL_H], ids=["H=I", "wide H", "tall H"])
def test_first_step_initialises_from_the_measurement(H):
    model = small_model(H)
    zs, us = simulate(model, 1, seed=1)
    result = Supervisor(model).step(zs[0], us[0])
    np.testing.assert_allclose(result.estimate, np.linalg.pinv(model.H) @ zs[0], rtol=1e-10)
    assert result.mode is Mode.NOMINAL and result.active_filter == "okf"
    assert result.events == () and result.rejected is None


@SLOW_EXAMPLES
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([None, WIDE_H, TALL_H]),
    st.sampled_from([0.0, 0.02, 0.2]),
)
def test_nominal_filter_with_fast_path_equals_full_covariance_update(seed, H, missing_rate):
    model = small_model(H)
    steps = 300
    zs, us = simulate(model, steps, seed)
    rng = np.random.default_rng(seed + 1)
    zs[1:][rng.random(zs[1:].shape) < missing_rate] = np.nan
    supervisor = Supervisor(model)
    reference = reference_okf_run(model, zs, us)
    used_fast_path = False
    close = Close(
        estimate={"rtol": 1e-6, "atol": 1e-9},
        estimate_std={"rtol": 1e-5, "atol": 1e-9},
        innovation={"rtol": 1e-6, "atol": 1e-9},
    )
    for j in range(steps):
        result = supervisor.step(zs[j], us[j])
        used_fast_path |= bool(supervisor._batch.okf.steady[0]) and bool(np.isfinite(zs[j]).all())
        if result.mode is not Mode.NOMINAL:
            break  # a (rare) false alarm; the comparison holds up to there
        ref = reference[j]
        close.add("estimate", result.estimate, ref["x"])
        close.add("estimate_std", result.estimate_std, np.sqrt(np.diag(ref["P"])))
        if j:
            assert result.nqi == pytest.approx(ref["nqi"], rel=1e-6, abs=1e-9)
            close.add("innovation", result.innovation, ref["innovation"])
            assert result.missing == tuple(
                name for name, z in zip(model.measurement_names, zs[j], strict=True) if np.isnan(z)
            )
            assert result.nqi_threshold == pytest.approx(nqi_threshold(ref["dof"]))
    close.check()
    if missing_rate == 0.0:
        assert used_fast_path, "the steady-state fast path was never exercised"


def test_fast_path_is_left_on_a_missing_channel_and_taken_again_once_converged():
    model = small_model()
    zs, us = simulate(model, 300, seed=3)
    zs[150, 1] = np.nan
    supervisor = Supervisor(model)
    steady = []
    for z, u in zip(zs, us, strict=True):
        supervisor.step(z, u)
        steady.append(bool(supervisor._batch.okf.steady[0]))
    assert steady[149] and not steady[150]
    assert steady[-1]


# ------------------------------------------------------------------ properties


@SLOWEST_EXAMPLES
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([None, WIDE_H, TALL_H]),
    st.sampled_from(["paper", "default"]),
    st.sampled_from([(0, 3.0), (1, 0.5), (2, 40.0)]),
)
def test_covariances_stay_spd_and_factors_at_least_one(seed, H, mode, bias):
    model = small_model(H)
    config = paper_config() if mode == "paper" else SupervisorConfig.from_config()
    steps = 400
    channel = bias[0] % model.n_measurements
    zs, us = simulate(model, steps, seed, sensor_bias=(channel, bias[1]), window=(100, 250))
    noise_zs, _ = simulate(model, steps, seed + 7, input_offset=(1, 3.0), window=(280, 360))
    zs[280:360] = noise_zs[280:360]  # and an actuator fault later on
    rng = np.random.default_rng(seed)
    zs[1:][rng.random(zs[1:].shape) < 0.1] = np.nan
    supervisor = Supervisor(model, config)
    batch = supervisor._batch
    modes = set()
    symmetric = Close(P={"rtol": 1e-12, "atol": 1e-15})
    for z, u in zip(zs, us, strict=True):
        result = supervisor.step(z, u)
        modes.add(result.mode)
        for P in (batch.okf.P[0], batch.pair.P[0, 0], batch.pair.P[0, 1]):
            symmetric.add("P", P, P.T)
            np.linalg.cholesky(P)  # raises unless positive definite
        assert np.all(result.scale_factors >= 1.0)
        assert np.all(result.fading_factors >= 1.0)
        assert np.all(np.isfinite(result.estimate)) and np.all(result.estimate_std > 0)
    symmetric.check()
    assert modes - {Mode.NOMINAL}, "the faults never left the nominal mode"


@SLOW_EXAMPLES
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(12, 199), min_size=1, max_size=4))
def test_rejected_steps_leave_the_state_untouched(seed, positions):
    model = small_model()
    zs, us = simulate(model, 200, seed)
    clean = Supervisor(model)
    noisy = Supervisor(model)
    clean_results = run(clean, zs, us)
    rng = np.random.default_rng(seed)
    offset = 0
    for j, (z, u) in enumerate(zip(zs, us, strict=True)):
        if j in positions:
            bad_z, bad_u = z.copy(), u.copy()
            bad_z[1] = -np.inf if rng.random() < 0.5 else 1e7
            bad_u[0] = np.nan if rng.random() < 0.5 else u[0]  # nothing is learnt from it
            expected = "measurement b"
            rejected = noisy.step(bad_z, bad_u)
            offset += 1
            assert rejected.rejected is not None and expected in rejected.rejected
            assert rejected.events == ()
        result = noisy.step(z, u)
        ref = clean_results[j]
        assert result.rejected is None
        assert result.step == ref.step + offset
        np.testing.assert_array_equal(result.estimate, ref.estimate)
        np.testing.assert_array_equal(result.estimate_std, ref.estimate_std)
        assert result.mode == ref.mode and result.nqi == ref.nqi


def test_rejected_step_reports_and_keeps_the_previous_estimate():
    model = small_model()
    zs, us = simulate(model, 20, seed=3)
    supervisor = Supervisor(model)
    results = run(supervisor, zs[:10], us[:10])
    both = supervisor.step(np.array([np.inf, 0.0, -np.inf]), np.array([0.0, np.nan]))
    assert both.rejected == "measurement a, c infinite or beyond +-1e+06"
    np.testing.assert_array_equal(both.estimate, results[-1].estimate)
    nan_is_missing = supervisor.step(np.array([np.nan, *zs[10, 1:]]), us[10])
    assert nan_is_missing.rejected is None and nan_is_missing.missing == ("a",)


def test_an_unknown_input_is_held_with_the_uncertainty_it_deserves():
    model = small_model()
    zs, us = simulate(model, 60, seed=3)
    clean = run(Supervisor(model), zs, us)
    lost = Supervisor(model)
    results = run(lost, zs[:40], us[:40])
    for bad in (np.nan, np.inf, 1e9):  # missing, infinite, out of range: all unknown
        u = us[40].copy()
        u[1] = bad
        result = lost.step(zs[40], u)
        assert result.rejected is None and result.events == ()
        assert result.inputs_unknown == ("t",)
        assert np.all(result.estimate_std >= clean[40].estimate_std)
        assert np.any(result.estimate_std > clean[40].estimate_std)  # it propagated wider
        lost.reset()
        results = run(lost, zs[:40], us[:40])
    assert results[-1].inputs_unknown == ()


def rejection_during_isolation(k):
    """Results of a paper-mode run without and with a rejected step at tau + k."""
    model = small_model()
    zs, us = simulate(model, 160, seed=5, sensor_bias=(1, 1.0), window=(60, 160))
    config = dataclasses.replace(SupervisorConfig.from_config(), isolation="paper")
    clean = run(Supervisor(model, config), zs, us)
    tau = next(r.step for r in clean for e in r.events if e.type == "detected")
    noisy_supervisor = Supervisor(model, config)
    noisy = []
    for j, (z, u) in enumerate(zip(zs, us, strict=True)):
        if j == tau + k:
            noisy.append(noisy_supervisor.step(np.full_like(z, np.inf), u))
        noisy.append(noisy_supervisor.step(z, u))
    return tau, clean, noisy


def isolated_event(results):
    return next((e for r in results for e in r.events if e.type == "isolated"), None)


def test_rejected_step_at_the_end_of_isolation_does_not_stall_it():
    tau, clean, noisy = rejection_during_isolation(k=20)
    assert isolated_event(clean) is not None
    event = isolated_event(noisy)
    assert event is not None, f"still {noisy[-1].mode} 100 steps after tau = {tau}"


def test_rejected_step_during_isolation_only_delays_it():
    _, clean, noisy = rejection_during_isolation(k=5)
    event, noisy_event = isolated_event(clean), isolated_event(noisy)
    assert noisy_event.step == event.step + 1
    assert noisy_event.eps_rkf == pytest.approx(event.eps_rkf, rel=1e-12)
    assert noisy_event.eps_akf == pytest.approx(event.eps_akf, rel=1e-12)


# ---------------------------------------------------------------- batch vs single


def batch_scenario(seed, runs):
    model = small_model()
    rng = np.random.default_rng(seed)
    Z, U = [], []
    for r in range(runs):
        kind = rng.integers(3)
        onset = int(rng.integers(40, 120))
        window = (onset, onset + int(rng.integers(40, 120)))
        if kind == 0:
            zs, us = simulate(model, 260, seed + r, window=window)
        elif kind == 1:
            bias = (int(rng.integers(3)), float(rng.choice([0.3, 1.0, 5.0])))
            zs, us = simulate(model, 260, seed + r, sensor_bias=bias, window=window)
        else:
            offset = (int(rng.integers(2)), 1.5)
            zs, us = simulate(model, 260, seed + r, input_offset=offset, window=window)
        zs[1:][rng.random(zs[1:].shape) < 0.05] = np.nan
        zs[rng.integers(20, 60) : rng.integers(60, 80), rng.integers(3)] = np.nan  # a dropout
        bad = rng.integers(20, 260)
        zs[bad, 0] = np.inf  # one rejected step, after the start-up
        Z.append(zs)
        U.append(us)
    return model, np.stack(Z, axis=1), np.stack(U, axis=1)


@SLOWEST_EXAMPLES
@given(st.integers(0, 2**32 - 1), st.sampled_from(["paper", "default"]))
def test_batch_of_runs_equals_single_runs(seed, isolation):
    runs = 3
    model, Z, U = batch_scenario(seed, runs)
    config = dataclasses.replace(SupervisorConfig.from_config(), isolation=isolation)
    batch = BatchSupervisor(model, config, runs=runs)
    singles = [Supervisor(model, config) for _ in range(runs)]
    tight = {"rtol": 1e-9, "atol": 1e-12}
    close = Close(estimate=tight, nqi=tight, scale_factors=tight)
    for j in range(Z.shape[0]):
        step = batch.step(Z[j], U[j])
        for r in range(runs):
            alone = singles[r].step(Z[j, r], U[j, r])
            together = step.result(r)
            assert together.mode == alone.mode
            assert together.rejected == alone.rejected
            assert together.missing == alone.missing
            assert (together.fault_class, together.channel) == (alone.fault_class, alone.channel)
            assert events_of([together]) == events_of([alone])
            assert (together.nqi is None) == (alone.nqi is None), (j, r)
            for name in ("estimate", "nqi", "scale_factors"):
                close.add(name, getattr(together, name), getattr(alone, name))
    close.check()


def test_bank_lookback_does_not_depend_on_other_runs():
    model = small_model()
    z0, u0 = simulate(model, 40, seed=5, sensor_bias=(1, 5.0), window=(3, 40))
    z1, u1 = simulate(model, 40, seed=6, sensor_bias=(1, 5.0), window=(3, 40))
    z0[1, 0] = np.inf  # run 0 loses one step of history to a rejection
    Z, U = np.stack([z0, z1], axis=1), np.stack([u0, u1], axis=1)
    config = dataclasses.replace(SupervisorConfig.from_config(), startup_holdoff_steps=0)
    batch = BatchSupervisor(model, config, runs=2)
    single = BatchSupervisor(model, config, runs=1)
    for j in range(6):
        batch.step(Z[j], U[j])
        single.step(Z[j, 1:], U[j, 1:])
    assert batch.mode[1] == single.mode[0] != 0  # both isolating
    np.testing.assert_allclose(batch.iso.bank.dof_sum[1], single.iso.bank.dof_sum[0])
    np.testing.assert_allclose(batch.iso.bank.nqi_sum[1], single.iso.bank.nqi_sum[0])


# ------------------------------------------------------------------- state machine


def test_sensor_fault_nominal_isolating_sensor_fault_cleared():
    model = small_model()
    zs, us = simulate(model, 320, seed=1, sensor_bias=(1, 1.0), window=(100, 201))
    results = run(Supervisor(model), zs, us)
    modes = [r.mode for r in results]
    tau = modes.index(Mode.ISOLATING)
    assert 100 <= tau <= 105
    m = SupervisorConfig.from_config().isolation_steps
    assert modes[:tau] == [Mode.NOMINAL] * tau
    assert modes[tau : tau + m] == [Mode.ISOLATING] * m
    decided = results[tau + m]
    assert decided.mode is Mode.SENSOR_FAULT and decided.active_filter == "rkf"
    assert (decided.fault_class, decided.channel) == (FaultClass.SENSOR, "b")
    (detected,) = results[tau].events
    assert detected.type == "detected" and detected.fault_class is None
    assert " > " in detected.detail  # statistic > threshold
    (isolated,) = decided.events
    assert (isolated.type, isolated.fault_class, isolated.channel) == (
        "isolated",
        FaultClass.SENSOR,
        "b",
    )
    assert isolated.confidence is not None and 0.9 < isolated.confidence <= 1.0
    cleared_at = modes.index(Mode.NOMINAL, tau + m)
    assert 201 < cleared_at <= 201 + 2 * SupervisorConfig.from_config().clear_window
    assert all(mode is Mode.SENSOR_FAULT for mode in modes[tau + m : cleared_at])
    (cleared,) = results[cleared_at].events
    assert cleared.type == "cleared" and cleared.channel == "b"
    assert results[cleared_at].active_filter == "okf" and results[cleared_at].fault_class is None
    assert all(r.mode is Mode.NOMINAL for r in results[cleared_at:])
    # while the RKF handles the fault its estimate of b ignores the bias
    during = np.array([r.estimate[1] for r in results[tau + m : 200]])
    truth_like = np.array([r.estimate[1] for r in results[tau - 60 : tau]])
    assert abs(during.mean()) < 0.5 + abs(truth_like.mean())


def test_actuator_fault_continues_with_the_akf():
    model = small_model()
    zs, us = simulate(model, 260, seed=2, input_offset=(1, 1.5), window=(100, 180))
    results = run(Supervisor(model), zs, us)
    isolated = [e for r in results for e in r.events if e.type == "isolated"]
    assert [(e.fault_class, e.channel) for e in isolated] == [(FaultClass.ACTUATOR, "t")]
    handled = [r for r in results if r.mode is Mode.ACTUATOR_FAULT]
    assert handled and all(r.active_filter == "akf" for r in handled)
    assert any(np.any(r.fading_factors > 1.0) for r in handled)
    assert results[-1].mode is Mode.NOMINAL


def test_fault_free_run_never_alarms_in_default_mode():
    model = small_model()
    zs, us = simulate(model, 3000, seed=9)
    results = run(Supervisor(model), zs, us)
    assert all(r.mode is Mode.NOMINAL for r in results)
    assert all(r.test_statistic <= r.test_threshold for r in results[1:])


def test_paper_detector_alarms_at_the_first_nqi_over_the_eq19_threshold():
    model = small_model()
    zs, us = simulate(model, 200, seed=4)
    reference = reference_okf_run(model, zs, us)
    threshold = chi2.isf(0.05, 3)
    holdoff = paper_config().startup_holdoff_steps  # steps after the first before any alarm
    expected_tau = next(j for j in range(holdoff, 200) if reference[j]["nqi"] > threshold)
    results = run(Supervisor(model, paper_config()), zs, us)
    tau = next(r.step for r in results if r.mode is Mode.ISOLATING)
    assert tau == expected_tau
    assert results[tau].test_statistic == pytest.approx(reference[tau]["nqi"], rel=1e-6)
    assert results[tau].test_threshold == pytest.approx(threshold)


@pytest.mark.parametrize("holdoff", [0, 20])
def test_no_alarm_during_the_startup_holdoff(holdoff):
    model = small_model()
    zs, us = simulate(model, 40, seed=3, sensor_bias=(0, 5.0), window=(1, 40))
    config = paper_config(startup_holdoff_steps=holdoff)
    results = run(Supervisor(model, config), zs, us)
    tau = next(r.step for r in results if r.mode is Mode.ISOLATING)
    # steps 1..holdoff are muted; a 50-sigma bias alarms at the first step allowed
    assert tau == holdoff + 1


def test_windowed_detector_alarms_when_a_window_sum_exceeds_its_threshold():
    model = small_model()
    zs, us = simulate(model, 200, seed=6, sensor_bias=(2, 0.5), window=(80, 200))
    reference = reference_okf_run(model, zs, us)
    cfg = dataclasses.replace(SupervisorConfig.from_config(), glr_window=0)  # NQI sums only
    share = cfg.false_alarm_probability / len(cfg.detector_windows)
    expected_tau = None
    for j in range(1, 200):
        for width in cfg.detector_windows:
            ks = range(max(1, j - width + 1), j + 1)
            total = sum(reference[k]["nqi"] for k in ks)
            if total > chi2.isf(share, sum(reference[k]["dof"] for k in ks)):
                expected_tau = j
                break
        if expected_tau is not None:
            break
    assert expected_tau is not None and expected_tau >= 80
    results = run(Supervisor(model, cfg), zs, us)
    tau = next(r.step for r in results if r.mode is Mode.ISOLATING)
    assert tau == expected_tau


@pytest.mark.parametrize("seed", [1, 8])
def test_paper_mode_rkf_akf_and_eq22_match_reference(seed):
    model = small_model()
    zs, us = simulate(model, 200, seed=seed, sensor_bias=(0, 2.0), window=(60, 200))
    config = paper_config(alpha=0.001)
    M, m = config.adaptation_window, config.isolation_steps
    reference = reference_okf_run(model, zs, us)
    results = run(Supervisor(model, config), zs, us)
    tau = next(r.step for r in results if r.mode is Mode.ISOLATING)
    assert tau >= M  # the windows are seeded from M - 1 past OKF innovations
    adaptive = reference_adaptive(model, reference, zs, us, tau, M, m)
    for k in range(m + 1):
        result = results[tau + k]
        np.testing.assert_allclose(result.scale_factors, adaptive["rkf"]["factors"][k], rtol=1e-6)
        np.testing.assert_allclose(result.fading_factors, adaptive["akf"]["factors"][k], rtol=1e-6)
    (event,) = [e for e in results[tau + m].events if e.type == "isolated"]
    assert event.eps_rkf == pytest.approx(adaptive["rkf"]["eps"], rel=1e-6)
    assert event.eps_akf == pytest.approx(adaptive["akf"]["eps"], rel=1e-6)
    # eq. 22 decision: the smaller criterion wins
    expected = FaultClass.ACTUATOR if event.eps_akf < event.eps_rkf else FaultClass.SENSOR
    assert event.fault_class is expected
    assert results[tau + m].active_filter == ("akf" if expected is FaultClass.ACTUATOR else "rkf")
    np.testing.assert_allclose(
        results[tau + m].estimate, adaptive[results[tau + m].active_filter]["x"], rtol=1e-6
    )
    if expected is FaultClass.SENSOR:
        assert event.channel == "a"  # largest mean scale factor


def test_paper_and_default_modes_differ_only_in_the_configured_parts():
    model = small_model()
    zs, us = simulate(model, 200, seed=1, sensor_bias=(1, 1.0), window=(100, 200))
    default = run(Supervisor(model), zs, us)
    isolation_only = dataclasses.replace(SupervisorConfig.from_config(), isolation="paper")
    paper_iso = run(Supervisor(model, isolation_only), zs, us)
    # same detector: same tau and the same eq. 22 values; the decision rule differs
    d, p = isolated_event(default), isolated_event(paper_iso)
    assert d.step == p.step
    assert (d.eps_rkf, d.eps_akf) == pytest.approx((p.eps_rkf, p.eps_akf), rel=1e-12)
    assert p.confidence is None and d.confidence is not None


# ---------------------------------------------------------------------- dropouts


def test_dropout_events_name_the_channel_and_clear_when_data_returns():
    model = small_model()
    zs, us = simulate(model, 120, seed=2)
    limit = SupervisorConfig.from_config().dropout_steps
    zs[40 : 40 + limit + 5, 2] = np.nan  # channel c absent for limit + 5 steps
    results = run(Supervisor(model), zs, us)
    events = [(r.step, e.type, e.channel, e.detail) for r in results for e in r.events]
    first_missing_step = 40 + limit - 1
    # a screen, not a transition of Fig. B-1: its own event types, and the mode stays nominal
    assert events == [
        (first_missing_step, "dropout", "c", f"no data for {limit} steps"),
        (40 + limit + 5, "restored", "c", "data back"),
    ]
    assert all(r.mode is Mode.NOMINAL for r in results)
    during = results[first_missing_step : 40 + limit + 5]
    assert all((r.fault_class, r.channel) == (FaultClass.SENSOR, "c") for r in during)
    assert results[first_missing_step - 1].fault_class is None
    assert results[40 + limit + 5].fault_class is None
    assert all(r.missing == ("c",) for r in results[40 : 40 + limit + 5])


def test_a_channel_never_received_is_not_a_dropout():
    # Many aircraft send no AOA_SSA: a channel absent from the start is flown without, and
    # only a channel that has delivered data can drop out.
    model = small_model()
    zs, us = simulate(model, 80, seed=2)
    zs[:, 1] = np.nan
    results = run(Supervisor(model), zs, us)
    assert not [e for r in results for e in r.events]
    assert all(r.missing == ("b",) and r.fault_class is None for r in results)


def test_short_gap_is_not_a_dropout():
    model = small_model()
    zs, us = simulate(model, 60, seed=2)
    limit = SupervisorConfig.from_config().dropout_steps
    zs[20 : 20 + limit - 1, 0] = np.nan
    results = run(Supervisor(model), zs, us)
    assert events_of(results) == []


def stuck_run(frozen_steps=None):
    model = small_model()
    zs, us = simulate(model, 120, seed=2)
    zs[40:80, 2] = zs[40, 2]  # channel c repeats one value bit for bit for 40 steps
    config = SupervisorConfig.from_config()
    if frozen_steps is not None:
        config = dataclasses.replace(config, frozen_steps=frozen_steps)
    return config, run(Supervisor(model, config), zs, us)


def test_frozen_channel_is_flagged_and_left_out_until_it_moves():
    config, results = stuck_run()
    limit = config.frozen_steps
    flagged = 40 + limit  # the value first repeats at step 41
    stuck = [(r.step, e.type, e.detail) for r in results for e in r.events]
    assert stuck == [
        (flagged, "stuck", f"same value for {limit} steps"),
        (80, "restored", "value moves again"),
    ]
    for r in results[flagged:80]:
        assert "c" in r.missing and np.isnan(r.innovation[2])
        assert (r.fault_class, r.channel) == (FaultClass.SENSOR, "c")
    assert results[80].missing == () and results[80].fault_class is None
    assert all(r.mode is Mode.NOMINAL for r in results)


def test_frozen_screen_is_off_with_zero():
    _, results = stuck_run(frozen_steps=0)
    assert not [e for r in results for e in r.events if e.type == "stuck"]
    assert all(r.missing == () for r in results)


def test_frozen_channel_is_not_also_reported_as_a_dropout():
    _, results = stuck_run()
    dropouts = [e for r in results for e in r.events if e.type == "dropout"]
    assert dropouts == []


@pytest.mark.parametrize("where", ["measurement", "control"])
def test_huge_finite_value_never_makes_the_state_non_finite(where):
    model = small_model()
    zs, us = simulate(model, 200, seed=6)
    if where == "measurement":
        zs[50, 1] = 1e160
    else:
        us[50, 0] = 1e160
    with np.errstate(all="ignore"):
        results = run(Supervisor(model), zs, us)
    bad = [r.step for r in results if not np.all(np.isfinite(r.estimate))]
    assert bad == [], f"estimate not finite from step {bad[0]} to the end ({len(bad)} steps)"


# ------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("alpha", 0.0),
        ("alpha", 1.5),
        ("false_alarm_probability", 1.0),
        ("clear_probability", -0.1),
        ("adaptation_window", 0),
        ("clear_window", 0),
        ("dropout_steps", 0),
        ("detector_windows", []),
        ("detector_windows", [5, 0]),
        ("isolation_steps", 0),
        ("isolation_steps", 500),
        ("bank_lookback", -1),
        ("actuator_bias_std", 0.0),
        ("actuator_bias_initial_std", -1.0),
        ("detector", "cusum"),
        ("isolation", "glr"),
        ("adaptation_window", 2.5),
        ("alpha", "0.05"),
        ("detector_windows", 5),
    ],
)
def test_config_errors_name_the_key(key, value):
    with pytest.raises(ConfigError) as caught:
        SupervisorConfig.from_config({key: value})
    assert caught.value.key.startswith(f"supervisor.{key}")
    assert f"supervisor.{key}" in str(caught.value)


def test_unknown_config_key_is_refused_with_its_name():
    with pytest.raises(ConfigError, match=r"supervisor\.isolation_step"):
        SupervisorConfig.from_config({"isolation_step": 20})


def test_config_defaults_and_types():
    cfg = SupervisorConfig.from_config({"detector_windows": [50, 5], "actuator_bias_std": 1})
    assert cfg.detector_windows == (50, 5) and isinstance(cfg.actuator_bias_std, float)
    assert SupervisorConfig.from_config().isolation_steps == 20


@pytest.mark.parametrize(
    ("key", "value"), [("isolation_steps", 0), ("isolation", "Paper"), ("adaptation_window", 0)]
)
def test_supervisor_refuses_an_invalid_config_built_in_code(key, value):
    config = dataclasses.replace(SupervisorConfig(), **{key: value})
    with pytest.raises(ConfigError, match=f"supervisor.{key}"):
        Supervisor(small_model(), config)


def test_step_refuses_wrong_shapes_naming_them():
    supervisor = Supervisor(small_model())
    with pytest.raises(ValueError, match=r"measurement must have shape \(3,\)"):
        supervisor.step(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match=r"control must have shape \(2,\)"):
        supervisor.step(np.zeros(3), np.zeros(3))
