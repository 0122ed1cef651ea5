"""The compiled steady step against its numpy references: each kernel on random models (1e-9),
and the whole compiled supervisor against the numpy one on the paper's scenarios and on
channels that drop out or stick (the same modes, events and event steps; numbers to 1e-9)."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest
from _compare import assert_close, assert_equal
from _random_models import random_model

from fdi_service.estimation import Supervisor, SupervisorConfig, kalman
from fdi_service.estimation.compiled_step import (
    compiled_update,
    kernel_state,
)
from fdi_service.estimation.detection import WindowedSum
from fdi_service.estimation.step_kernels import (
    _solve_pivoted,
    _solve_spd,
    adaptive_pair,
    add_isolation_terms,
    is_diagonal,
    is_identity,
    masked_rows,
    masked_updates,
    picked_states,
    sandwich,
    start_isolation,
    steady_okf,
    update,
    window_statistic,
)
from fdi_service.estimation.supervisor import BatchSupervisor
from fdi_service.evaluation.flights import Flights, fly, paper_plan
from fdi_service.evaluation.reproduction import STEPS, scenario_plan
from fdi_service.model import load_model
from fdi_service.model.linear_model import LinearModel

TOL = {"rtol": 1e-9, "atol": 1e-12}


def spd(rng: np.random.Generator, n: int) -> np.ndarray:
    root = rng.normal(size=(n, n))
    return root @ root.T + n * np.eye(n)


@pytest.mark.parametrize("seed", range(5))
def test_steady_okf_kernel_equals_the_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    model = random_model(rng)
    supervisor = BatchSupervisor(model, runs=3, compiled=False)
    x = rng.normal(size=(3, model.n_states))
    z = rng.normal(size=(3, model.n_measurements))
    u = rng.normal(size=(3, model.n_inputs))
    want = supervisor._steady_okf(x, z, u)
    fixed = supervisor.fixed
    for r in range(3):
        got = [np.zeros(model.n_states), np.zeros(model.n_measurements)]
        got.append(np.zeros(model.n_measurements))
        nqi = steady_okf(x[r], z[r], u[r], model.A, model.B, model.H, fixed.K, fixed.S_inv, *got)
        for value, reference in zip([*got, nqi], want, strict=True):
            np.testing.assert_allclose(value, reference[r], **TOL)


@pytest.mark.parametrize("seed", range(5))
def test_window_statistic_kernel_equals_the_numpy_reference(seed):
    from fdi_service.estimation.compiled_step import padded_tables

    rng = np.random.default_rng(seed)
    channels = int(rng.integers(1, 9))
    widths = tuple(int(w) for w in rng.integers(1, 40, size=int(rng.integers(1, 4))))
    windows = WindowedSum.create(4, widths, channels, 1e-6)
    windows.nqi[:] = rng.chisquare(channels, size=windows.nqi.shape) * rng.uniform(0.5, 3)
    windows.dof[:] = rng.integers(0, channels + 1, size=windows.dof.shape)
    windows.dof[0] = 0  # a window without data: its threshold is inf
    stat, thr, width = windows.statistic(np.arange(4))
    table_widths, tables = padded_tables(windows)
    for r in range(4):
        got = window_statistic(windows.nqi[r], windows.dof[r], table_widths, tables)
        np.testing.assert_allclose(got[:2], (stat[r], thr[r]), **TOL)
        assert got[2] == width[r]


def direct_model(rng: np.random.Generator) -> LinearModel:
    """A random model whose H is I (every state measured, as on the ZAGI) and whose sensor
    noises are correlated (R not diagonal): the kernels' shortcuts for H = I, not for R."""
    model = random_model(rng)
    n = model.n_states
    return replace(model, H=np.eye(n), R=spd(rng, n) * 1e-2, measurement_names=model.state_names)


