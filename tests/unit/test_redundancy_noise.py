"""The roughness pair: a pitot that turns noisy (water in its line) reads erratically about the
right value, which moves no window's mean; the square of the difference's change from one
pitot sample to the next finds it, names the airspeed (pitot) with the test "noise", raises
nothing on nominal flight and clears once the pitot reads smoothly again.

The flights are test_redundancy's with the pitot/triangle difference wandering slowly by
+-1.5 m/s (a wind estimate's slow error, as on ALFA, where the difference spreads 1.35 m/s and
changes 0.44-0.87 m/s rms between pitot samples): the spread that widens the step test is
not in the change from one sample to the next."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.estimation.redundancy import (
    ROUGHNESS_GAP_STEPS,
    _PairState,
    roughness,
)
from fdi_service.identification.airframe_file import load_redundancy, redundancy_table
from fdi_service.identification.redundancy import (
    PRESSURE_ROUGHNESS_WINDOWS,
    ROUGHNESS_WINDOWS,
    _statistics_with_ratios,
    fit_redundancy,
    run_on_flight,
)
from tests.unit.test_redundancy import DT, STEPS, _changed, _flight, untested_and_at_one

NOISE_FROM_S, NOISE_TO_S = 60.0, 80.0
PITOT_TRIANGLE = "airspeed: pitot / triangle"


def _wandering(seed: int):
    """test_redundancy's flight ``seed`` with the pitot's airspeed (and its pressure) off the
    triangle by a slow wander of two sines (25 s and 47 s), 1.5 m/s together at most."""
    flight = _flight(seed)
    t = flight.time_s
    rng = np.random.default_rng(seed + 100)
    wander = sum(0.75 * np.sin(2.0 * np.pi * t / period + rng.uniform(0.0, 2.0 * np.pi))
                 for period in (25.0, 47.0))  # fmt: skip
    speed = flight.signals["pitot_airspeed"]
    pressure = flight.signals["pitot_diff_pa"] * ((speed + wander) / speed) ** 2
    return _changed(flight, pitot_airspeed=speed + wander, pitot_diff_pa=pressure)


@pytest.fixture(scope="module")
def fitted():
    """The tails' fitted shapes as they are (``shape_margin`` 0): the roughness pair's mechanism
    is tested here, the threshold method in test_identification_thresholds. These flights'
    roughness statistic is so heavy (shape 0.47 fitted from 71 blocks) that its standard error
    takes it to the heaviest shape allowed, 1153 against 821, where a 2 m/s noise crosses it on
    seed 33 and not on seed 39 (on ALFA the pair had too few blocks to fit a shape: unchanged)."""
    return fit_redundancy([_wandering(s) for s in range(12)], DT, shape_margin=0.0)


def _pitot_triangle(model):
    """The model's pitot/triangle pairs alone (step, drift and roughness): the pitot's own
    pressure, noisy with it at 10 Hz, would be tested by the pressure/triangle pair too."""
    return replace(model, pairs=tuple(p for p in model.pairs if p.label == PITOT_TRIANGLE))


def _noisy_pitot(flight, std: float, seed: int = 7, start_s: float = NOISE_FROM_S,
                 end_s: float = NOISE_TO_S):  # fmt: skip
    """The pitot's airspeed and its pressure, as a pitot adding Gaussian noise of ``std`` m/s
    to each of its samples from ``start_s`` to ``end_s`` would read them."""
    rng = np.random.default_rng(seed)
    t = flight.time_s
    on = (t >= start_s) & (t < end_s)
    speed = flight.signals["pitot_airspeed"]
    noisy = np.where(on, np.clip(speed + std * rng.standard_normal(len(t)), 0.0, None), speed)
    pressure = flight.signals["pitot_diff_pa"] * (noisy / speed) ** 2
    return _changed(flight, pitot_airspeed=noisy, pitot_diff_pa=pressure)


def _rough_only(model):
    """The pitot / triangle roughness pair alone (its pressure's, noisy with it, beside it)."""
    return replace(model, pairs=tuple(p for p in model.pairs
                                      if p.roughness and p.label == PITOT_TRIANGLE))  # fmt: skip


def _found(model, flight):
    findings = run_on_flight(model, flight)["findings"]
    return [(round(t, 1), f.kind, f.name, f.test) for t, f in findings]


def test_the_fit_adds_a_roughness_pair_for_the_pitot_and_its_pressure_against_the_triangle(
    fitted,
):
    model, report = fitted
    rough = [p for p in model.pairs if p.roughness]
    assert [(p.quantity, p.first, p.second) for p in rough] == [
        ("airspeed", "pitot", "triangle"), ("airspeed", "pitot pressure", "triangle")
    ]  # fmt: skip
    assert rough[1].windows == PRESSURE_ROUGHNESS_WINDOWS  # 1-2 s of the 10 Hz pressure
    pair = rough[0]
    step = next(p for p in model.pairs if p.label == pair.label and p.drift == 0 and p is not pair)
    assert (pair.scale, pair.lag, pair.start_limit) == (step.scale, step.lag, step.start_limit)
    assert pair.windows == ROUGHNESS_WINDOWS and len(pair.window_ratio) == len(pair.windows)
    assert pair.frozen_samples == 0 and math.isfinite(pair.threshold) and pair.threshold > 0
    # sigma is the squared change's, far under the wandering difference's own spread
    assert 0.0 < pair.sigma < 0.5 * step.sigma
    assert [r.get("test") for r in report["pairs"]].count("noise") == 2


def test_the_roughness_of_a_sample_is_its_squared_change_and_nan_after_a_gap():
    state = _PairState()
    assert math.isnan(roughness(state, 1.0, 0))  # no previous sample
    assert roughness(state, 1.5, 4) == pytest.approx(0.25)
    assert roughness(state, 0.5, 8) == pytest.approx(1.0)
    assert math.isnan(roughness(state, math.nan, 12))  # an absent difference
    assert math.isnan(roughness(state, 0.7, 16))  # the first sample after it
    assert roughness(state, 1.7, 20) == pytest.approx(1.0)
    assert math.isnan(roughness(state, 1.7, 21 + ROUGHNESS_GAP_STEPS))  # too long apart


def test_a_change_across_a_lost_sample_is_no_roughness():
    """A unit sampled every 4 steps: a 5-step gap is its jitter, an 8-step one a lost sample,
    whose change spans two intervals (a nominal transient seen in one change looks rougher);
    for a unit sampled every step or two, a 2-step gap is its own and 3 steps a lost one."""
    slow = _PairState()
    got = [roughness(slow, v, k) for v, k in ((0.0, 0), (0.1, 4), (0.2, 8), (0.3, 13), (1.3, 21),
                                              (1.4, 25))]  # fmt: skip
    assert math.isnan(got[0]) and got[1:4] == pytest.approx([0.01, 0.01, 0.01])
    assert math.isnan(got[4]) and got[5] == pytest.approx(0.01)
    fast = _PairState()
    got = [roughness(fast, v, k) for v, k in ((0.0, 0), (0.1, 1), (0.2, 2), (0.3, 4), (0.4, 7))]
    assert got[3] == pytest.approx(0.01) and math.isnan(got[4])


def test_nominal_flights_raise_nothing_on_the_roughness_pair(fitted):
    model, _ = fitted
    rough = _rough_only(model)
    for seed in (30, 31, 32):
        run = run_on_flight(rough, _wandering(seed))
        assert run["findings"] == [] and run["problems"] == []
        assert float(np.max(run["statistics"])) < 0.5 * rough.pairs[0].threshold


def test_a_noisy_pitot_is_named_with_the_test_noise_and_cleared_after(fitted):
    model, _ = fitted
    for seed in (33, 39):
        found = _found(_pitot_triangle(model), _noisy_pitot(_wandering(seed), 2.0))
        assert [f[1] for f in found] == ["detected", "isolated", "cleared"], found
        assert all(f[2:] == ("airspeed (pitot)", "noise") for f in found)
        assert NOISE_FROM_S < found[0][0] <= NOISE_TO_S - 5.0  # nothing on the nominal part
        assert NOISE_TO_S < found[-1][0] <= NOISE_TO_S + 5.0


def test_the_step_and_drift_pairs_alone_do_not_see_that_noise(fitted):
    model, _ = fitted
    pairs = _pitot_triangle(model).pairs
    others = replace(model, pairs=tuple(p for p in pairs if not p.roughness))
    assert len(others.pairs) == 2
    for seed in (33, 39):
        assert _found(others, _noisy_pitot(_wandering(seed), 2.0)) == []


def test_a_smoother_difference_is_no_noise(fitted):
    """Departures downward (a pitot whose own noise goes) do not count: a pitot that stops
    moving is the stuck test's."""
    model, _ = fitted
    rough = _rough_only(model)
    flight = _wandering(34)
    t = flight.time_s
    wander = flight.signals["pitot_airspeed"] - _flight(34).signals["pitot_airspeed"]
    clean = 18.0 + 2.0 * np.sin(0.05 * t) + wander  # the pitot without its own white noise
    speed = np.where(t >= NOISE_FROM_S, clean, flight.signals["pitot_airspeed"])
    run = run_on_flight(rough, _changed(flight, pitot_airspeed=speed))
    assert run["findings"] == []
    after = (t >= NOISE_FROM_S + 5.0) & (t < NOISE_FROM_S + 15.0)
    assert float(np.max(run["statistics"][after])) == 0.0


def test_a_pitot_noisy_from_the_start_is_reported_and_not_tested_for_noise(fitted):
    model, _ = fitted
    rough = _rough_only(model)
    flight = _noisy_pitot(_wandering(35), 3.0, start_s=0.0, end_s=STEPS)
    run = run_on_flight(rough, flight)
    assert run["findings"] == []
    assert len(run["problems"]) == 1 and "rough from the start" in run["problems"][0]


def test_units_that_disagree_from_the_start_leave_the_roughness_pair_off_too(fitted):
    """The step pair's verdict is the roughness pair's: a pitot 20 m/s under the triangle
    (ALFA's September pitot) is reported once, by the step pair, and tested by neither."""
    model, _ = fitted
    flight = _wandering(36)
    low = _changed(flight, pitot_airspeed=flight.signals["pitot_airspeed"] - 15.0)
    run = run_on_flight(_pitot_triangle(model), _noisy_pitot(low, 2.0))
    assert run["findings"] == []
    # one line for the step and the drift pair (the same words); the roughness pair is quiet
    assert len(run["problems"]) == 1 and "disagree from the start" in run["problems"][0]


def test_the_roughness_pair_round_trips_and_an_old_file_loads_without_it(fitted):
    model, _ = fitted
    table = redundancy_table(model)
    assert load_redundancy(table) == model
    for pair in table["pair"]:
        del pair["roughness"]
    old = load_redundancy(table)
    assert not any(p.roughness for p in old.pairs)  # an old file's pairs are step/drift pairs


def test_the_fit_derives_the_roughness_statistic_for_its_ratios_as_the_detector_does(fitted):
    model, _ = fitted
    untested, at_one = untested_and_at_one(model)
    flight = _noisy_pitot(_wandering(37), 2.0)
    first = run_on_flight(at_one, flight)
    derived = _statistics_with_ratios(untested, first)
    rerun = run_on_flight(untested, flight)["statistics"]
    column = next(j for j, p in enumerate(model.pairs) if p.roughness)
    assert derived is not None and (rerun[:, column] > 10.0).any()
    np.testing.assert_allclose(derived, rerun, rtol=1e-12)
