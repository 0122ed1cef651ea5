"""The adaptive pair of one aircraft (fdi_service.estimation.adaptive_pair) against the ZAGI's
supervisor on a constant model: the same eq. 10 and eq. 16 factors, the same eq. 22 values and
the same decision; and what the RKF is for on its own: after a sensor fault it leans on the
model, so its estimate of the faulty quantity stays near the fault-free one."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_service.estimation import Mode, Supervisor
from fdi_service.estimation.adaptive_pair import AdaptivePair
from fdi_service.estimation.transitions import AKF, RKF, Filter
from fdi_service.estimation.types import FaultClass
from tests.unit.test_estimation_supervisor import (
    paper_config,
    reference_okf_run,
    simulate,
    small_model,
)


def pair_of(model, config) -> AdaptivePair:
    return AdaptivePair(model.B, model.process_noise, model.R, config.adaptation_window)


def run_pair(model, config, reference, zs, us, tau):
    """The pair fed the nominal filter's innovations before tau, started from its posterior at
    tau - 1, then stepped for m + 1 steps; its steps."""
    pair = pair_of(model, config)
    present, zero = np.ones(model.n_measurements, bool), np.zeros(model.n_measurements)
    for k in range(1, tau):  # each innovation as z against a prior of 0
        pair.note_nominal(reference[k]["innovation"], present, zero)
    pair.start(reference[tau]["x_before"], reference[tau]["P_before"])
    steps = [
        pair.step(model.A, model.A, zs[k], present, us[k])
        for k in range(tau, tau + config.isolation_steps + 1)
    ]
    return pair, steps


@pytest.mark.parametrize(
    ("seed", "fault"),
    [
        (1, {"sensor_bias": (0, 2.0)}),
        (8, {"sensor_bias": (1, 1.5)}),
        (3, {"input_offset": (1, 3.0)}),
    ],
)
def test_pair_on_a_constant_model_matches_the_zagi_supervisor(seed, fault):
    model = small_model()
    zs, us = simulate(model, 200, seed=seed, window=(60, 200), **fault)
    config = paper_config(alpha=0.001)
    supervisor = Supervisor(model, config, compiled=False)
    results = [supervisor.step(z, u) for z, u in zip(zs, us, strict=True)]
    tau = next(r.step for r in results if r.mode is Mode.ISOLATING)
    pair, steps = run_pair(model, config, reference_okf_run(model, zs, us), zs, us, tau)
    for k, step in enumerate(steps):
        zagi = results[tau + k]
        np.testing.assert_allclose(step.scale_factors, zagi.scale_factors, rtol=1e-6)
        np.testing.assert_allclose(step.fading_factors, zagi.fading_factors, rtol=1e-6)
    (event,) = [e for e in results[tau + config.isolation_steps].events if e.type == "isolated"]
    eps = pair.criterion()
    assert eps[RKF] == pytest.approx(event.eps_rkf, rel=1e-6)
    assert eps[AKF] == pytest.approx(event.eps_akf, rel=1e-6)
    expected = Filter.AKF if event.fault_class is FaultClass.ACTUATOR else Filter.RKF
    assert steps[-1].fits is expected
    active = AKF if expected is Filter.AKF else RKF
    np.testing.assert_allclose(
        steps[-1].estimate[active], results[tau + config.isolation_steps].estimate, rtol=1e-6
    )


def test_rkf_estimate_of_a_biased_channel_stays_with_the_fault_free_one():
    """A 2.0 bias on channel a (20 sigma) from step 100: the nominal filter follows it; the
    RKF inflates that channel's R by its own innovations (eqs. 8-11) and its estimate stays
    with the fault-free nominal filter's: their gap within 2 sigma of a gap between two
    estimates of one state (their sigmas combined) in >= 90 % of the steps (a Gaussian gap
    would be within in 95 %; the 90 steps here are correlated, so one seed scatters)."""
    model = small_model()
    config = paper_config()
    clean_z, us = simulate(model, 200, seed=5)
    faulty_z = clean_z.copy()
    faulty_z[100:, 0] += 2.0
    faulty, clean = reference_okf_run(model, faulty_z, us), reference_okf_run(model, clean_z, us)
    pair, steps = run_pair(model, config, faulty, faulty_z, us, 100)
    present = np.ones(3, bool)
    for k in range(100 + config.isolation_steps + 1, 200):
        steps.append(pair.step(model.A, model.A, faulty_z[k], present, us[k]))
    settled = range(100 + config.adaptation_window, 200)  # eq. 6's window holds the fault
    rkf = np.array([steps[k - 100].estimate[RKF, 0] for k in settled])
    sigma = np.sqrt([steps[k - 100].variance[RKF, 0] for k in settled])
    fault_free = np.array([clean[k]["x"][0] for k in settled])
    sigma_free = np.sqrt([clean[k]["P"][0, 0] for k in settled])
    within = np.abs(rkf - fault_free) < 2.0 * np.hypot(sigma, sigma_free)
    assert within.mean() >= 0.90, within.mean()
    assert min(steps[k - 100].scale_factors[0] for k in settled) > 100.0  # R inflated
    # the nominal filter does follow the bias: the RKF is what keeps the estimate
    nominal = np.array([faulty[k]["x"][0] for k in settled])
    assert np.median(np.abs(nominal - fault_free)) > 10 * np.median(np.abs(rkf - fault_free))


def test_angles_wrap_at_pi():
    """An attitude measured at +179 deg when the filter predicts -179 deg is 2 deg away."""
    b = np.zeros((1, 1))
    pair = AdaptivePair(b, np.eye(1) * 1e-4, np.eye(1) * 1e-4, 5, angles=np.array([True]))
    pair.start(np.array([-np.pi + 0.017]), np.eye(1) * 1e-4)
    step = pair.step(np.eye(1), np.eye(1), np.array([np.pi - 0.017]), np.ones(1, bool), np.zeros(1))
    assert abs(step.estimate[RKF, 0]) > 3.0  # stayed near +-pi, not pulled through 0
