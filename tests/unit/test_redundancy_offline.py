"""The redundancy detector's offline shortcuts against what they stand for: the sampling rule
on whole arrays against the same rule step by step, and the statistics derived for other
window ratios against a run of the detector with them (the same zeros and NaNs, the numbers to
a tolerance); where something was found the derivation declines and the detector runs."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.estimation.redundancy import RedundancyModel, _sampled
from fdi_service.identification.redundancy import (
    _statistics_with_ratios,
    fit_redundancy,
    run_on_flight,
)
from tests.unit.test_redundancy import DT, _changed, _flight


@pytest.mark.parametrize("sample_on", ["both", "first", "second", "either"])
def test_the_sampling_rule_on_arrays_is_the_rule_of_each_step(sample_on):
    rng = np.random.default_rng(4)
    steps = 300
    fresh = {n: rng.random(steps) < 0.6 for n in ("imu1_q", "imu2_q", "gps_vn")}
    stamps = {n: np.round(rng.uniform(0.0, 12.0, steps)) for n in ("imu1_ms", "imu2_ms")}
    stamps["imu2_ms"][::9] = np.nan  # an absent stamp: no sample of two IMUs
    for pair in _fitted_on_two().pairs:
        pair = replace(pair, sample_on=sample_on)
        with np.errstate(invalid="ignore"):
            whole = np.broadcast_to(_sampled(pair, fresh, stamps), (steps,))
        each = [
            _sampled(
                pair,
                {n: bool(v[k]) for n, v in fresh.items()},
                {n: float(v[k]) for n, v in stamps.items()},
            )
            for k in range(steps)
        ]
        assert all(isinstance(value, bool) for value in each)
        np.testing.assert_array_equal(whole, each, err_msg=pair.label)


@functools.cache
def _fitted_on_two() -> RedundancyModel:
    """The model fitted on two short flights, once for each rule's test (never changed: each
    takes its pairs with its own rule)."""
    return fit_redundancy([_flight(s, steps=400) for s in (1, 2)], DT)[0]


def _untested(model: RedundancyModel, ratios: bool) -> RedundancyModel:
    """The model with no threshold and no quiet limit (as its thresholds are first fitted), its
    ratios at 1 or kept."""
    return replace(
        model,
        pairs=tuple(
            replace(
                p,
                threshold=np.inf,
                quiet_limit=np.inf,
                window_ratio=p.window_ratio if ratios else (1.0,) * len(p.windows),
            )
            for p in model.pairs
        ),
    )


@pytest.fixture(scope="module")
def fitted() -> RedundancyModel:
    return fit_redundancy([_flight(s) for s in range(4)], DT)[0]


def test_statistics_for_other_ratios_are_those_of_a_run_with_them(fitted):
    assert any(r != 1.0 for p in fitted.pairs for r in p.window_ratio)
    flight = _flight(11)
    first = run_on_flight(_untested(fitted, ratios=False), flight)
    assert not first["findings"]
    derived = _statistics_with_ratios(_untested(fitted, ratios=True), first)
    rerun = run_on_flight(_untested(fitted, ratios=True), flight)["statistics"]
    assert derived is not None and derived.shape == rerun.shape
    np.testing.assert_array_equal(derived == 0.0, rerun == 0.0)  # the steps without a sample
    np.testing.assert_allclose(derived, rerun, rtol=1e-12)
    assert (rerun > 0).mean() > 0.5


def test_a_run_that_found_something_is_run_again(fitted):
    flight = _flight(12)
    stuck = flight.signals["imu2_q"].copy()
    stuck[500:600] = stuck[500]  # a gyro frozen: the stuck test fires whatever the threshold
    first = run_on_flight(_untested(fitted, ratios=False), _changed(flight, imu2_q=stuck))
    assert first["findings"]
    assert _statistics_with_ratios(_untested(fitted, ratios=True), first) is None


def test_a_model_with_a_threshold_is_not_derived(fitted):
    flight = _flight(13)
    first = run_on_flight(_untested(fitted, ratios=False), flight)
    assert _statistics_with_ratios(fitted, first) is None


def test_a_model_with_a_quiet_limit_is_not_derived(fitted):
    flight = _flight(13)
    first = run_on_flight(_untested(fitted, ratios=False), flight)
    held = _untested(fitted, ratios=True)
    held = replace(held, pairs=(replace(held.pairs[0], quiet_limit=1.0), *held.pairs[1:]))
    assert _statistics_with_ratios(held, first) is None


def test_flights_without_a_second_unit_fit_no_pair_and_no_threshold():
    from fdi_service.estimation.redundancy import UNIT_SIGNALS

    one_unit = [
        replace(f, signals={k: v for k, v in f.signals.items() if k not in UNIT_SIGNALS})
        for f in (_flight(1, steps=400), _flight(2, steps=400))
    ]
    model, report = fit_redundancy(one_unit, DT)
    assert model.pairs == () and report["pairs"] == []
    assert report["expected_false_alarms_per_hour"] == 0.0


def test_a_model_without_pairs_runs_and_derives_nothing_to_test():
    flight = _flight(14, steps=200)
    empty = RedundancyModel(dt=DT, pairs=())
    run = run_on_flight(empty, flight)
    assert run["statistics"].shape == run["sampled"].shape == (200, 0)
    assert _statistics_with_ratios(empty, run).shape == (200, 0)
