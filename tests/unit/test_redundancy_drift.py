"""The drift pairs: a baro drifting 0.5 m/s, or a pitot falling 1 m/s each second, keeps
departing on one side of its reference; a CUSUM of the departures finds it where no single
window stands out, names the sensor in the owner's terms, and stays at 0 on nominal flight."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.estimation.redundancy import (
    SEA_LEVEL_PA,
    RedundancyDetector,
    RedundantPair,
    _cusum_step,
    _PairState,
    baro_altitude,
)
from fdi_service.identification.airframe_file import load_redundancy, redundancy_table
from fdi_service.identification.fit_report import _format_redundancy
from fdi_service.identification.redundancy import (
    DRIFT_ALLOWANCE,
    run_on_flight,
)
from tests.unit.test_redundancy import _changed, _flight, fit_on_twelve, untested_and_at_one


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    return fit_on_twelve(tmp_path_factory)  # the fit test_redundancy starts from too


def _drift_only(model):
    """The model with its drift pairs alone (the step pairs would see a fast drift first)."""
    return replace(model, pairs=tuple(p for p in model.pairs if p.drift > 0))


def _baro_drift(flight, rate: float, start_s: float):
    """The baro's pressure as a baro drifting ``rate`` m/s from ``start_s`` would read."""
    height = baro_altitude(flight.signals["baro_pa"])
    height = height + rate * np.clip(flight.time_s - start_s, 0.0, None)
    pressure = SEA_LEVEL_PA * np.power(1.0 - height / 44330.77, 1.0 / 0.190263)
    return _changed(flight, baro_pa=pressure)


def _pitot_fall(flight, rate: float, start_s: float):
    """A pitot whose airspeed and pressure fall ``rate`` m/s each second from ``start_s``."""
    speed = flight.signals["pitot_airspeed"]
    fallen = np.clip(speed - rate * np.clip(flight.time_s - start_s, 0.0, None), 0.0, None)
    pressure = flight.signals["pitot_diff_pa"] * (fallen / speed) ** 2
    return _changed(flight, pitot_airspeed=fallen, pitot_diff_pa=pressure)


def _found(model, flight):
    findings = run_on_flight(model, flight)["findings"]
    return [(round(t, 1), f.kind, f.name, f.test) for t, f in findings]


def test_the_fit_adds_a_drift_pair_for_the_pitot_and_the_baro(fitted):
    model, report = fitted
    drift = {(p.quantity, p.first, p.second) for p in model.pairs if p.drift > 0}
    assert drift == {("airspeed", "pitot", "triangle"), ("baro altitude", "baro", "GPS")}
    for p in model.pairs:
        if p.drift > 0:
            assert p.drift == DRIFT_ALLOWANCE and len(p.windows) == len(p.window_ratio) == 1
            assert math.isfinite(p.threshold) and p.threshold > 0
    rows = [line for line in _format_redundancy(report) if " drift " in f"{line} "]
    assert len(rows) == 2


def test_the_drift_pairs_round_trip_through_the_airframe_table(fitted):
    model, _ = fitted
    assert load_redundancy(redundancy_table(model)) == model


def test_nominal_flights_leave_the_drift_sums_at_zero_mostly(fitted):
    model, _ = fitted
    drift = _drift_only(model)
    for seed in (20, 21):
        run = run_on_flight(drift, _flight(seed))
        assert run["findings"] == []
        assert float(np.max(run["statistics"])) < 0.5 * min(p.threshold for p in drift.pairs)


def test_a_baro_drifting_half_a_metre_a_second_is_found_and_named(fitted):
    model, _ = fitted
    flight = _baro_drift(_flight(22), 0.5, 60.0)
    found = _found(_drift_only(model), flight)
    isolated = [f for f in found if f[1] == "isolated"]
    assert isolated and isolated[0][2] == "baro altitude" and isolated[0][3] == "drift"
    assert 60.0 < isolated[0][0] <= 75.0
    assert _found(model, flight)[0][2] == "baro altitude"  # the whole model names it too


