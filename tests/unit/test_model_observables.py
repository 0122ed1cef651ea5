"""The state <-> sensor-quantity map shared by the simulator and the ingest."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fdi_service.model import load_model
from fdi_service.model.observables import (
    Observables,
    controls_from_inputs,
    inputs_from_controls,
    measurement_from_observables,
    observables_from_state,
)

TRIM = load_model("zagi").trim
perturbation = st.lists(st.floats(-0.5, 0.5), min_size=9, max_size=9).map(np.array)


@settings(max_examples=60, deadline=None)
@given(perturbation)
def test_state_to_fields_and_back_is_the_identity(x):
    x = x * np.array([4, 2, 1, 1, 20, 0.5, 1, 1, 1])
    obs = observables_from_state(x, TRIM, altitude_ref=100.0)
    np.testing.assert_allclose(
        measurement_from_observables(obs, TRIM, altitude_ref=100.0), x, atol=1e-12
    )


@settings(max_examples=60, deadline=None)
@given(perturbation)
def test_one_sample_and_arrays_give_the_same_numbers(x):
    obs = observables_from_state(x, TRIM, altitude_ref=0.0)
    scalar = Observables(**{k: float(v) for k, v in vars(obs).items()})
    stacked = Observables(**{k: np.array([v, v]) for k, v in vars(obs).items()})
    one = measurement_from_observables(scalar, TRIM, 0.0)
    both = measurement_from_observables(stacked, TRIM, 0.0)
    assert one.shape == (9,) and both.shape == (2, 9)
    np.testing.assert_allclose(both[0], one, rtol=1e-14, atol=1e-14)


def test_trim_flight_is_the_zero_perturbation():
    obs = Observables(
        airspeed=TRIM.airspeed,
        alpha=TRIM.alpha,
        beta=0.0,
        roll=0.0,
        pitch=TRIM.theta + TRIM.alpha,
        p=0.0,
        q=0.0,
        r=0.0,
        altitude=TRIM.altitude,
    )
    np.testing.assert_allclose(measurement_from_observables(obs, TRIM), np.zeros(9), atol=1e-12)
    trim_controls = controls_from_inputs(np.zeros(4), TRIM)
    np.testing.assert_allclose(inputs_from_controls(trim_controls, TRIM), np.zeros(4))
    assert trim_controls[1] == TRIM.throttle
