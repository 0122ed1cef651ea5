"""The compiled hypothesis bank against ``isolation.HypothesisBank`` (random models, channels
missing, inputs held: 1e-9), and its covariance schedule against the bank without it."""

from __future__ import annotations

import numpy as np
import pytest
from _random_models import random_model

from fdi_service.estimation.bank_kernels import (
    bank_replay,
    bank_start,
    bank_step,
    run_bank_step,
)
from fdi_service.estimation.compiled_step import bank_constants
from fdi_service.estimation.isolation import HypothesisBank
from fdi_service.estimation.kalman import steady_state_covariance
from fdi_service.estimation.state import BankSchedule, Isolation

TOL = {"rtol": 1e-9, "atol": 1e-12}


@pytest.mark.parametrize("seed", range(6))
def test_bank_kernels_equal_the_numpy_bank(seed):
    rng = np.random.default_rng(seed)
    model = random_model(rng)
    bank = HypothesisBank(model, 0.01, 0.3, 0.01, 1.0)
    runs, N, p = 3, model.n_measurements, model.n_inputs
    x0 = rng.normal(size=(runs, model.n_states))
    P0 = np.tile(steady_state_covariance(model), (runs, 1, 1))
    reference = bank.start(x0, P0)
    compiled = bank.start(np.zeros_like(x0), P0 * 0)  # overwritten by bank_start
    A, Q, used, H, actuator, pad = bank_constants(bank)
    unused = np.zeros((bank.size, model.n_states + 2, N)), np.zeros((bank.size, N, N))
    for r in range(runs):
        bank_start(compiled.x[r], compiled.P[r], compiled.nqi_sum[r], compiled.dof_sum[r],
                   x0[r], P0[r], pad)  # fmt: skip
    for step in range(15):
        z = rng.normal(size=(runs, N))
        present = rng.random((runs, N)) < 0.85
        u = rng.normal(size=(runs, p))
        u_var = np.where(rng.random((runs, p)) < 0.2, rng.uniform(0, 0.1, (runs, p)), 0.0)
        bank.step(reference, np.where(present, z, 0.0), present, u, u_var)
        for r in range(runs):
            bank_step(
                compiled.x[r], compiled.P[r], compiled.nqi_sum[r], compiled.dof_sum[r],
                z[r], present[r], u[r], u_var[r], model.B, model.R, A, Q, used, H, actuator,
                False, *unused,
            )  # fmt: skip
        for name in ("x", "P", "nqi_sum", "dof_sum"):
            got, want = getattr(compiled, name), getattr(reference, name)
            np.testing.assert_allclose(got, want, err_msg=f"{name} at {step}", **TOL)


def _history(rng, model, runs, slots, P0):
    """A history ring (the supervisor's shapes) of random steps, every one from P0."""
    n, N, p = model.n_states, model.n_measurements, model.n_inputs
    return {
        "x": rng.normal(size=(runs, slots, n)),
        "P": np.broadcast_to(P0, (runs, slots, n, n)).copy(),
        "z": rng.normal(size=(runs, slots, N)),
        "present": np.ones((runs, slots, N), dtype=bool),
        "u": rng.normal(size=(runs, slots, p)),
        "u_var": np.zeros((runs, slots, p)),
        "count": np.full(runs, slots + 3, dtype=np.int64),  # the ring has wrapped
    }


@pytest.mark.parametrize("seed", range(4))
def test_bank_on_the_covariance_schedule_equals_the_bank_without_it(seed):
    """Runs replayed and stepped on the schedule score as without it (1e-9) and, leaving it
    at its end or for the numpy bank, carry the P they would have had. The first run to start
    from the fixed point builds it (not run 0, far from it); a run whose start P differs from
    the schedule's by a rounding, or whose replay lacks a channel, does not join it."""
    rng = np.random.default_rng(seed)
    model = random_model(rng)
    bank = HypothesisBank(model, 0.01, 0.3, 0.01, 1.0)
    runs, slots, N, p = 5, 12, model.n_measurements, model.n_inputs
    n, K = model.n_states, bank.size
    P0 = steady_state_covariance(model)
    history = _history(rng, model, runs, slots, P0)
    history["P"][0] *= 1.1
    history["P"][3] *= 1.0 + 1e-15  # not the schedule's start, bit for bit
    history["present"][4, 0, 0] = False  # a replayed step (slots 11, 0, 1, 2) without channel 0
    constants = bank_constants(bank)
    steps = [(rng.normal(size=(runs, N)), rng.normal(size=(runs, p))) for _ in range(3)]
    banks = {}
    for name in ("with", "without"):
        schedule = BankSchedule.empty(6, bank.inputs(), n, n + 2, N)
        if name == "without":
            schedule.built[0] = 0  # from P(0) = 0: nothing joins
        iso = Isolation.empty(runs, n, N, K, n + 2)
        state = iso.bank
        for r in range(runs):
            bank_replay(
                r, 4, state.x, state.P, state.nqi_sum, state.dof_sum, history["x"],
                history["P"], history["z"], history["present"], history["u"],
                history["u_var"], history["count"], model.B, model.R, *constants,
                *schedule.arguments(), iso.schedule_step, P0, float(np.abs(P0).max()),
            )  # fmt: skip
        if name == "with":
            assert schedule.built[0] == 4  # the steps replayed
            np.testing.assert_array_equal(iso.schedule_step, [-1, 4, 4, -1, -1])
            np.testing.assert_array_equal(schedule.origin, P0)
        for step, (z, u) in enumerate(steps):
            for r in range(runs):
                run_bank_step(
                    r, state.x, state.P, state.nqi_sum, state.dof_sum, z[r],
                    np.ones(N, dtype=bool), u[r], np.zeros(p), model.B, model.R,
                    *constants[:5], schedule.P, schedule.gain, schedule.whitening,
                    schedule.built, iso.schedule_step,
                )  # fmt: skip
            if step == 0:  # run 2 goes to the numpy bank, which needs every P
                iso.leave_schedule(np.array([0, 2]), schedule)
        if name == "with":  # run 1 left at the capacity, 6 steps
            assert schedule.built[0] == 6
            np.testing.assert_array_equal(iso.schedule_step, -1)
        banks[name] = state
    for name in ("x", "P", "nqi_sum", "dof_sum"):
        got, want = getattr(banks["with"], name), getattr(banks["without"], name)
        np.testing.assert_allclose(got, want, err_msg=name, **TOL)


def test_the_schedule_is_on_for_batches_only():
    """A single aircraft's supervisor has no other run to share the schedule with, and its
    first run pays for each step of it: off there (-2), waiting for a first bank in a batch."""
    from fdi_service.estimation.supervisor import BatchSupervisor
    from fdi_service.model import load_model

    model = load_model("zagi")
    assert BatchSupervisor(model).bank_schedule.built[0] == -2
    assert BatchSupervisor(model, runs=2).bank_schedule.built[0] == -1