def test_a_pitot_falling_a_metre_a_second_is_found_and_named(fitted):
    model, _ = fitted
    found = _found(_drift_only(model), _pitot_fall(_flight(23), 1.0, 60.0))
    isolated = [f for f in found if f[1] == "isolated"]
    assert isolated and isolated[0][2] == "airspeed (pitot)" and isolated[0][3] == "drift"
    assert 60.0 < isolated[0][0] <= 70.0


def test_a_baro_off_from_the_start_is_said_once_though_its_step_and_drift_pairs_both_decline(
    fitted,
):
    model, _ = fitted
    flight = _changed(_flight(24), baro_pa=_flight(24).signals["baro_pa"] - 600.0)  # ~50 m
    problems = run_on_flight(model, flight)["problems"]
    baro = [p for p in problems if p.startswith("baro altitude: baro against GPS")]
    pairs = [p for p in model.pairs if p.quantity == "baro altitude"]
    assert {p.drift > 0 for p in pairs} == {True, False}  # a step and a drift pair of the units
    assert len(baro) == 1 and "disagree from the start" in baro[0]


def test_a_drift_the_other_way_is_found_too(fitted):
    model, _ = fitted
    found = _found(_drift_only(model), _baro_drift(_flight(24), -0.5, 60.0))
    assert [f[2] for f in found if f[1] == "isolated"][:1] == ["baro altitude"]


def test_the_cusum_waits_for_departures_beyond_its_allowance_and_then_sums_them():
    pair = RedundantPair("baro altitude", "baro", "GPS", "baro_altitude", "gps_alt", 1.0, 0.0,
                         0, 1.0, (10,), (0.5,), 5.0, 30.0, single=True, drift=3.0)  # fmt: skip
    state = _PairState()
    for z in (1.0, -1.4, 1.5):  # within the allowance (z / ratio: 2, -2.8, 3)
        state.departures = (z,)
        assert _cusum_step(pair, state) == 0.0
    sums = []
    for z in (2.0, 2.5, 3.0):  # 4, 5, 6 spreads: 1, 2 and 3 over the allowance
        state.departures = (z,)
        sums.append(_cusum_step(pair, state))
    assert sums == pytest.approx([1.0, 3.0, 6.0])
    state.departures = (math.nan,)  # no complete window: the sums are kept
    assert _cusum_step(pair, state) == pytest.approx(6.0)
    state.departures = (-2.0,)  # back under: the upward sum falls by 4 + 3
    assert _cusum_step(pair, state) == pytest.approx(1.0)
    assert state.cusum == pytest.approx((0.0, 1.0))


def test_a_cleared_drift_fault_starts_its_sums_again(fitted):
    model, _ = fitted
    drift = _drift_only(model)
    flight = _baro_drift(_flight(25), 0.5, 50.0)
    t = flight.time_s
    back = _changed(flight, baro_pa=np.where(t < 70.0, flight.signals["baro_pa"],
                                             _flight(25).signals["baro_pa"]))  # fmt: skip
    detector = RedundancyDetector(drift)
    kinds = []
    for k in range(len(t)):
        signals = {n: float(v[k]) for n, v in back.signals.items()}
        fresh = {n: bool(v[k]) for n, v in back.fresh.items()}
        kinds += [(f.kind, round(float(t[k]), 1)) for f in detector.step(signals, fresh)]
    assert [k for k, _ in kinds][:2] == ["detected", "isolated"]
    cleared = [when for k, when in kinds if k == "cleared"]
    assert cleared and 70.0 < cleared[0] <= 76.0
    baro = next(i for i, p in enumerate(drift.pairs) if p.quantity == "baro altitude")
    assert detector._state[baro].cusum == (0.0, 0.0) or not detector._state[baro].alarm


@pytest.mark.parametrize(
    ("field", "bad"),
    [("drift", -1.0), ("drift", math.inf), ("drift", "3"), ("drift", True),
     ("roughness", 1), ("roughness", "yes"), ("roughness", 0.0)],
)  # fmt: skip
def test_an_airframe_with_a_bad_drift_allowance_or_roughness_flag_is_refused_by_name(
    fitted, field, bad
):
    from fdi_service.config import ConfigError

    model, _ = fitted
    table = redundancy_table(model)
    table["pair"][-1][field] = bad
    with pytest.raises(ConfigError, match=rf"redundancy\.pair\[\d+\]\.{field}"):
        load_redundancy(table)