def test_sandwich_shortcuts_give_the_full_product():
    rng = np.random.default_rng(7)
    X, full = rng.normal(size=(5, 4)), spd(rng, 4)
    diagonal, out = np.diag(rng.uniform(0.1, 2, 4)), np.empty((5, 5))
    for P in (full, diagonal):
        sandwich(X, P, out)
        np.testing.assert_allclose(out, X @ P @ X.T, rtol=1e-12, atol=1e-14)
    square = np.empty((4, 4))
    sandwich(np.eye(4), full, square)
    np.testing.assert_array_equal(square, full)
    assert is_identity(np.eye(3)) and not is_identity(np.eye(3)[:2])
    assert not is_identity(np.eye(3) + 1e-300) and is_diagonal(diagonal)
    assert not is_diagonal(full) and not is_diagonal(X)


def test_an_indefinite_system_is_solved_by_pivoting_as_numpy_solves_it():
    rng = np.random.default_rng(11)
    S = rng.normal(size=(5, 5))
    S = S + S.T  # symmetric, and indefinite: Cholesky fails, the pivoted elimination takes it
    assert np.linalg.eigvalsh(S).min() < 0
    S[0, 0] = 1e-12  # a tiny first pivot: the elimination has to swap rows
    rhs = rng.normal(size=(5, 3))
    np.testing.assert_allclose(_solve_spd(S, rhs), np.linalg.solve(S, rhs), rtol=1e-9)
    np.testing.assert_allclose(_solve_pivoted(S, rhs), np.linalg.solve(S, rhs), rtol=1e-9)
    singular = np.ones((2, 2))
    assert not np.isfinite(_solve_pivoted(singular, np.ones((2, 1)))).all()


def test_one_run_and_a_batch_hand_the_kernels_arrays_of_the_same_types():
    """The history rings of one run have a batch's layout, so the daemon's supervisor and a
    Monte Carlo batch use one compiled version of each kernel."""
    from numba import typeof

    model = load_model("zagi")
    one, two = BatchSupervisor(model, runs=1), BatchSupervisor(model, runs=2)
    assert typeof(kernel_state(one, one.constants)) == typeof(kernel_state(two, two.constants))


@pytest.mark.parametrize("H_kind", ["general", "picking", "identity"])
def test_update_kernel_equals_the_numpy_reference(H_kind):
    """``update`` against ``kalman.update``, with a missing channel; a picking H (unit and zero
    rows, two channels on one state) takes the copies instead of the products."""
    rng = np.random.default_rng(11)
    n = 5
    H = {
        "general": rng.normal(size=(4, n)),
        "picking": np.eye(n)[[2, 0, 2, 4]] * np.array([[1.0], [0.0], [1.0], [1.0]]),
        "identity": np.eye(n),
    }[H_kind]
    N = H.shape[0]
    columns = np.empty(N, dtype=np.int64)
    assert picked_states(H, columns) == (H_kind != "general")
    R, P_prior = spd(rng, N) * 1e-2, spd(rng, n) * 1e-1
    x_prior, z = rng.normal(size=n), rng.normal(size=N)
    mask = np.ones(N, dtype=bool)
    mask[N - 1] = False
    want = kalman.update(x_prior, P_prior, z, mask, H, R)
    Hm, Rm, zm = np.empty_like(H), np.empty_like(R), np.empty(N)
    masked_rows(H, R, z, mask, Hm, Rm, zm)
    x, P, innovation = np.empty(n), np.empty((n, n)), np.empty(N)
    correction_sq, nqi = update(x_prior, P_prior, zm, Hm, Rm, x, P, innovation)
    for got, reference in ((x, want.x), (P, want.P), (innovation, want.innovation)):
        np.testing.assert_allclose(got, reference, **TOL)
    np.testing.assert_allclose([nqi, correction_sq], [want.nqi, want.correction @ want.correction])


