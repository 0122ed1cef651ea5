"""The aircraft-response model: the kinematics, identification of a known system, the test and
its GLR (an actuator that stops acting, a gyro bias), and the airframe file's [response] table."""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.config import ConfigError
from fdi_service.estimation.command_path import CommandPathModel
from fdi_service.estimation.response import (
    STATES,
    ResponseDetector,
    input_names,
    kinematic_rows,
    propagate,
    transition,
)
from fdi_service.identification.airframe_file import airframe_document, load_identified, to_toml
from fdi_service.identification.command_path import FlightArrays
from fdi_service.identification.response import fit_response
from fdi_service.identification.servo_map import parse_servo_map

DT = 0.1
CHANNELS = ("elevator", "throttle", "aileron")
SPEED_REF = 15.0
NAMES = input_names(CHANNELS)
PROCESS = np.array([0.01, 0.01, 0.003, 0.05])  # p, q, r (rad/s), airspeed (m/s) per step
NOISE = np.array([0.02, 0.02, 0.01, 0.3, 0.005, 0.005])  # the six measurements


def _true_model() -> tuple[np.ndarray, np.ndarray]:
    """A, B of a made-up aircraft in the identification's own basis (control power in the
    scheduled servo_q columns, gravity in the airspeed row)."""
    n, m = len(STATES), len(NAMES)
    a, b = np.zeros((n, n)), np.zeros((n, m))
    p, q, r, v, roll, pitch = range(n)
    a[p, p], a[p, r] = 0.8, 0.02
    a[q, q] = 0.85
    a[r, r], a[r, p] = 0.9, 0.05
    a[v, v] = 0.97
    a[roll, roll] = a[pitch, pitch] = 1.0
    b[p, NAMES.index("servo_q:aileron")] = 0.08
    b[q, NAMES.index("servo_q:elevator")] = -0.06
    b[r, NAMES.index("servo_q:aileron")] = 0.01
    b[v, NAMES.index("servo_q:throttle")] = 0.06
    b[v, NAMES.index("sin_pitch")] = -0.98
    b[v, NAMES.index("bias")] = 0.45
    return a, b


@functools.cache
def _flight(
    seed: int,
    steps: int = 6000,
    stuck: str | None = None,
    gyro_bias: float = 0.0,
    onset: int = 4000,
) -> FlightArrays:
    """Fly the made-up aircraft with a simple attitude-holding loop and random excitation.

    ``stuck``: from ``onset`` on that part acts at the value it had there while its logged
    output goes on following the loop (a failure after the servo). ``gyro_bias``: added to the
    measured p from ``onset`` on. Flown once per set of arguments and shared by the tests
    (its arrays read-only, so no test can change another's flight).
    """
    from fdi_service.estimation.response import ResponseModel

    a, b = _true_model()
    model = ResponseModel(DT, STATES, NAMES, a, b, np.ones(6), np.ones(6), SPEED_REF)
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 0.0, SPEED_REF, 0.0, 0.02])
    excitation = np.zeros(3)
    rows, pwm_rows = [], []
    held = None
    for k in range(steps):
        excitation = 0.95 * excitation + rng.normal(0.0, [0.08, 0.05, 0.1])
        p, q, _r, v, roll, pitch = x
        elevator = 2.0 * (pitch - 0.03) + 0.5 * q + excitation[0]
        throttle = 0.1 * (SPEED_REF - v) + excitation[1]
        aileron = -2.0 * roll - 0.5 * p + excitation[2]
        pwm = 1500.0 + 100.0 * np.array([elevator, throttle, aileron])
        pwm_rows.append(np.round(pwm))
        acting = pwm.copy()
        if stuck is not None and k >= onset:
            held = acting[CHANNELS.index(stuck)] if held is None else held
            acting[CHANNELS.index(stuck)] = held
        signals = {"roll": roll, "pitch": pitch, "airspeed": v, "groundspeed": v}
        u = _inputs(signals, dict(zip(CHANNELS, acting, strict=True)))
        rows.append(x.copy())
        x = propagate(model, x[None, :], u[None, :])[0]
        x[:4] += rng.normal(0.0, PROCESS)
    truth = np.array(rows)
    measured = truth + rng.normal(0.0, NOISE, truth.shape)
    measured[onset:, 0] += gyro_bias
    names = ("p", "q", "r", "airspeed", "roll", "pitch")
    signals = {name: measured[:, i] for i, name in enumerate(names)}
    signals["groundspeed"] = truth[:, 3]
    signals["mode"] = np.full(steps, 10.0)
    pwm = np.array(pwm_rows)
    outputs = {c: pwm[:, i] for i, c in enumerate(CHANNELS)}
    fresh = {name: np.ones(steps, dtype=bool) for name in (*CHANNELS, *names)}
    fresh["airspeed"] = np.arange(steps) % 4 == 0  # a slow pitot, as on ALFA
    flight = FlightArrays(f"synthetic-{seed}", np.arange(steps) * DT, signals, outputs, fresh,
                          np.ones(steps, dtype=bool))  # fmt: skip
    for values in (flight.time_s, flight.use, *signals.values(), *outputs.values(),
                   *fresh.values()):  # fmt: skip
        values.flags.writeable = False
    return flight


