"""The compiled hypothesis bank against ``isolation.HypothesisBank`` (random models, channels
missing, inputs held: 1e-9)."""

from __future__ import annotations

import numpy as np
import pytest
from _random_models import random_model

from fdi_service.estimation.bank_kernels import bank_start, bank_step
from fdi_service.estimation.compiled_step import bank_constants
from fdi_service.estimation.isolation import HypothesisBank
from fdi_service.estimation.kalman import steady_state_covariance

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
            )  # fmt: skip
        for name in ("x", "P", "nqi_sum", "dof_sum"):
            got, want = getattr(compiled, name), getattr(reference, name)
            np.testing.assert_allclose(got, want, err_msg=f"{name} at {step}", **TOL)
