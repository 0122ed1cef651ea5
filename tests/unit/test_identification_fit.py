"""Identification recovers a known command path; the detector finds a stuck output and stays
quiet on nominal data; the airframe file round-trips and refuses another schema."""

from __future__ import annotations

import functools
import math
import re
import tomllib

import numpy as np
import pytest

from fdi_service.airframes import bundled_airframe_path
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
    fit_pairs,
    run_detector,
)
from fdi_service.identification.servo_map import parse_servo_map
from fdi_service.identification.signals import DEFAULT_SIGNALS
from tests.unit._command_path_support import smooth_signals

DT = 0.1
SIGMA, DRIFT = 4.0, 0.5  # us, us/sqrt(s)


def _flight(seed: int, steps: int = 6000, stuck_from: int | None = None):
    """A synthetic flight: smooth random signals, y = theta' phi + b + e on every third step."""
    rng = np.random.default_rng(seed)
    signals = smooth_signals(rng, steps)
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
    calibrated, _ = calibrate(model, flights, false_alarms_per_hour=0.1)
    return calibrated


@functools.cache
def _model_on(*seeds: int) -> CommandPathModel:
    """:func:`_model` of the nominal flights ``seeds``, fitted once for the tests that start
    from it (a frozen model: no test can change another's)."""
    return _model([_flight(seed)[0] for seed in seeds])


def test_detector_is_quiet_on_unseen_nominal_flight_and_finds_a_stuck_output():
    model = _model_on(1, 2, 3)
    nominal, _ = _flight(4)
    run = run_detector(model, nominal)
    channel = model.channels[0]
    assert np.nanmax(run.residual) < channel.threshold
    assert np.nanmax(run.frozen) < channel.frozen_threshold
    stuck, _ = _flight(5, stuck_from=3000)
    run = run_detector(model, stuck)
    residual, frozen = run.residual, run.frozen
    hits = np.flatnonzero(
        (np.nan_to_num(residual[:, 0]) > channel.threshold)
        | (np.nan_to_num(frozen[:, 0]) > channel.frozen_threshold)
    )
    assert hits.size and hits[0] >= 3000
    assert (hits[0] - 3000) * DT < 3.0  # found within 3 s of sticking


def test_a_stuck_output_is_found_through_repeated_gaps_in_the_regressors():
    """Lost frames leave holes in the regressors; a run of repeated outputs goes on across
    them (a run restarted at every hole never reaches frozen_samples)."""
    model = _model_on(1, 2, 3)
    stuck, _ = _flight(5, stuck_from=3000)
    stuck.signals["roll"][2401::6] = math.nan  # a hole every 0.6 s (between fresh samples)
    run = run_detector(model, stuck)
    channel = model.channels[0]
    hits = np.flatnonzero(np.nan_to_num(run.frozen[:, 0]) > channel.frozen_threshold)
    assert hits.size and hits[0] >= 3000
    assert (hits[0] - 3000) * DT < 3.0


def _two_ailerons(seed: int, stuck: str | None = None, stuck_from: int = 3000):
    """Both aileron outputs from one roll command (same PWM), one of them stuck at 1500."""
    flight, _ = _flight(seed)
    aileron = flight.outputs.pop("aileron")
    fresh = flight.fresh.pop("aileron")
    for side in ("aileron_left", "aileron_right"):
        flight.outputs[side] = aileron.copy()
        flight.fresh[side] = fresh
    if stuck:
        flight.outputs[stuck][stuck_from:] = 1500.0
    return flight


def _pair_model(flights) -> CommandPathModel:
    sides = ("aileron_left", "aileron_right")
    channels = tuple(fit_channel(flights, side, REGRESSORS, DT)[0] for side in sides)
    model = CommandPathModel(
        DT, REGRESSORS, channels, modes=(10,), startup_s=5.0, pairs=fit_pairs(flights, sides)
    )
    return calibrate(model, flights, false_alarms_per_hour=0.1)[0]


def _first_pair_finding(model: CommandPathModel, flight: FlightArrays):
    detector = CommandPathDetector(model)
    for k in range(len(flight.time_s)):
        signals = {name: float(values[k]) for name, values in flight.signals.items()}
        outputs = {c: float(v[k]) for c, v in flight.outputs.items()}
        fresh = {c: bool(v[k]) for c, v in flight.fresh.items()}
        pair = [f for f in detector.step(signals, outputs, fresh).findings if f.test == "pair"]
        if pair:
            return k, pair[0].channel
    return None, None


def test_outputs_driven_by_one_command_are_found_and_a_side_that_sticks_is_named():
    train = [_two_ailerons(seed) for seed in (1, 2)]
    pairs = fit_pairs(train, ("aileron_left", "aileron_right"))
    assert len(pairs) == 1
    pair = pairs[0]
    assert (pair.gain, pair.offset, pair.sigma) == pytest.approx((1.0, 0.0, 1.0), abs=1e-6)
    model = _pair_model(train)
    assert _first_pair_finding(model, _two_ailerons(4)) == (None, None)  # unseen nominal
    for side in ("aileron_left", "aileron_right"):
        step, named = _first_pair_finding(model, _two_ailerons(5, stuck=side))
        assert named == side
        assert step >= 3000 and (step - 3000) * DT < 1.5  # two or three fresh samples