def _inputs(signals, outputs) -> np.ndarray:
    from fdi_service.estimation.response import inputs

    return inputs(NAMES, signals, outputs, SPEED_REF)


@functools.cache
def _calibrated_on_two():
    """The model calibrated on flights 1 and 2, which four tests share (fitted once)."""
    return _calibrated([_flight(1), _flight(2)])


def _calibrated(flights, margin: float = 3.0):
    """Fit, then thresholds = margin x the largest nominal statistic (a simple calibration)."""
    model, _ = fit_response(flights, CHANNELS, DT, window=20, isolation_steps=50)
    peaks = np.zeros(len(STATES))
    for flight in flights:
        peaks = np.fmax(peaks, np.nanmax(_statistics(model, flight), axis=0))
    return model.with_thresholds(np.fmax(margin * peaks, 23.93))


def _statistics(model, flight: FlightArrays, upto: int | None = None) -> np.ndarray:
    detector = ResponseDetector(model)
    steps = len(flight.time_s) if upto is None else upto
    out = np.full((steps, len(model.states)), math.nan)
    for k in range(steps):
        signals = {name: float(values[k]) for name, values in flight.signals.items()}
        outputs = {name: float(values[k]) for name, values in flight.outputs.items()}
        fresh = {name: bool(values[k]) for name, values in flight.fresh.items()}
        out[k] = detector.step(signals, outputs, fresh).statistic
    return out


def _first_alarm(model, flight: FlightArrays):
    """(step, named hypothesis) of the first statistic over its threshold."""
    detector = ResponseDetector(model)
    for k in range(len(flight.time_s)):
        signals = {name: float(values[k]) for name, values in flight.signals.items()}
        outputs = {name: float(values[k]) for name, values in flight.outputs.items()}
        fresh = {name: bool(values[k]) for name, values in flight.fresh.items()}
        statistic = detector.step(signals, outputs, fresh).statistic
        if np.any(statistic > model.thresholds):
            return k, detector.isolate()
    return None, None


def test_the_kinematic_rows_are_the_euler_rates():
    roll, pitch = 0.6, -0.3
    p, q, r = 0.2, -0.1, 0.15
    roll_row, pitch_row = kinematic_rows(DT, roll, pitch)
    roll_rate = p + math.tan(pitch) * (q * math.sin(roll) + r * math.cos(roll))
    pitch_rate = q * math.cos(roll) - r * math.sin(roll)
    assert roll_row @ (p, q, r) == pytest.approx(DT * roll_rate, rel=1e-12)
    assert pitch_row @ (p, q, r) == pytest.approx(DT * pitch_rate, rel=1e-12)
    a, b = _true_model()
    from fdi_service.estimation.response import ResponseModel

    model = ResponseModel(DT, STATES, NAMES, a, b, np.ones(6), np.ones(6), SPEED_REF)
    x = np.array([p, q, r, 15.0, roll, pitch])
    u = np.linspace(-0.5, 0.5, len(NAMES))
    assert transition(model, x) @ x + b @ u == pytest.approx(propagate(model, x[None], u[None])[0])