@pytest.mark.parametrize("seed", range(4))
def test_compiled_update_equals_kalman_update_with_broadcasting(seed):
    """The general step's updates: (runs, filters) stacks, one mask per run, R per filter."""
    rng = np.random.default_rng(seed)
    model = random_model(rng) if seed < 2 else direct_model(rng)
    n, N, runs = model.n_states, model.n_measurements, 3
    x_prior = rng.normal(size=(runs, 2, n))
    P_prior = np.array([[spd(rng, n) * 1e-2 for _ in range(2)] for _ in range(runs)])
    z = rng.normal(size=(runs, 1, N))
    mask = rng.random((runs, 1, N)) < 0.7
    R = np.stack([model.R * 2.0, model.R], axis=0)  # (2, N, N): one per filter
    want = kalman.update(x_prior, P_prior, z, mask, model.H, R)
    got = compiled_update(x_prior, P_prior, z, mask, model.H, R)
    for name in ("x", "P", "innovation", "nqi", "dof", "correction"):
        reference = getattr(want, name)
        assert getattr(got, name).shape == reference.shape, name
        np.testing.assert_allclose(getattr(got, name), reference, err_msg=name, **TOL)


@pytest.mark.parametrize("seed", range(9))
def test_adaptive_pair_kernel_equals_the_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    model = random_model(rng) if seed < 6 else direct_model(rng)
    n, N = model.n_states, model.n_measurements
    reference = BatchSupervisor(model, runs=2, compiled=False)
    pair = reference.pair
    pair.x[:] = rng.normal(size=pair.x.shape)
    pair.P[:] = [[spd(rng, n) * 1e-2 for _ in range(2)] for _ in range(2)]
    pair.windows.values[:] = rng.normal(size=pair.windows.values.shape) * rng.uniform(0.1, 3)
    # some samples without some channels; from seed 3 on, a complete window for run 0
    pair.windows.present[:] = rng.random(pair.windows.present.shape) < 0.8
    pair.windows.present[0] |= seed >= 3
    compiled = {name: getattr(pair, name).copy() for name in ("x", "P", "scale", "fading")}
    values, present = pair.windows.values.copy(), pair.windows.present.copy()
    innovation, correction_sq = np.zeros((2, 2, N)), np.zeros((2, 2))
    z, u = rng.normal(size=(2, N)), rng.normal(size=(2, model.n_inputs))
    reference._adaptive_step(np.arange(2), z, np.ones((2, N), dtype=bool), u)
    f = reference.fixed
    matrices = (model.A, model.B, model.H, f.D, model.R, f.R_pinv, f.H_pinv, f.DHt_pinv)
    for r in range(2):
        adaptive_pair(
            compiled["x"][r], compiled["P"][r], values[r], present[r], z[r], u[r],
            *matrices, reference.constants.has_noise,
            innovation[r], correction_sq[r], compiled["scale"][r], compiled["fading"][r],
        )  # fmt: skip
    compiled |= {"innovation": innovation, "correction_sq": correction_sq}
    for name, got in compiled.items():
        np.testing.assert_allclose(got, getattr(pair, name), err_msg=name, **TOL)
    np.testing.assert_allclose(values, pair.windows.values, **TOL)
    np.testing.assert_array_equal(present, pair.windows.present)