def test_outputs_that_do_not_follow_each_other_are_no_pair():
    flight = _two_ailerons(1)
    rng = np.random.default_rng(0)
    flight.outputs["aileron_right"] = flight.outputs["aileron_right"] + np.round(
        rng.normal(0.0, 8.0, len(flight.time_s))
    )
    assert fit_pairs([flight], ("aileron_left", "aileron_right")) == ()


def test_detector_is_not_armed_outside_its_modes():
    model = _model_on(1)
    detector = CommandPathDetector(model)
    signals = {name: 0.0 for name in needed_signals(REGRESSORS)}
    step = detector.step({**signals, "mode": 3.0}, {"aileron": 1500.0}, {"aileron": True})
    assert not step.observable and step.findings == ()


def _document(model):
    return airframe_document(
        name="test",
        description="synthetic",
        servo_map=parse_servo_map("5:aileron"),
        signals={name: DEFAULT_SIGNALS[name] for name in needed_signals(model.regressors)},
        model=model,
        provenance={"created": "now", "logs": [{"log": "a.tlog", "sha256": "0" * 64}]},
        fit={"aileron": {"samples": 3}},
    )


def test_airframe_file_round_trips_through_toml():
    model = _model_on(1)
    text = to_toml(_document(model), "a comment")
    loaded = load_identified(tomllib.loads(text), "test.toml")
    again = loaded.command_path
    assert again.regressors == model.regressors
    assert again.modes == model.modes
    np.testing.assert_allclose(again.channels[0].theta, model.channels[0].theta, rtol=1e-8)
    assert again.channels[0].threshold == pytest.approx(model.channels[0].threshold, rel=1e-8)
    assert loaded.servo_map.outputs == {5: "aileron"}
    assert loaded.provenance["logs"][0]["log"] == "a.tlog"


def test_airframe_file_round_trips_its_pairs():
    model = _pair_model([_two_ailerons(1)])
    doc = _document(model)
    doc["servos"] = {"5": "aileron_left", "6": "aileron_right"}
    loaded = load_identified(tomllib.loads(to_toml(doc)), "test.toml").command_path
    assert loaded.pair_samples == model.pair_samples
    (again,), (pair,) = loaded.pairs, model.pairs
    assert (again.first, again.second) == (pair.first, pair.second)
    numbers = ("gain", "offset", "sigma", "threshold")
    assert [getattr(again, k) for k in numbers] == pytest.approx(
        [getattr(pair, k) for k in numbers], rel=1e-8, abs=1e-9
    )
    del doc["command_path"]["pair"][0]["second"]
    with pytest.raises(ConfigError, match=re.escape("pair[0].second")):
        load_identified(tomllib.loads(to_toml(doc)), "test.toml")


def test_another_schema_or_a_mismatched_map_is_refused():
    model = _model_on(1)
    doc = tomllib.loads(to_toml(_document(model)))
    with pytest.raises(ConfigError, match="schema 2"):
        load_identified({**doc, "schema_version": 2}, "x.toml")
    with pytest.raises(ConfigError, match="not in the \\[servos\\] map"):
        load_identified({**doc, "servos": {"3": "throttle"}}, "x.toml")


def _bundled_carbonz() -> dict:
    return tomllib.loads(bundled_airframe_path("carbonz").read_text())


@pytest.mark.parametrize(
    ("edit", "key", "why"),
    [
        (lambda d: d["response"]["states"].__setitem__(5, "yaw"), "response.states", "'yaw'"),
        (
            lambda d: d["command_path"]["regressors"].__setitem__(1, "nav_yaw"),
            "command_path.regressors",
            "'nav_yaw'",
        ),
        (
            lambda d: d["redundancy"]["pair"][0].__setitem__("first_signal", "imu9_p"),
            "redundancy.pair[0] signals",
            "'imu9_p'",
        ),
        (
            lambda d: d["redundancy"]["signals"].__setitem__("imu1_p", ["RAW_IMU.xgyro*k"]),
            "redundancy.signals.imu1_p",
            "factor 'k' is not a number",
        ),
        (lambda d: d["signals"].__setitem__("climb", "VFR_HUD.climb"), "signals.climb", "a list"),
    ],
    ids=["state", "regressor", "pair", "factor", "not-a-list"],
)
def test_a_hand_edited_airframe_naming_what_it_does_not_read_is_refused_at_load(edit, key, why):
    """A test on a signal the file does not read would see it absent on every step and never
    test: refused by name at load, not met silently in flight (or as a traceback)."""
    doc = _bundled_carbonz()
    load_identified(doc, "carbonz.toml")  # as bundled: loads
    edit(doc)
    with pytest.raises(ConfigError, match=re.escape(key)) as refused:
        load_identified(doc, "carbonz.toml")
    assert why in str(refused.value)
