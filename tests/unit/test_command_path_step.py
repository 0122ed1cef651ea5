"""The online step's builders of one step (floats) against the identification's (arrays), and
the offline runner against the plain loop a monitor would make: the same columns, the same
statistics (their NaNs where they are, the numbers to a tolerance), so speeding up the per-step
path cannot move a threshold or a decision."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.estimation.command_path import (
    LAG_STEPS,
    REGRESSORS,
    CommandPathDetector,
    CommandPathModel,
    PairModel,
    regressor_plan,
    regressors,
    step_regressors,
)
from fdi_service.estimation.response import (
    STATES,
    ResponseModel,
    inputs,
    jacobian,
    kinematic_rows,
    measured,
    prepared_steps,
    speed,
    step_inputs,
    step_measurements,
    step_speed,
    transition,
)
from fdi_service.identification.command_path import (
    DetectorRun,
    FlightArrays,
    calibrate,
    fit_channel,
    run_detector,
)
from fdi_service.identification.response import fit_response
from tests.unit.test_identification_response import (
    CHANNELS,
    DT,
    NAMES,
    SPEED_REF,
    _flight,
)


def _signals(rng: np.random.Generator, steps: int) -> dict[str, np.ndarray]:
    """Random signals for every regressor and input, a few NaN, some airspeeds under 5 m/s."""
    names = {"roll", "pitch", "p", "q", "r", "airspeed", "groundspeed", "mode"}
    names |= {name.split(":", 1)[-1] for name in REGRESSORS if name != "bias"}
    out = {name: rng.normal(0.0, 0.5, steps) for name in sorted(names)}
    out["airspeed"] = rng.uniform(0.0, 25.0, steps)
    out["groundspeed"] = rng.uniform(10.0, 25.0, steps)
    for values in out.values():
        values[rng.random(steps) < 0.05] = math.nan
    return out


def test_one_steps_regressors_are_the_rows_of_the_arrays():
    rng = np.random.default_rng(1)
    steps = 400
    current = _signals(rng, steps)
    del current["climb"]  # a signal the log lacks reads NaN in both
    lagged = {name: np.roll(values, LAG_STEPS) for name, values in current.items()}
    matrix = regressors(REGRESSORS, current, lagged)
    plan = regressor_plan(REGRESSORS)
    for k in range(steps):
        row = step_regressors(
            plan,
            {n: float(v[k]) for n, v in current.items()},
            {n: float(v[k]) for n, v in lagged.items()},
        )
        np.testing.assert_array_equal(row, matrix[k])


def test_an_unknown_prefix_reads_the_whole_name_as_the_online_columns_do():
    assert regressor_plan(("bias", "abs:roll", "lag:q", "rate:q")) == (
        ("bias", ""),
        ("abs", "roll"),
        ("lag", "q"),
        ("", "rate:q"),
    )


def test_one_steps_inputs_and_measurements_are_the_rows_of_the_arrays():
    rng = np.random.default_rng(2)
    steps = 400
    signals = _signals(rng, steps)
    outputs = {c: rng.uniform(1000.0, 2000.0, steps) for c in CHANNELS}
    outputs["throttle"][::7] = math.nan
    matrix = inputs(NAMES, signals, outputs, SPEED_REF)
    dynamic = (speed(signals) / SPEED_REF) ** 2
    states = {name: measured(signals, name) for name in STATES}
    for k in range(steps):
        at_k = {n: float(v[k]) for n, v in signals.items()}
        row, row_dynamic = step_inputs(
            NAMES, at_k, {c: float(v[k]) for c, v in outputs.items()}, SPEED_REF
        )
        np.testing.assert_allclose(row, matrix[k], rtol=1e-13, atol=0.0)
        np.testing.assert_array_equal(np.isnan(row), np.isnan(matrix[k]))
        assert row_dynamic == pytest.approx(dynamic[k], rel=1e-13, nan_ok=True)
        assert step_speed(at_k) == pytest.approx(float(speed(signals)[k]), nan_ok=True)
        z = step_measurements(STATES, at_k)
        np.testing.assert_array_equal(z, [states[name][k] for name in STATES])


def test_a_flights_prepared_rows_are_each_steps_own():
    rng = np.random.default_rng(5)
    steps = 300
    signals = _signals(rng, steps)
    del signals["pitch"]  # absent: NaN in both
    outputs = {c: rng.uniform(1000.0, 2000.0, steps) for c in CHANNELS[:-1]}
    n = len(STATES)
    model = ResponseModel(
        DT, STATES, NAMES, np.eye(n), np.zeros((n, len(NAMES))), np.ones(n), np.ones(n), SPEED_REF
    )
    z, u, dynamic = prepared_steps(model, signals, outputs, steps)
    assert z.shape == (steps, n) and u.shape == (steps, len(NAMES)) and len(dynamic) == steps
    for k in range(steps):
        at_k = {name: float(v[k]) for name, v in signals.items()}
        row, row_dynamic = step_inputs(
            NAMES, at_k, {c: float(v[k]) for c, v in outputs.items()}, SPEED_REF
        )
        np.testing.assert_allclose(u[k], row, rtol=1e-13, atol=0.0, equal_nan=True)
        np.testing.assert_array_equal(np.isnan(u[k]), np.isnan(row))
        np.testing.assert_array_equal(z[k], step_measurements(STATES, at_k))
        assert dynamic[k] == pytest.approx(row_dynamic, rel=1e-13, nan_ok=True)


def test_a_name_that_is_no_input_is_refused_by_name():
    with pytest.raises(ValueError, match="pitch_rate"):
        step_inputs(("bias", "pitch_rate"), {}, {}, SPEED_REF)


def test_the_transition_and_its_jacobian_are_the_kinematic_rows_added_to_a():
    rng = np.random.default_rng(3)
    n = len(STATES)
    model = ResponseModel(
        DT, STATES, NAMES, rng.normal(size=(n, n)), np.zeros((n, len(NAMES))),
        np.ones(n), np.ones(n), SPEED_REF,
    )  # fmt: skip
    for _ in range(50):
        x = rng.normal(0.0, 0.6, n)
        roll_row, pitch_row = kinematic_rows(DT, x[4], x[5])
        expected = model.a.copy()
        expected[4, :3] += roll_row
        expected[5, :3] += pitch_row
        a = transition(model, x)
        np.testing.assert_allclose(a, expected, rtol=1e-14, atol=1e-15)
        # the Jacobian: A(k) and the kinematics' own dependence on the attitude, by differences
        slope = jacobian(model, x, a)
        step = 1e-6
        for j in (4, 5):
            dx = np.zeros(n)
            dx[j] = step
            numeric = transition(model, x + dx) @ (x + dx) - transition(model, x - dx) @ (x - dx)
            np.testing.assert_allclose(slope[:, j], numeric / (2 * step), rtol=1e-5, atol=1e-7)


def _plain_run(model: CommandPathModel, flight: FlightArrays) -> DetectorRun:
    """The detector stepped as a monitor would, one dict of floats per step, started again at
    each segment boundary: what run_detector must reproduce."""
    detector = CommandPathDetector(model)
    n = len(flight.time_s)
    untested = lambda columns: np.full((n, columns), math.nan)  # noqa: E731
    states = len(model.response.states) if model.response is not None else 0
    run = DetectorRun(
        untested(len(model.channels)), untested(len(model.channels)),
        untested(len(model.pairs)), untested(states), untested(len(model.channels)),
    )  # fmt: skip
    for k in range(n):
        if not flight.use[k]:
            if k and flight.use[k - 1]:
                detector.reset()
            continue
        step = detector.step(
            {name: float(v[k]) for name, v in flight.signals.items()},
            {name: float(v[k]) for name, v in flight.outputs.items()},
            {name: bool(v[k]) for name, v in flight.fresh.items()},
        )
        if step.observable:
            run.residual[k], run.frozen[k] = step.residual_stat, step.frozen_stat
            run.held[k] = step.held_stat
        if states:
            run.response[k] = step.response_stat
        if step.pair_stat.size and step.started:
            run.pair[k] = step.pair_stat
    return run


@pytest.fixture(scope="module")
def command_model() -> tuple[CommandPathModel, FlightArrays]:
    """A command path of the elevator and a response model, both fitted and calibrated on one
    made-up flight; scored on another whose elevator sticks after the servo."""
    steps = 1500
    train = _flight(1, steps=steps)
    names = ("bias", "roll", "pitch", "abs:roll", "q", "lag:pitch")
    channel, _ = fit_channel([train], "elevator", names, DT)
    response, _ = fit_response([train], CHANNELS, DT, window=20, isolation_steps=50)
    response = response.with_thresholds(np.ones(len(STATES)))  # every state tested
    model = CommandPathModel(DT, names, (channel,), modes=(10,), startup_s=2.0, response=response)
    calibrated, _ = calibrate(model, [train], false_alarms_per_hour=0.1)
    return calibrated, _flight(3, steps=steps, stuck="elevator", onset=1000)


def test_the_offline_run_is_the_monitors_step_by_step(command_model):
    model, flight = command_model
    use = np.ones(len(flight.time_s), dtype=bool)
    use[600:640] = False  # two segments: the runner starts the tests again at the boundary
    use[1490:] = False
    flight = replace(flight, use=use)
    fast, plain = run_detector(model, flight), _plain_run(model, flight)
    for name in ("residual", "frozen", "held", "pair", "response"):
        mine, theirs = getattr(fast, name), getattr(plain, name)
        np.testing.assert_array_equal(np.isnan(mine), np.isnan(theirs), err_msg=name)
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, equal_nan=True, err_msg=name)
    assert np.isfinite(fast.response).any() and np.isfinite(fast.frozen).any()
    assert np.nanmax(fast.held) >= 2  # the elevator's runs of one value


def test_a_pair_is_recorded_from_start_up_on_where_its_test_judges(command_model):
    """A pair that disagrees from the first sample: the offline run (whose statistics set the
    threshold and the closest approach) records it from the step the detector first judges it,
    the end of start-up, not before (on ALFA a servo's first sample in a mode stood 68 pair
    thresholds off, which no alarm could follow)."""
    model, flight = command_model
    paired = replace(model, pairs=(PairModel("elevator", "elevator", 1.0, 50.0, 1.0, 24.0),))
    recorded = np.flatnonzero(np.isfinite(run_detector(paired, flight).pair[:, 0]))
    detector, judged = CommandPathDetector(paired), []
    for k in range(len(flight.time_s)):
        step = detector.step(
            {name: float(v[k]) for name, v in flight.signals.items()},
            {name: float(v[k]) for name, v in flight.outputs.items()},
            {name: bool(v[k]) for name, v in flight.fresh.items()},
        )
        judged += [k for f in step.findings if f.test == "pair"]
    assert recorded[0] == judged[0] >= round(model.startup_s / model.dt) - 1
    np.testing.assert_array_equal(recorded, judged)
