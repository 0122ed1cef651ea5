"""The pitot against its own pressure: the airspeed an autopilot reports is its pressure
low-passed, so the pair compares it with the pressure's airspeed through a fitted first-order
low-pass; and a slow departure (an airspeed falling 1 m/s each second) does not widen the
running spread it is measured by as fast as it departs (VARIANCE_CLIP)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.estimation import redundancy as estimation
from fdi_service.estimation.redundancy import AIR_DENSITY, RedundantPair, low_pass, low_passed
from fdi_service.identification.airframe_file import load_redundancy, redundancy_table
from fdi_service.identification.fit_report import _format_redundancy
from fdi_service.identification.redundancy import (
    PITOT_PRESSURE,
    candidates,
    fit_pair,
    fit_redundancy,
    run_on_flight,
)
from tests.unit.test_redundancy import DT, _changed, _flight

GAIN = 0.3  # the low-pass of the synthetic autopilot, a step


def test_the_low_pass_starts_at_its_first_value_and_holds_through_an_absent_one():
    assert low_pass(math.nan, 10.0, GAIN) == 10.0
    assert low_pass(10.0, 20.0, GAIN) == pytest.approx(13.0)
    assert low_pass(13.0, math.nan, GAIN) == 13.0  # absent: the filter waits
    out = low_passed(np.array([10.0, 20.0, math.nan, 20.0]), GAIN)
    np.testing.assert_allclose(out[[0, 1, 3]], [10.0, 13.0, 15.1])
    assert math.isnan(out[2])  # and is absent where its input is
    np.testing.assert_array_equal(low_passed(np.array([1.0, 5.0, 2.0]), 1.0), [1.0, 5.0, 2.0])


def test_a_pair_refuses_a_gain_outside_zero_to_one():
    pair = next(c for c in candidates() if c.second == PITOT_PRESSURE)
    with pytest.raises(ValueError, match=r"smoothing 0\.0 is not in"):
        RedundantPair(pair.quantity, pair.first, pair.second, pair.first_signal,
                      pair.second_signal, 1.0, 0.0, 0, 0.1, (1,), (1.0,), 10.0, 5.0,
                      smoothing=0.0)  # fmt: skip


def _filtered_autopilot(seed: int):
    """A synthetic flight whose reported airspeed is its pitot pressure's airspeed low-passed
    with GAIN a step (plus 0.05 m/s of rounding), sampled one step in four; the pressure at
    every step with 0.3 m/s of noise."""
    flight = _flight(seed)
    rng = np.random.default_rng(100 + seed)
    raw = np.sqrt(2.0 * flight.signals["pitot_diff_pa"] / AIR_DENSITY)
    reported = low_passed(raw, GAIN) + 0.05 * rng.standard_normal(len(raw))
    return _changed(flight, pitot_airspeed=reported)


@pytest.fixture(scope="module")
def filtered():
    flights = [_filtered_autopilot(seed) for seed in range(12)]
    model, report = fit_redundancy(flights, DT)
    return flights, model, report


def test_the_fit_finds_the_autopilots_low_pass_and_the_spread_it_leaves(filtered):
    flights, _, _ = filtered
    candidate = next(c for c in candidates() if c.second == PITOT_PRESSURE)
    fitted, _ = fit_pair(candidate, flights, DT)
    assert fitted["smoothing"] == GAIN and fitted["lag"] == 0
    # through the low-pass the pressure's noise is damped: about 0.12 m/s against the 0.3 of
    # one sample read as it comes
    assert fitted["sigma"] < 0.16
    unsmoothed, _ = fit_pair(replace(candidate, smoothed=False), flights, DT)
    assert unsmoothed["smoothing"] == 1.0 and unsmoothed["sigma"] > 2 * fitted["sigma"]


def test_the_gain_is_written_to_the_airframe_file_read_back_and_reported(filtered):
    _, model, report = filtered
    said = [line for line in _format_redundancy(report) if "low-passed" in line]
    assert said == [
        "  low-passed: airspeed: pitot / pitot pressure: the second through a "
        "first-order low-pass of gain 0.3 a step, as the autopilot filters it"
    ]
    back = load_redundancy(redundancy_table(model))
    gains = {p.label: p.smoothing for p in back.pairs if p.test == "step"}
    assert gains["airspeed: pitot / pitot pressure"] == GAIN
    assert gains["airspeed: pitot / triangle"] == 1.0  # only the pitot's own pressure
    table = redundancy_table(model)
    for pair in table["pair"]:
        pair.pop("smoothing")  # a file written before: the second as read
    assert {p.smoothing for p in load_redundancy(table).pairs} == {1.0}


def _falling(flight, start_s: float, rate: float = 1.0):
    """The reported airspeed alone falling ``rate`` m/s each second from ``start_s`` (the
    pitot's pressure as it was: a fault of the airspeed the autopilot reports)."""
    t = flight.time_s
    fall = np.where(t >= start_s, rate * (t - start_s), 0.0)
    return _changed(flight, pitot_airspeed=flight.signals["pitot_airspeed"] - fall)


def _first_airspeed_alarm(model, flight, after_s: float) -> float | None:
    found = [t for t, f in run_on_flight(model, flight)["findings"]
             if f.quantity == "airspeed" and t >= after_s]  # fmt: skip
    return min(found) - after_s if found else None


def test_a_reported_airspeed_falling_is_found_by_its_own_pressure_within_4_s(filtered):
    _, model, _ = filtered
    pressure_pair = replace(model, pairs=tuple(p for p in model.pairs
                                                if p.second == PITOT_PRESSURE))  # fmt: skip
    held_out = _filtered_autopilot(20)
    assert _first_airspeed_alarm(pressure_pair, held_out, 0.0) is None  # nominal: nothing
    delay = _first_airspeed_alarm(pressure_pair, _falling(held_out, 60.0), 60.0)
    assert delay is not None and delay < 4.0


def test_the_running_spread_does_not_widen_as_fast_as_a_slow_fall_departs(filtered, monkeypatch):
    """With the pair's threshold as far out as on ALFA's five pitot flights (857 on z**2, the
    baseline and spread following up to a quarter of it), a slow fall is found 2 s sooner with
    the clip than without: unclipped, the fall itself widens the running sigma that whitens it
    (here 4.4 s against 6.4 s)."""
    _, model, _ = filtered
    far = tuple(replace(p, threshold=857.0, quiet_limit=857.0 / 4) for p in model.pairs
                if p.second == PITOT_PRESSURE)  # fmt: skip
    pressure_pair = replace(model, pairs=far)
    falling = _falling(_filtered_autopilot(20), 60.0, rate=0.2)
    clipped = _first_airspeed_alarm(pressure_pair, falling, 60.0)
    monkeypatch.setattr(estimation, "VARIANCE_CLIP", math.inf)
    unclipped = _first_airspeed_alarm(pressure_pair, falling, 60.0)
    assert clipped is not None and clipped < 5.0
    assert unclipped is None or unclipped > clipped + 1.0