@pytest.mark.parametrize("seed", range(3))
def test_the_kernels_start_of_an_isolation_equals_the_numpy_one(seed):
    """``start_isolation`` and ``add_isolation_terms`` (what the steady kernel does for a run
    that raises an alarm, before its history entry) against ``_start_isolation`` and
    ``_add_isolation_terms``, on histories of every depth (empty, short, full, wrapped round);
    a run not picked is left alone."""
    rng = np.random.default_rng(seed)
    model = random_model(rng)
    runs, j = 5, 40
    reference, compiled = (BatchSupervisor(model, runs=runs, compiled=False) for _ in range(2))
    length = reference.history.x.shape[1]
    counts = np.array([0, 3, length, length + 7, 2 * length - 1])
    state = {
        "innovation": rng.normal(size=reference.history.innovation.shape),
        "present": rng.random(reference.history.present.shape) < 0.8,
        "correlation": rng.normal(size=reference.glr.correlation.shape),
        "age": rng.integers(1, 30, runs),
        "x": rng.normal(size=reference.pair.x.shape),
        "window": rng.normal(size=reference.pair.windows.values.shape),
        "correction_sq": rng.random(reference.pair.correction_sq.shape),
        "scale": rng.random(reference.pair.scale.shape) + 1.0,
        "fading": rng.random(reference.pair.fading.shape) + 1.0,
    }
    for supervisor in (reference, compiled):
        history, pair, glr = supervisor.history, supervisor.pair, supervisor.glr
        history.innovation[:], history.present[:] = state["innovation"], state["present"]
        history.count[:] = counts
        glr.correlation[:], glr.age[:] = state["correlation"], state["age"]
        pair.x[:], pair.windows.values[:] = state["x"], state["window"]
        pair.correction_sq[:], pair.scale[:] = state["correction_sq"], state["scale"]
        pair.fading[:] = state["fading"]
    x_before = rng.normal(size=(runs, model.n_states))
    P_before = np.stack([spd(rng, model.n_states) for _ in range(runs)])
    span = rng.integers(1, 12, runs)
    picked = np.array([0, 1, 2, 4])
    present = np.ones((runs, model.n_measurements), dtype=bool)
    z, u = rng.normal(size=present.shape), rng.normal(size=(runs, model.n_inputs))
    reference._start_isolation(j, picked, x_before[picked], P_before[picked], span[picked])
    reference._add_isolation_terms(j, picked, z, present, u)
    iso, pair, glr = compiled.iso, compiled.pair, compiled.glr
    for r in picked:
        start_isolation(
            r, j, span[r], compiled.config.bank_lookback, x_before, P_before, iso.tau,
            glr.correlation, glr.age, pair.x, pair.P, pair.windows.values, pair.windows.present,
            compiled.history.innovation, compiled.history.present, compiled.history.count,
            iso.eps_sum, iso.eps_terms, iso.eps, iso.scale_sum, iso.fading_sum,
            iso.bank_backlog,
        )  # fmt: skip
        add_isolation_terms(
            r, pair.correction_sq, pair.scale, pair.fading, iso.eps_sum, iso.scale_sum,
            iso.fading_sum, iso.eps_terms, iso.eps,
        )  # fmt: skip
    for name in ("tau", "eps_terms", "bank_backlog"):
        np.testing.assert_array_equal(getattr(iso, name), getattr(reference.iso, name), name)
    for name in ("eps_sum", "eps", "scale_sum", "fading_sum"):  # sums: their order may differ
        np.testing.assert_allclose(getattr(iso, name), getattr(reference.iso, name), **TOL)
    for name in ("x", "P"):
        np.testing.assert_allclose(getattr(pair, name), getattr(reference.pair, name), **TOL)
    np.testing.assert_allclose(pair.windows.values, reference.pair.windows.values, **TOL)
    np.testing.assert_array_equal(pair.windows.present, reference.pair.windows.present)
    np.testing.assert_allclose(glr.correlation, reference.glr.correlation, **TOL)
    np.testing.assert_array_equal(glr.age, reference.glr.age)
    np.testing.assert_array_equal(pair.x[3], state["x"][3])  # not picked
    assert reference.iso.bank_backlog[0] == 1  # an empty history: only this step to replay


def assert_arguments_current(supervisor: BatchSupervisor) -> None:
    """The state the kernels keep between steps holds the supervisor's arrays now, not ones a
    numpy path has since replaced."""
    kept = supervisor.kernel_arguments.kept
    if kept is None:
        return
    fresh = kernel_state(supervisor, supervisor.constants)
    assert kept.state._fields == fresh._fields
    for group, fresh_group in zip(kept.state, fresh, strict=True):
        assert group._fields == fresh_group._fields
        assert all(a is b for a, b in zip(group, fresh_group, strict=True))
    # the struct the kernels are called with holds those groups, by the same names
    for group, kept_group in zip(kept.held.state, kept.state, strict=True):
        assert group._fields == kept_group._fields
        for held, value in zip(group, kept_group, strict=True):
            if isinstance(value, np.ndarray):
                assert held.shape == value.shape
                assert value.size == 0 or np.shares_memory(held, value)
            else:
                assert held == value


