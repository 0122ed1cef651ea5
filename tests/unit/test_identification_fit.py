"""Identification recovers a known command path; the detector finds a stuck output and stays
quiet on nominal data; the airframe file round-trips and refuses another schema."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from fdi_service.config import ConfigError
from fdi_service.estimation.command_path import (
    REGRESSORS,
    CommandPathDetector,
    CommandPathModel,
    needed_signals,
)
from fdi_service.identification.airframe_file import (
    airframe_document,
    load_identified,
    to_toml,
)
from fdi_service.identification.command_path import (
    FlightArrays,
    calibrate,
    fit_channel,
    run_detector,
)
from fdi_service.identification.servo_map import parse_servo_map

DT = 0.1
SIGMA, DRIFT = 4.0, 0.5  # us, us/sqrt(s)


def _flight(seed: int, steps: int = 6000, stuck_from: int | None = None):
    """A synthetic flight: smooth random signals, y = theta' phi + b + e on every third step."""
    rng = np.random.default_rng(seed)
    signals = {}
    for name in needed_signals(REGRESSORS):
        walk = np.cumsum(rng.normal(0.0, 1.0, steps))
        smooth = np.convolve(np.diff(walk, prepend=0.0), np.ones(3) / 3, mode="same")
        signals[name] = smooth / (smooth.std() or 1.0)
    signals["mode"] = np.full(steps, 10.0)
    names = list(needed_signals(REGRESSORS))
    theta = np.zeros(len(REGRESSORS))
    theta[0] = 1500.0
    for i, name in enumerate(REGRESSORS[1:], start=1):
        theta[i] = 40.0 * math.sin(3.0 * i + 1.0) if not name.startswith("lag") else 0.0
    from fdi_service.identification.command_path import regressor_matrix

    flight = FlightArrays(
        name=f"synthetic-{seed}",
        time_s=np.arange(steps) * DT,
        signals=signals,
        outputs={},
        fresh={},
        use=np.ones(steps, dtype=bool),
    )
    phi = regressor_matrix(flight, REGRESSORS)
    drift = np.cumsum(rng.normal(0.0, DRIFT * math.sqrt(DT), steps))
    y = phi @ theta + drift + rng.normal(0.0, SIGMA, steps)
    fresh = np.zeros(steps, dtype=bool)
    fresh[::3] = True
    y = np.where(fresh, y, np.nan)
    y_held = y.copy()
    for k in range(1, steps):  # the output holds between fresh samples, as PWM does
        if not fresh[k]:
            y_held[k] = y_held[k - 1]
    if stuck_from is not None:
        y_held[stuck_from:] = 1500.0
    flight.outputs["aileron"] = np.round(y_held)
    flight.fresh["aileron"] = fresh
    assert names  # the regressors need signals
    return flight, theta


def test_fit_recovers_a_known_command_path():
    flights, theta = zip(*(_flight(seed) for seed in (1, 2, 3)), strict=True)
    channel, figures = fit_channel(flights, "aileron", REGRESSORS, DT)
    truth = theta[0]  # the same theta flies every synthetic flight
    strong = np.abs(truth[1:]) > 5.0
    error = np.abs(channel.theta[1:] - truth[1:])[strong] / np.abs(truth[1:][strong])
    assert error.max() < 0.05, error  # every clearly non-zero coefficient within 5 %
    assert figures["samples"] > 5000
    assert 0.7 * SIGMA < channel.sigma < 1.5 * SIGMA
    assert channel.direction == "both"


def _model(flights) -> CommandPathModel:
    channel, _ = fit_channel(flights, "aileron", REGRESSORS, DT)
    model = CommandPathModel(DT, REGRESSORS, (channel,), modes=(10,), startup_s=5.0)
    calibrated, _ = calibrate(model, flights, margin=1.5, residual_margin=3.0)
    return calibrated


def test_detector_is_quiet_on_unseen_nominal_flight_and_finds_a_stuck_output():
    train = [_flight(seed)[0] for seed in (1, 2, 3)]
    model = _model(train)
    nominal, _ = _flight(4)
    residual, frozen = run_detector(model, nominal)
    channel = model.channels[0]
    assert np.nanmax(residual) < channel.threshold
    assert np.nanmax(frozen) < channel.frozen_threshold
    stuck, _ = _flight(5, stuck_from=3000)
    residual, frozen = run_detector(model, stuck)
    hits = np.flatnonzero(
        (np.nan_to_num(residual[:, 0]) > channel.threshold)
        | (np.nan_to_num(frozen[:, 0]) > channel.frozen_threshold)
    )
    assert hits.size and hits[0] >= 3000
    assert (hits[0] - 3000) * DT < 3.0  # found within 3 s of sticking


def test_detector_is_not_armed_outside_its_modes():
    model = _model([_flight(1)[0]])
    detector = CommandPathDetector(model)
    signals = {name: 0.0 for name in needed_signals(REGRESSORS)}
    step = detector.step({**signals, "mode": 3.0}, {"aileron": 1500.0}, {"aileron": True})
    assert not step.observable and step.findings == ()


def _document(model):
    return airframe_document(
        name="test",
        description="synthetic",
        servo_map=parse_servo_map("5:aileron"),
        signals={"roll": ("ATTITUDE.roll",)},
        model=model,
        provenance={"created": "now", "logs": [{"log": "a.tlog", "sha256": "0" * 64}]},
        fit={"aileron": {"samples": 3}},
    )


def test_airframe_file_round_trips_through_toml():
    model = _model([_flight(1)[0]])
    text = to_toml(_document(model), "a comment")
    loaded = load_identified(tomllib.loads(text), "test.toml")
    again = loaded.command_path
    assert again.regressors == model.regressors
    assert again.modes == model.modes
    np.testing.assert_allclose(again.channels[0].theta, model.channels[0].theta, rtol=1e-8)
    assert again.channels[0].threshold == pytest.approx(model.channels[0].threshold, rel=1e-8)
    assert loaded.servo_map.outputs == {5: "aileron"}
    assert loaded.provenance["logs"][0]["log"] == "a.tlog"


def test_another_schema_or_a_mismatched_map_is_refused():
    model = _model([_flight(1)[0]])
    doc = tomllib.loads(to_toml(_document(model)))
    with pytest.raises(ConfigError, match="schema 2"):
        load_identified({**doc, "schema_version": 2}, "x.toml")
    with pytest.raises(ConfigError, match="not in the \\[servos\\] map"):
        load_identified({**doc, "servos": {"3": "throttle"}}, "x.toml")
