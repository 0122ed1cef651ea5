"""The pitot slope study's arithmetic, and its finding on two shared ALFA flights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.evaluation.pitot_slope import flight_slopes, trailing_slopes
from tests.integration._replay_support import linked_flights, real_data_dir


def test_a_trailing_slope_is_the_line_fitted_over_the_window_before():
    t = np.arange(0.0, 10.0, 0.4)
    values = 3.0 - 1.0 * t + np.where(t >= 6.0, 2.0 * (t - 6.0), 0.0)  # -1, then +1 from 6 s
    slopes = trailing_slopes(t, values, 2.0)
    assert all(map(math.isnan, slopes[:3]))  # fewer than 4 samples in (t - 2, t]
    assert slopes[3] == pytest.approx(-1.0) and slopes[14] == pytest.approx(-1.0)
    assert slopes[-1] == pytest.approx(1.0)  # 2 s after 6 s the window is all on the rise


def test_a_flight_is_measured_at_its_fresh_pitot_samples_and_a_dead_pitot_is_left_out():
    dt = 0.1
    time_s = np.arange(0.0, 120.0, dt)
    pitot = np.repeat(20.0 + 0.5 * np.sin(np.arange(300) / 3.0), 4)  # a 2.5 Hz pitot
    triangle = np.full(time_s.size, 19.0)
    nominal = np.ones(time_s.size, dtype=bool)
    fresh = np.arange(time_s.size) % 4 == 0  # the grid's flags: a new sample every 0.4 s
    figures = flight_slopes("f.tlog", time_s, pitot, triangle, fresh, nominal, dt)
    assert figures.sample_s == pytest.approx(0.4)
    three = {s.window_s: s for s in figures.spreads}[3.0]
    assert three.fits == pytest.approx(300, abs=10)  # one fit per sample, not per grid step
    assert 0.2 < three.largest < 0.5 / 1.2  # under the sine's steepest, 0.42 m/s^2
    dead = np.zeros(time_s.size)
    assert flight_slopes("dead.tlog", time_s, dead, triangle, fresh, nominal, dt) is None


ALFA = real_data_dir() / "alfa"


@pytest.mark.skipif(not ALFA.is_dir(), reason=f"ALFA flights not in {ALFA}")
def test_on_alfa_nominal_flight_moves_the_pitot_off_the_triangle_as_fast_as_a_blocking_pitot(
    tmp_path,
):
    """docs/sensor-faults-on-real-flights.md, a pitot that falls slowly: within 3 s a pitot
    falling 1 m/s per second departs from the triangle no faster than nominal flight does."""
    from fdi_service.evaluation.pitot_slope import measure

    # the last one's pitot reads 0 the whole flight
    names = ("07-18-16-37-39_1_no_failure", "07-30-17-20-01_engine_failure_with_emr_traj",
             "09-11-14-16-55_no_failure")  # fmt: skip
    linked_flights(tmp_path, *(f"carbonZ_2018-{n}" for n in names))
    figures = measure(tmp_path, "carbonz", None)
    assert [f.log[8:27] for f in figures] == ["2018-07-18-16-37-39", "2018-07-30-17-20-01"]
    for f in figures:
        three = {s.window_s: s for s in f.spreads}[3.0]
        assert 0.3 < three.sd < 1.0 and three.largest > 1.0
        assert f.departure_sd > 0.5