def outcome(result) -> tuple:
    """What must not change: the decisions and the steps they are taken at."""
    events = tuple((e.type, e.step, e.fault_class, e.channel) for e in result.events)
    return result.mode, result.fault_class, result.channel, events


class Numbers:
    """Two supervisors' numbers at every step, compared at the end, all steps at once (by
    the tolerances of a step-by-step comparison; NumPy's testing helpers cost more a call
    than a step of the supervisor)."""

    ARRAYS = ("estimate", "innovation", "scale_factors", "fading_factors", "estimate_std")
    SCALARS = ("nqi", "test_statistic", "eps_rkf", "eps_akf")

    def __init__(self) -> None:
        self.arrays = {name: ([], []) for name in self.ARRAYS}
        self.scalars = {name: ([], [], []) for name in self.SCALARS}

    def add(self, step: int, got, want) -> None:
        """This step's numbers (copies: a result may hold the supervisor's own arrays)."""
        for name, (mine, theirs) in self.arrays.items():
            mine.append(np.array(getattr(got, name), dtype=float))
            theirs.append(np.array(getattr(want, name), dtype=float))
        for name, (steps, mine, theirs) in self.scalars.items():
            a, b = getattr(got, name), getattr(want, name)
            assert (a is None) == (b is None), (name, step)
            if a is not None:
                steps.append(step)
                mine.append(a)
                theirs.append(b)

    def assert_close(self) -> None:
        """Every number to 1e-9 (NaN where the other has NaN); the steady P is the Riccati
        fixed point to 1e-9 of its largest entry, so the standard deviations to 1e-8."""
        for name, (mine, theirs) in self.arrays.items():
            got, want = np.stack(mine), np.stack(theirs)
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=name)
            tolerance = {"rtol": 1e-8} if name == "estimate_std" else TOL
            np.testing.assert_allclose(got, want, **tolerance, err_msg=name)
        for name, (steps, mine, theirs) in self.scalars.items():
            close = np.isclose(np.array(mine, dtype=float), np.array(theirs, dtype=float), **TOL)
            assert close.all(), (name, [steps[i] for i in np.flatnonzero(~close)][:5])


SCREENED_SCENARIOS = {"dropout": 1, "stuck": 4}  # the channel, out on 300 <= j <= 600


def flight_steps(scenario: str) -> int:
    """The steps flown: the faults are on 300 <= j <= 600 of the reproduction's STEPS, and
    every kind of event a scenario raises (in either mode) has been raised by step 630 (h comes
    back at 700); the bias without h keeps them all, as most of its steps must be kept ones
    (its h is out on 250 <= j < 700)."""
    return STEPS if scenario.endswith("_without_h") else 720


@functools.cache
def zagi_scenario(scenario: str) -> tuple[LinearModel, Flights]:
    """The ZAGI model and :func:`scenario_flights` of it, flown once for both modes' tests
    (which read the flights, never write them)."""
    model = load_model("zagi")
    return model, scenario_flights(scenario, model)


def scenario_flights(scenario: str, model: LinearModel) -> Flights:
    """The paper's scenarios; a channel that drops out or sticks; the bias scenario with the
    altitude channel out from before its onset to after its end (an alarm, an isolation and
    a clearing while the dropout screen counts)."""
    rng = np.random.default_rng(0)
    if scenario in SCREENED_SCENARIOS:
        plan = paper_plan(scenario, SCREENED_SCENARIOS[scenario], 0.0, 300, 600)
        return fly(model, plan, flight_steps(scenario), rng)
    plan = scenario_plan(scenario.removesuffix("_without_h"), model)
    flights = fly(model, plan, flight_steps(scenario), rng)
    if scenario.endswith("_without_h"):
        flights.measurement[250:700, :, model.measurement_names.index("h")] = np.nan
    return flights