def test_the_gravity_sensitivity_is_the_derivative_of_the_inputs():
    from fdi_service.estimation.response import gravity_sensitivity

    signals = {"roll": 0.4, "pitch": -0.2, "airspeed": 15.0, "groundspeed": 15.0}
    outputs = {c: 1550.0 for c in CHANNELS}
    for angle in ("roll", "pitch"):
        step = 1e-6
        moved = {**signals, angle: signals[angle] + step}
        numeric = (_inputs(moved, outputs) - _inputs(signals, outputs)) / step
        analytic = gravity_sensitivity(NAMES, _inputs(signals, outputs), angle)
        assert analytic == pytest.approx(numeric, abs=1e-5), angle


def test_the_jacobian_is_the_derivative_of_the_step():
    from fdi_service.estimation.response import ResponseModel, jacobian

    a, b = _true_model()
    model = ResponseModel(DT, STATES, NAMES, a, b, np.ones(6), np.ones(6), SPEED_REF)
    x = np.array([0.2, -0.1, 0.15, 15.0, 0.6, -0.3])
    u = np.zeros(len(NAMES))
    numeric = np.zeros((6, 6))
    for j in range(6):
        moved = x.copy()
        moved[j] += 1e-7
        numeric[:, j] = (
            propagate(model, moved[None], u[None]) - propagate(model, x[None], u[None])
        )[0] / 1e-7
    assert jacobian(model, x) == pytest.approx(numeric, abs=1e-6)


def test_log_tail_is_the_chi_square_tail():
    from scipy.stats import chi2

    from fdi_service.estimation.response import log_tail

    for statistic in (0.5, 3.0, 20.0, 80.0):
        for dof in (1, 2):
            assert log_tail(statistic, dof) == pytest.approx(chi2.logsf(statistic, dof), rel=1e-9)
    assert log_tail(5000.0, 1) < log_tail(4000.0, 1) < 0  # no tie where sf underflows to 0


def test_identification_recovers_a_known_response():
    """From 10 min of noisy measurements (gyros 0.02 rad/s at 10 Hz, airspeed 0.3 m/s at
    2.5 Hz): each dynamics coefficient within 10 %, each rate's control power within 20 % and
    the throttle's (seen through the slow airspeed) within 30 %, the noise figures within 10 %.
    Measured: poles up to 7.5 % high, powers 11-13 % short, the throttle's 25 %, noise within
    4 %: smoothing leaves some of the noise in the regressors (see the module doc of
    fdi_service.identification.response for why the fit is kept all the same)."""
    model, _ = fit_response([_flight(1)], CHANNELS, DT, window=20, isolation_steps=50)
    a, b = _true_model()
    for i in range(4):
        assert model.a[i, i] == pytest.approx(a[i, i], rel=0.10), STATES[i]
    # the power at the fit's own reference speed: servo + servo_q x 1, truth's servo_q scaled
    scale = (model.speed_ref / SPEED_REF) ** 2
    for state, part, tolerance in [("p", "aileron", 0.2), ("q", "elevator", 0.2),
                                   ("airspeed", "throttle", 0.3)]:  # fmt: skip
        i = STATES.index(state)
        plain, scheduled = NAMES.index(f"servo:{part}"), NAMES.index(f"servo_q:{part}")
        power = model.b[i, plain] + model.b[i, scheduled]
        assert power == pytest.approx(b[i, scheduled] * scale, rel=tolerance), (state, part)
    gravity = STATES.index("airspeed"), NAMES.index("sin_pitch")
    assert model.b[gravity] == pytest.approx(b[gravity], rel=0.10)
    assert model.noise_std[:4] == pytest.approx(NOISE[:4], rel=0.1)
    assert model.noise_std[4:] == pytest.approx(NOISE[4:], rel=0.1)


def test_a_part_that_stops_acting_is_found_and_named_an_actuator():
    model = _calibrated_on_two()
    quiet = _statistics(model, _flight(3))
    assert not np.any(quiet > model.thresholds), "a false alarm on a nominal flight"
    for part in ("elevator", "aileron"):
        step, named = _first_alarm(model, _flight(4, stuck=part))
        assert step is not None and 4000 <= step < 4000 + 50, (part, step)
        assert (named.fault_class, named.name) == ("actuator", part)


def test_a_gyro_bias_is_found_and_named_a_sensor_fault():
    model = _calibrated_on_two()
    step, named = _first_alarm(model, _flight(5, gyro_bias=0.05))
    assert step is not None and 4000 <= step < 4000 + 50, step
    assert (named.fault_class, named.name) == ("sensor", "p")