def test_the_fit_derives_a_drift_pair_s_sums_for_its_ratios_as_the_detector_sums_them(fitted):
    from fdi_service.identification.redundancy import _statistics_with_ratios

    model, _ = fitted
    untested, at_one = untested_and_at_one(model)
    flight = _pitot_fall(_baro_drift(_flight(26), 0.5, 40.0), 0.3, 80.0)  # not down to 0
    first = run_on_flight(at_one, flight)
    derived = _statistics_with_ratios(untested, first)
    rerun = run_on_flight(untested, flight)["statistics"]
    columns = [j for j, p in enumerate(model.pairs) if p.drift > 0]
    assert derived is not None and all((rerun[:, j] > 10.0).any() for j in columns)
    np.testing.assert_allclose(derived, rerun, rtol=1e-12)


def test_a_drift_pairs_spread_is_its_flights_mean_spread_plus_one_deviation(fitted):
    """The CUSUM adds every departure past its allowance up, so a new flight that wanders more
    than the pooled flights would sum its nominal wander: the drift pair's window spread is
    the flights' own spreads' mean plus one standard deviation (where that is the wider)."""
    from fdi_service.identification.redundancy import _spread

    model, _ = fitted
    _, at_one = untested_and_at_one(model)  # the run the fit derives its spreads from
    runs = [run_on_flight(at_one, _flight(s)) for s in range(12)]
    for j, pair in enumerate(model.pairs):
        departures = [run["departures"][:, j, 0] for run in runs]
        pooled = _spread(np.concatenate(departures))
        if pair.drift == 0:
            assert pair.window_ratio[0] == pytest.approx(pooled, rel=1e-9)
            continue
        each = np.array([_spread(d) for d in departures])
        wider = max(pooled, float(each.mean() + each.std()))
        assert pair.window_ratio[0] == pytest.approx(wider, rel=1e-9)
        assert pair.window_ratio[0] > pooled  # twelve flights alike still differ


def _spreads_after_a_step(model, flight, quantity: str) -> tuple[float, float]:
    """The running spread of ``quantity``'s drift pair at 59.9 s and at 64 s of ``flight``."""
    detector = RedundancyDetector(model)
    j = next(i for i, p in enumerate(model.pairs) if p.quantity == quantity)
    spreads = {}
    for k, t in enumerate(flight.time_s):
        signals = {n: float(v[k]) for n, v in flight.signals.items()}
        fresh = {n: bool(v[k]) for n, v in flight.fresh.items()}
        detector.step(signals, fresh)
        spreads[round(float(t), 1)] = math.sqrt(detector._state[j].var)
    return spreads[59.9], spreads[64.0]


def test_a_step_widens_the_pitots_drift_spread_but_hardly_the_baros(fitted):
    """The baro / GPS difference has no gusts in it: its drift pair's spread follows it as a
    step pair's does (clipped) and only while the CUSUM holds nothing, so a baro stepping 4
    sigmas off widens the spread that whitens it by under 4 % (8 % when it followed the
    step's squares unclipped until the sums reached the quiet limit). The pitot's against the
    triangle widens with a rough patch as fast as it comes: a 6-sigma step widens it more."""
    model, _ = fitted
    drift = _drift_only(model)
    baro = next(p for p in drift.pairs if p.quantity == "baro altitude")
    pitot = next(p for p in drift.pairs if p.quantity == "airspeed")
    flight = _flight(27)
    on = flight.time_s >= 60.0
    height = baro_altitude(flight.signals["baro_pa"]) + 4.0 * baro.sigma * on
    pressure = SEA_LEVEL_PA * np.power(1.0 - height / 44330.77, 1.0 / 0.190263)
    before, after = _spreads_after_a_step(
        drift, _changed(flight, baro_pa=pressure), "baro altitude"
    )
    assert before < after < 1.04 * before
    speed = flight.signals["pitot_airspeed"]
    stepped = speed + 6.0 * pitot.sigma * on
    pressure = flight.signals["pitot_diff_pa"] * (stepped / speed) ** 2
    pitot_step = _changed(flight, pitot_airspeed=stepped, pitot_diff_pa=pressure)
    before, after = _spreads_after_a_step(drift, pitot_step, "airspeed")
    assert after > 1.04 * before