@pytest.mark.parametrize(
    "scenario", ["bias", "noise", "actuator", "dropout", "stuck", "bias_without_h"]
)
@pytest.mark.parametrize("mode", ["default", "paper"])
def test_compiled_supervisor_equals_the_numpy_one(scenario, mode):
    model, flights = zagi_scenario(scenario)
    settings = {} if mode == "default" else {"detector": "paper", "isolation": "paper"}
    config = SupervisorConfig.from_config(settings)
    compiled, numpy_only = Supervisor(model, config), Supervisor(model, config, compiled=False)
    modes, kinds, kept, screened = set(), set(), 0, 0
    steps = flight_steps(scenario)
    numbers = Numbers()
    for j in range(steps):
        u = flights.command[j - 1, 0] if j else np.zeros(model.n_inputs)
        got, want = (s.step(flights.measurement[j, 0], u) for s in (compiled, numpy_only))
        assert outcome(got) == outcome(want), j
        assert_arguments_current(compiled._batch)
        compiled_step = compiled._batch.kernel_arguments.kept is not None
        kept += compiled_step
        screens = compiled._batch.screens
        screened += compiled_step and (screens.any_missing or screens.any_frozen)
        modes.add(got.mode)
        kinds |= {event.type.value for event in got.events}
        numbers.add(j, got, want)
    numbers.assert_close()
    if scenario in SCREENED_SCENARIOS:  # the channel left the filters and came back
        assert {scenario, "restored"} <= kinds
    else:
        assert len(modes) >= 3  # nominal, isolating and a fault were all stepped
        assert {"detected", "isolated", "cleared"} <= kinds  # and the way back to nominal
    if scenario.endswith("_without_h"):
        assert {"dropout", "restored"} <= kinds
    if mode == "default" and (scenario in SCREENED_SCENARIOS or scenario.endswith("_without_h")):
        # the steps whose screens count a channel are compiled too, but for the channel's
        # transitions and what is not nominal (isolating, a fault handled; the paper's
        # detector raises an alarm on about 5 % of the steps)
        assert screened > (250 if scenario in SCREENED_SCENARIOS else 100), screened
    assert kept > steps // 2  # most steps handed the kernel the tuple it kept


def test_compiled_batch_equals_the_numpy_batch_on_random_faults():
    from fdi_service.evaluation.flights import random_plan

    model, runs, steps = load_model("zagi"), 12, 600
    rng = np.random.default_rng(3)
    flights = fly(model, random_plan(model, runs, steps, rng), steps, rng)
    compiled = BatchSupervisor(model, runs=runs)
    numpy_only = BatchSupervisor(model, runs=runs, compiled=False)
    events = 0
    for j in range(steps):
        u = flights.command[j - 1] if j else np.zeros_like(flights.command[0])
        got, want = (s.step(flights.measurement[j], u) for s in (compiled, numpy_only))
        assert_arguments_current(compiled)
        assert_equal(got.mode, want.mode)
        assert_equal(got.channel, want.channel)
        assert_equal(got.fault_class, want.fault_class)
        assert_equal(got.missing, want.missing)  # dropped and stuck channels
        assert_close(got.innovation, want.innovation, **TOL)  # NaN where missing
        assert_close(got.estimate_std, want.estimate_std, rtol=1e-8)
        # the same events; their order across runs may differ (compiled runs come first)
        assert sorted((r, e.type, e.step, e.channel) for r, e in got.events) == sorted(
            (r, e.type, e.step, e.channel) for r, e in want.events
        ), j
        events += len(got.events)
        assert_close(got.estimate, want.estimate, **TOL)
    assert events > runs  # faults were detected, isolated and cleared
    # one compiled version of the general step's update, the one the constructor loads: none
    # is loaded (30 ms) at the first alarm or dropout
    assert len(masked_updates.signatures) == 1