def _document(model: CommandPathModel) -> dict:
    servo_map = parse_servo_map("1:elevator,2:throttle,3:aileron")
    states = () if model.response is None else model.response.states
    signals = {name: (f"X.{name}",) for name in states}  # each state read from a source
    return airframe_document("t", "test", servo_map, signals, model, {}, {})


def test_the_response_table_round_trips_and_bad_values_are_refused():
    response = _calibrated([_flight(1)])
    model = CommandPathModel(dt=DT, regressors=("bias",), channels=(), response=response)
    doc = tomllib.loads(to_toml(_document(model)))
    loaded = load_identified(doc, "t.toml").command_path.response
    assert loaded.a == pytest.approx(response.a, rel=1e-8)
    assert loaded.b == pytest.approx(response.b, rel=1e-8, abs=1e-12)
    assert loaded.thresholds == pytest.approx(response.thresholds, rel=1e-8)
    assert (loaded.window, loaded.isolation_steps, loaded.dt) == (20, 50, DT)
    bad = dict(doc, response=dict(doc["response"], a=[[1.0, 2.0]]))
    with pytest.raises(ConfigError, match=r"response\.a"):
        load_identified(bad, "t.toml")
    bad = dict(doc, response=dict(doc["response"], inputs=["bias"]))
    with pytest.raises(ConfigError, match=r"response\.inputs"):
        load_identified(bad, "t.toml")
    without = {k: v for k, v in doc.items() if k != "response"}
    assert load_identified(without, "t.toml").command_path.response is None
    assert replace(model, response=None).response_thresholds.size == 0


def test_the_detector_raises_the_alarm_then_names_it_a_window_later():
    """Detect, then decide (the paper's isolating interval): the departure is reported as an
    alarm at once and named by the GLR ``window`` steps later, with its class and confidence."""
    from fdi_service.estimation.command_path import CommandPathDetector

    response = _calibrated_on_two()
    model = CommandPathModel(dt=DT, regressors=("bias",), channels=(), response=response)
    detector = CommandPathDetector(model)
    flight = _flight(5, gyro_bias=0.05)
    alarm_step = named_step = None
    for k in range(len(flight.time_s)):
        signals = {name: float(values[k]) for name, values in flight.signals.items()}
        outputs = {name: float(values[k]) for name, values in flight.outputs.items()}
        fresh = {name: bool(values[k]) for name, values in flight.fresh.items()}
        step = detector.step(signals, outputs, fresh)
        if step.alarm is not None and alarm_step is None:
            alarm_step = k
            assert step.alarm.test == "response" and step.alarm.channel == ""
            assert step.alarm.measurement in STATES
        if step.findings:
            named_step, finding = k, step.findings[0]
            break
    assert alarm_step is not None and 4000 <= alarm_step < 4050
    assert named_step == alarm_step + response.window
    assert (finding.fault_class, finding.channel, finding.test) == ("sensor", "p", "response")
    assert 0.0 < finding.confidence <= 1.0


def test_the_injection_measure_finds_a_bias_added_to_a_nominal_flight():
    """fdi_service.evaluation.injection: a bias added half-way through, scored as the monitor
    would (detected, then named), and no false alarm before it; a bad --bias refused."""
    from fdi_service.evaluation.injection import parse_biases, score_injection, summarise

    response = _calibrated_on_two()
    model = CommandPathModel(dt=DT, regressors=("bias",), channels=(), response=response)
    row = score_injection(model, _flight(6), "p", 0.05, window_s=5.0)
    assert row["onset_s"] == pytest.approx(300.0, abs=0.2)
    assert row["detected_in_window"] and not row["false_alarm"], row
    assert row["named_right"] and row["isolated_as"] == "sensor p"
    quiet = score_injection(model, _flight(6), "q", 0.0, window_s=5.0)
    assert quiet["delay_s"] is None and not quiet["false_alarm"]
    assert summarise([row, quiet])["p"] == {
        "flights": 1, "detected": 1, "named_right": 1,
        "mean_delay_s": row["delay_s"], "false_alarms": 0,
    }  # fmt: skip
    assert parse_biases("p=0.1,roll=0.05") == {"p": 0.1, "roll": 0.05}
    with pytest.raises(ValueError, match="SIGNAL=VALUE"):
        parse_biases("p:0.1")
