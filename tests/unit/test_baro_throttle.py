"""The baro / throttle study's arithmetic, and its finding on three shared ALFA flights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.evaluation.baro_throttle import departures, pooled_slope, throttle_slope
from tests.integration._replay_support import linked_flights, real_data_dir


def test_the_slopes_come_back_from_a_difference_made_of_them():
    rng = np.random.default_rng(0)
    throttle = rng.uniform(1200.0, 1700.0, 500)
    difference = 4.0 - 0.5 * throttle / 100.0 + rng.normal(0.0, 0.05, 500)
    difference[::50] = math.nan  # a missing sample is left out
    slope, r = throttle_slope(difference, throttle)
    assert slope == pytest.approx(-0.5, abs=0.01) and r < -0.99
    other = 9.0 - 0.5 * throttle / 100.0  # another flight, its own offset
    assert pooled_slope([(difference, throttle), (other, throttle)]) == pytest.approx(-0.5, 0.02)
    assert all(map(math.isnan, throttle_slope(np.ones(5), np.ones(5))))


def test_a_departure_is_from_the_mean_of_the_steps_before():
    values = np.array([1.0, 1.0, 1.0, 1.0, 5.0, math.nan, 1.0])
    out = departures(values, 4)
    assert all(map(math.isnan, out[:3]))  # no more than half the window before
    assert out[3] == 0.0 and out[4] == pytest.approx(4.0)
    assert math.isnan(out[5])
    assert out[6] == pytest.approx(1.0 - 7.0 / 3.0)  # 1, 1, 5 before it: the NaN not counted


ALFA = real_data_dir() / "alfa"


@pytest.mark.skipif(not ALFA.is_dir(), reason=f"ALFA flights not in {ALFA}")
def test_on_alfa_the_baro_reads_the_throttle_and_taking_it_out_narrows_the_pair(tmp_path):
    """Three flights (docs/sensor-faults-on-real-flights.md, the baro reads the throttle): the
    slope is negative in each, and the engine failure's step is the sign the slope gives."""
    from fdi_service.evaluation.baro_throttle import measure

    names = ("07-18-16-37-39_1_no_failure", "10-05-15-52-12_1_no_failure",
             "10-05-15-55-10_engine_failure_with_emr_traj")  # fmt: skip
    linked_flights(tmp_path, *(f"carbonZ_2018-{n}" for n in names))
    result = measure(tmp_path, "carbonz", None)
    assert all(f.slope < -0.3 and f.correlation < -0.4 for f in result["flights"])
    assert -1.3 < result["pooled_slope"] < -0.4
    assert -1.3 < result["airframe_term"] < -0.4  # carbonz.toml's own, fitted on all 17
    engine = result["flights"][2]
    assert engine.throttle_step_us < -300 and engine.onset_step_m > 1.0
    # the airframe's term reads the throttle above its floor (a knee over idle): it gives the
    # engine cut's step within 0.5 m, where the pooled slope through idle gives 1.2 m more
    assert 1200.0 < result["airframe_floor_us"] < 1500.0
    assert abs(engine.term_step_m - engine.onset_step_m) < 0.5
    pooled_step = result["pooled_slope"] * engine.throttle_step_us / 100.0
    assert pooled_step - engine.onset_step_m > 1.0
    spread = result["departures"]
    plain = spread["without a throttle term"]["median_sd_m"]
    assert spread["the pooled slope taken out"]["median_sd_m"] < plain
    assert spread["the airframe's term taken out"]["median_sd_m"] < plain


def test_no_flight_to_fit_on_is_said():
    empty = np.full(20, math.nan)
    with pytest.raises(ValueError, match="no flight holds both the baro / GPS difference"):
        pooled_slope([(empty, empty)])
