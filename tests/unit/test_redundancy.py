"""Redundant units tested against each other: fitted on synthetic nominal flights, then a fault
written into one unit is found, named by its unit and cleared when it goes; a unit that
vanishes is a dropout; units that disagree from the start are reported, not fitted away."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import norm

from fdi_service.estimation.redundancy import (
    SEA_LEVEL_PA,
    RedundancyDetector,
    RedundancyModel,
    sensor_name,
    threshold_for_rate,
)
from fdi_service.identification.airframe_file import load_redundancy, redundancy_table
from fdi_service.identification.command_path import FlightArrays
from fdi_service.identification.fit_report import _format_redundancy
from fdi_service.identification.redundancy import (
    _copies,
    candidates,
    fit_pair,
    fit_redundancy,
    run_on_flight,
)
from tests._shared import shared

DT = 0.1
STEPS = 1200  # 120 s


def _flight(
    seed: int,
    name: str = "",
    steps: int = STEPS,
    coupling: float = 0.0,
    roll_at: float = -1.0,
    roll: tuple[float, float] = (2.0, 0.6),
) -> FlightArrays:
    """A flight with two IMUs (same instants), an attitude at 2.5 Hz that is the body rates'
    own kinematics, a pitot at 2.5 Hz with its pressure at 10 Hz, GPS velocity and wind.
    ``coupling``: IMU 2's yaw rate also sees this part of the roll rate (its mounting);
    ``roll_at``: a roll of ``roll`` (rad/s, s; by default 2 rad/s for 0.6 s) begins then."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * DT
    p = 0.3 * np.sin(0.5 * t + seed) + 0.02 * rng.standard_normal(steps)
    p += roll[0] * ((t >= roll_at) & (t < roll_at + roll[1]))
    q = 0.1 * np.sin(0.3 * t) + 0.01 * rng.standard_normal(steps)
    r = 0.15 * np.cos(0.2 * t + seed) + 0.01 * rng.standard_normal(steps)
    roll, pitch, yaw = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    for k in range(1, steps):
        sr, cr, cp = math.sin(roll[k - 1]), math.cos(roll[k - 1]), math.cos(pitch[k - 1])
        tp = math.tan(pitch[k - 1])
        roll[k] = roll[k - 1] + DT * (p[k] + (q[k] * sr + r[k] * cr) * tp)
        pitch[k] = pitch[k - 1] + DT * (q[k] * cr - r[k] * sr)
        yaw[k] = yaw[k - 1] + DT * (q[k] * sr + r[k] * cr) / cp
    stamps = 1000.0 * t
    speed = 18.0 + 2.0 * np.sin(0.05 * t)
    heading = 0.1 * t
    noise = lambda s: s * rng.standard_normal(steps)  # noqa: E731
    altitude = 100.0 + 5.0 * np.sin(0.02 * t)
    signals = {
        **{f"imu1_{a}": v + noise(0.005) for a, v in zip("pqr", (p, q, r), strict=True)},
        **{f"imu2_{a}": v + 0.01 + noise(0.005) for a, v in zip("pqr", (p, q, r), strict=True)},
        "imu1_ms": stamps,
        "imu2_ms": stamps.copy(),
        "att_roll": roll,
        "att_pitch": pitch,
        "att_yaw": yaw,
        "pitot_airspeed": speed + noise(0.3),
        "pitot_diff_pa": 0.5 * 1.225 * (speed + noise(0.3)) ** 2,
        "baro_pa": SEA_LEVEL_PA * (1 - (altitude + noise(0.5)) / 44330.77) ** (1 / 0.190263),
        "gps_alt": altitude + 40.0 + noise(0.5),
        "gps_vn": speed * np.cos(heading) + noise(0.2),
        "gps_ve": speed * np.sin(heading) + noise(0.2),
        "gps_vd": noise(0.2),
        "wind_dir": np.zeros(steps),
        "wind_speed": np.zeros(steps),
        "wind_speed_z": np.zeros(steps),
    }
    signals["imu2_r"] = signals["imu2_r"] + coupling * p
    every = np.ones(steps, dtype=bool)
    slow = (np.arange(steps) % 4) == 0
    fresh = {n: every for n in signals}
    fresh |= {n: slow for n in ("att_roll", "att_pitch", "att_yaw", "pitot_airspeed")}
    return FlightArrays(name or f"synthetic-{seed}", t, signals, {}, fresh, every)


def untested_and_at_one(model: RedundancyModel) -> tuple[RedundancyModel, RedundancyModel]:
    """``model`` with every threshold and quiet limit infinite, and that with every window ratio
    1 too: the run of the second is what the fit derives the first's statistics from
    (_statistics_with_ratios)."""
    untested = replace(model, pairs=tuple(replace(p, threshold=math.inf, quiet_limit=math.inf)
                                          for p in model.pairs))  # fmt: skip
    at_one = replace(untested, pairs=tuple(replace(p, window_ratio=(1.0,) * len(p.windows))
                                           for p in untested.pairs))  # fmt: skip
    return untested, at_one


def _changed(flight: FlightArrays, **signals: np.ndarray) -> FlightArrays:
    return replace(flight, signals={**flight.signals, **signals})


def fit_on_twelve(tmp_path_factory) -> tuple:
    """(model, report) of the fit on flights 0 to 11, made once a run for the modules that
    start from it (this one and test_redundancy_drift: tests/_shared.py). 12 flights of 120 s:
    72 blocks of 20 s per pair, enough for the thresholds' extreme-value fit to estimate the
    tail's shape (with fewer it takes the heaviest allowed)."""

    def fit() -> tuple:
        return fit_redundancy([_flight(s) for s in range(12)], DT)

    return shared(tmp_path_factory, "redundancy-fit-on-12", fit)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    fitted, report = fit_on_twelve(tmp_path_factory)
    assert not report["disagreements"]
    return fitted


def _events(model, flight):
    return [(round(t, 1), f.kind, f.name) for t, f in run_on_flight(model, flight)["findings"]]


def test_fit_finds_each_pair_with_its_offset(model):
    labels = {p.label for p in model.pairs}
    assert {
        "gyro q: IMU 2 / IMU 1",
        "airspeed: pitot / triangle",
        "baro altitude: baro / GPS",
    } <= labels
    q = next(p for p in model.pairs if p.quantity == "gyro q")
    assert q.scale == pytest.approx(1.0, abs=0.02)
    assert q.offset == pytest.approx(0.01, abs=0.002)
    assert q.lag == 0
    assert any("third IMU" in m for m in model.missing)


def test_the_report_gives_each_pairs_tail_and_the_rate_it_expects(tmp_path_factory):
    fitted, report = fit_on_twelve(tmp_path_factory)
    rows = report["pairs"]
    assert [(r["quantity"], r["first"], r["second"], r["test"]) for r in rows] == [
        (p.quantity, p.first, p.second, p.test) for p in fitted.pairs
    ]
    share = fitted.rate_per_hour / len(fitted.pairs)
    for row, pair in zip(rows, fitted.pairs, strict=True):
        assert row["blocks"] >= 70  # 12 flights of 120 s in blocks of 20 s
        assert 0 <= row["positive_blocks"] <= row["blocks"]
        assert 0.0 <= row["nominal_peak"] < pair.threshold  # nominal flight under it
        if row["per_hour"] is None:  # no tail fitted: no rate claimed
            assert row["tail_shape"] is None
            continue
        # the threshold is the tail's quantile for the pair's share, or the floor over it
        assert row["per_hour"] == pytest.approx(share, rel=1e-3) or row["per_hour"] < share
        assert 0.0 <= row["tail_shape"] <= 0.5
    claimed = [r["per_hour"] for r in rows if r["per_hour"] is not None]
    assert report["expected_false_alarms_per_hour"] == pytest.approx(sum(claimed), abs=1e-5)
    assert report["expected_false_alarms_per_hour"] <= report["asked_per_hour"]
    assert report["tests_without_a_tail"] == len(rows) - len(claimed)


def test_the_held_out_approach_is_a_flights_peak_over_the_threshold_set_without_it(model):
    from fdi_service.identification.redundancy import _floor, _held_out_approaches, _tails

    rng = np.random.default_rng(3)
    statistics = [rng.exponential(1.0, (1200, len(model.pairs))) for _ in range(4)]
    statistics[2][100, 0] = 40.0  # one flight's nominal peak far over the others'
    flights = [_flight(s, steps=10) for s in range(4)]
    share, floor = model.rate_per_hour / len(model.pairs), 9.0
    approaches = _held_out_approaches(model, statistics, flights, share, floor)
    assert len(approaches) == len(model.pairs)
    ratio, flight = approaches[0]
    assert flight == flights[2].name
    (tail,) = _tails(
        replace(model, pairs=model.pairs[:1]),
        [s[:, :1] for i, s in enumerate(statistics) if i != 2],
    )
    assert ratio == pytest.approx(40.0 / tail.threshold(share, _floor(model.pairs[0], floor)),
                                  abs=1e-3)  # fmt: skip
    assert all(r is not None and r > 0 for r, _ in approaches)
    assert _held_out_approaches(model, statistics[:1], flights[:1], share, floor)[0] == (None, None)
    none = [s[:, :0] for s in statistics]  # a log with no redundancy
    assert _held_out_approaches(replace(model, pairs=()), none, flights, share, floor) == []
    row = {
        "quantity": "gyro q",
        "first": "IMU 2",
        "second": "IMU 1",
        "scale": 1.0,
        "offset": 0.0,
        "lag_steps": 0,
        "sigma": 0.005,
        "flights": 4,
        "test": "step",
        "threshold": 50.0,
        "nominal_peak": 20.0,
        "per_hour": 0.001,
        "tail_shape": 0.1,
    }
    report = {"pairs": [{**row, "heldout_peak_over_threshold": ratio}, row],
              "expected_false_alarms_per_hour": 0.001, "asked_per_hour": 0.01,
              "tests_without_a_tail": 0, "missing": [], "disagreements": [],
              "shape_margin": 1.0}  # fmt: skip
    lines = _format_redundancy(report)
    assert "held-out" in lines[1]
    assert lines[2].endswith(f"{ratio:8.3f}") and lines[3].endswith("       -")
    assert "its shape the fitted one plus 1 standard error;" in lines[4]  # the margin it used


def test_each_threshold_is_set_on_the_statistic_the_detector_computes_with_its_quiet_limit(
    tmp_path_factory,
):
    fitted, report = fit_on_twelve(tmp_path_factory)
    untested = replace(
        fitted, pairs=tuple(replace(p, threshold=math.inf) for p in fitted.pairs)
    )  # as online, the baseline held from the quiet limit on, but no alarm
    runs = [run_on_flight(untested, _flight(s))["statistics"] for s in range(12)]
    peaks = np.nanmax(np.vstack(runs), axis=0)
    assert peaks == pytest.approx([r["nominal_peak"] for r in report["pairs"]], abs=1e-3)
    held = [j for j, p in enumerate(fitted.pairs) if peaks[j] >= p.quiet_limit]
    assert held  # some pair's nominal statistic reached its limit: the second run counted
    assert all(0 < p.quiet_limit < p.threshold for p in fitted.pairs)
    # the statistics of a model with a finite quiet limit are not derived from another run's
    from fdi_service.identification.redundancy import _statistics_with_ratios

    _, at_one = untested_and_at_one(fitted)
    assert _statistics_with_ratios(untested, run_on_flight(at_one, _flight(3))) is None


def test_the_quantities_run_again_alone_give_the_statistics_of_the_whole_run(model):
    from fdi_service.identification.redundancy import _held_again

    held = replace(model, pairs=tuple(replace(p, threshold=math.inf) for p in model.pairs))
    free = replace(held, pairs=tuple(replace(p, quiet_limit=math.inf) for p in held.pairs))
    rerun = []
    for seed in (3, 7, 9):
        flight = _flight(seed)
        without = run_on_flight(free, flight)["statistics"]
        whole = run_on_flight(held, flight)["statistics"]
        again = _held_again(held, without, flight)
        np.testing.assert_allclose(again, whole, rtol=1e-12, atol=0)
        rerun.append(~np.all(again == without, axis=0))
    changed = np.any(rerun, axis=0)
    assert changed.any() and not changed.all()  # some quantities run again, others kept


def test_the_clearing_band_widens_by_the_held_relations_spread_at_this_samples_rates():
    from fdi_service.estimation.redundancy import _clear_spread, _PairState

    state = _PairState()
    state.var = 4.0
    assert _clear_spread(0.5, state, 1.0) == 0.5  # an uncoupled pair: the window mean's own
    state.regressors = (0.3, 0.0, -0.1)  # the reference unit's rates in a turn
    state.cov = [[0.04, 0, 0, 0], [0, 0.4, 0, 0], [0, 0, 0.4, 0], [0, 0, 0, 0.4]]
    held = 0.04 + 0.4 * (0.3**2 + 0.1**2)  # h' P h, h = (1, rates)
    assert _clear_spread(0.5, state, 1.0) == pytest.approx(math.sqrt(0.25 + held / 4.0))
    state.regressors = (0.0, 0.0, 0.0)  # straight flight: the baseline's spread alone
    assert _clear_spread(0.5, state, 1.0) == pytest.approx(math.sqrt(0.25 + 0.04 / 4.0))
    state.var = 0.5  # the running variance under its floor: the floor, as the departures
    assert _clear_spread(0.5, state, 1.0) == pytest.approx(math.sqrt(0.25 + 0.04))


def test_nominal_flight_raises_nothing(model):
    assert _events(model, _flight(7)) == []


def test_a_bias_on_one_gyro_is_named_that_unit_and_cleared_when_it_goes(model):
    flight = _flight(8)
    t = flight.time_s
    on = (t >= 60.0) & (t < 80.0)
    biased = _changed(flight, imu2_q=flight.signals["imu2_q"] + 0.05 * on)
    events = _events(model, biased)
    isolated = [e for e in events if e[1] == "isolated"]
    assert isolated and isolated[0][2] == "gyro q, IMU 2"
    detected = [e for e in events if e[1] == "detected"]
    assert 60.0 <= detected[0][0] <= 62.0
    cleared = [e for e in events if e[1] == "cleared"]
    assert cleared and cleared[0][2] == "gyro q, IMU 2" and 80.0 < cleared[0][0] <= 85.0


def _without_attitude(flight: FlightArrays) -> FlightArrays:
    """The flight with no attitude sample: the kinematics cannot name a gyro unit."""
    never = np.zeros(len(flight.time_s), dtype=bool)
    return replace(flight, fresh={**flight.fresh, "att_roll": never, "att_pitch": never,
                                  "att_yaw": never})  # fmt: skip


@pytest.mark.parametrize("kind", ["stuck", "zero", "noise"])
def test_a_gyro_stuck_at_zero_or_noisy_names_itself_without_the_attitude(model, kind):
    # IMU 1 is the pair's second unit: without the attitude the kinematics would name the
    # first, IMU 2 (their guess); the unit's own readings name IMU 1
    flight = _without_attitude(_flight(8))
    t, q = flight.time_s, flight.signals["imu1_q"]
    on = t >= 60.0
    faulty = {
        "stuck": np.where(on, q[np.searchsorted(t, 60.0)], q),
        "zero": np.where(on, 0.0, q),
        "noise": q + 0.05 * on * np.random.default_rng(3).standard_normal(len(t)),
    }[kind]
    findings = run_on_flight(model, _changed(flight, imu1_q=faulty))["findings"]
    isolated = [(t, f) for t, f in findings if f.kind == "isolated"]
    assert isolated and isolated[0][1].name == "gyro q, IMU 1"
    assert 60.0 <= isolated[0][0] <= 63.0
    assert isolated[0][1].named_by == {
        "stuck": "its readings: one value since the onset",
        "zero": "its readings: one value since the onset",
    }.get(kind, isolated[0][1].named_by)
    if kind == "noise":
        assert isolated[0][1].named_by.endswith("times rougher against IMU 2")


def test_a_gyro_bias_gives_no_unit_away_by_its_own_readings(model):
    # a bias changes neither unit's repeats nor roughness: the kinematics name it (above), and
    # without the attitude the pair's first unit is named, as before
    flight = _without_attitude(_flight(8))
    on = flight.time_s >= 60.0
    biased = _changed(flight, imu1_q=flight.signals["imu1_q"] + 0.05 * on)
    isolated = [f for _, f in run_on_flight(model, biased)["findings"] if f.kind == "isolated"]
    assert isolated and isolated[0].name == "gyro q, IMU 2"
    assert isolated[0].named_by == "a guess: no attitude to tell the units apart"


def test_a_quiet_spell_may_hold_one_sample_out_of_its_band_in_eight(model):
    from fdi_service.estimation.redundancy import _PairState

    detector = RedundancyDetector(model)
    assert model.clear_steps == 25

    def cleared_at(out: set[int], stuck: int = -1) -> int:
        """The first step the clearing would clear, fed a sample every step from step 0 (``out``:
        the steps whose clearing window is out of its band)."""
        state = _PairState()
        for step in range(80):
            detector._step = step
            if detector._quiet(state, step not in out, step == stuck):
                return step
        return -1

    assert cleared_at(set()) == 25
    assert cleared_at({10, 20}) == 25  # one in 11 samples, two in 21: kept
    assert cleared_at({25}) == 26  # not while this sample is out
    assert cleared_at({3}) == 29  # out within the first eight samples: from step 4 again
    assert cleared_at({10, 11}) == 37  # two in 12: from step 12 again
    assert cleared_at({10, 20, 21}) == 47  # three in 22: from step 22 again
    assert cleared_at(set(), stuck=15) == 41  # a frozen unit ends the spell


def test_a_bias_that_comes_and_goes_is_not_cleared_while_it_lasts(model):
    flight = _flight(8)
    t = flight.time_s
    steps = np.arange(len(t))
    on = (t >= 60.0) & ((t < 80.0) | ((t < 100.0) & (steps % 5 != 0)))  # off one step in five
    biased = _changed(flight, imu2_q=flight.signals["imu2_q"] + 0.05 * on)
    cleared = [e[0] for e in _events(model, biased) if e[1] == "cleared"]
    assert cleared and cleared[0] > 100.0


def test_a_bias_on_the_other_imu_names_it(model):
    flight = _flight(9)
    on = flight.time_s >= 60.0
    biased = _changed(flight, imu1_p=flight.signals["imu1_p"] - 0.05 * on)
    isolated = [e for e in _events(model, biased) if e[1] == "isolated"]
    assert isolated and isolated[0][2] == "gyro p, IMU 1"


def test_a_pitot_reading_zero_names_the_airspeed(model):
    flight = _flight(10)
    on = flight.time_s >= 60.0
    zero = _changed(
        flight,
        pitot_airspeed=np.where(on, 0.0, flight.signals["pitot_airspeed"]),
        pitot_diff_pa=np.where(on, 0.0, flight.signals["pitot_diff_pa"]),
    )
    events = _events(model, zero)
    assert "airspeed (pitot)" in {e[2] for e in events if e[1] == "isolated"}
    assert min(e[0] for e in events) <= 63.0


def test_a_baro_that_repeats_its_reading_is_stuck(model):
    """A baro whose driver froze sends one pressure again and again: its altitude is derived
    from that pressure, and the pair's stuck test counts the repeats of the derived value at
    the baro's fresh samples (8 of them: nominal flight repeats at most 3)."""
    flight = _flight(12)
    on = flight.time_s >= 60.0
    frozen = np.where(on, flight.signals["baro_pa"][600], flight.signals["baro_pa"])
    events = _events(model, _changed(flight, baro_pa=frozen))
    stuck = [e for e in events if e[1] == "isolated" and e[2] == "baro altitude"]
    assert stuck and 60.0 < stuck[0][0] <= 61.5, events
    assert not [e for e in events if e[0] < 60.0]
    # said in the stuck test's own figures: the repeats against the repeats it takes, not the
    # pair's step statistic against the step threshold
    (pair,) = [p for p in model.pairs if p.label == "baro altitude: baro / GPS" and not p.drift]
    findings = run_on_flight(model, _changed(flight, baro_pa=frozen))["findings"]
    named = next(f for _, f in findings if f.kind == "isolated")
    assert (named.test, named.statistic, named.threshold) == (
        "stuck",
        pair.frozen_samples,
        pair.frozen_samples,
    )


def test_a_pitot_pressure_that_repeats_itself_is_stuck(model):
    """The pitot's own pressure is derived into an airspeed too: frozen while the airspeed the
    autopilot reports goes on (a pressure sensor's bus), its 12 repeats name the pitot (the
    pressure is that pitot's) at 61.2 s; the step pairs alone took to 68.3 s."""
    flight = _flight(13)
    on = flight.time_s >= 60.0
    frozen = np.where(on, flight.signals["pitot_diff_pa"][600], flight.signals["pitot_diff_pa"])
    events = _events(model, _changed(flight, pitot_diff_pa=frozen))
    named = [e for e in events if e[1] == "isolated"]
    assert named and named[0][2] == "airspeed (pitot)" and 60.0 < named[0][0] <= 62.0
    assert not [e for e in events if e[0] < 60.0]


def test_a_unit_that_vanishes_is_a_dropout_not_a_fault(model):
    flight = _flight(11)
    gone = (flight.time_s >= 50.0) & (flight.time_s < 70.0)
    vanished = {f"imu2_{a}": np.where(gone, math.nan, flight.signals[f"imu2_{a}"]) for a in "pqr"}
    assert _events(model, _changed(flight, **vanished)) == []


def test_a_pitot_at_zero_from_the_start_is_reported_with_its_size():
    dead = _flight(4, "dead-pitot")
    dead = _changed(dead, pitot_airspeed=np.zeros(STEPS), pitot_diff_pa=np.zeros(STEPS))
    _, report = fit_redundancy([_flight(s) for s in range(3)] + [dead], DT)
    text = " ".join(report["disagreements"])
    assert "dead-pitot: airspeed (pitot) does not move (reads 0 m/s" in text
    assert "triangle reads 18" in text


def test_a_pitot_dead_in_every_flight_leaves_the_airspeed_untested_and_the_rest_fitted():
    """Identified on flights whose pitot all read 0 (ALFA's September flights): no airspeed
    pair is tested, each flight is reported, and the gyros are still fitted."""
    dead = [
        _changed(_flight(s, f"dead-{s}"), pitot_airspeed=np.zeros(STEPS),
                 pitot_diff_pa=np.zeros(STEPS))
        for s in range(3)
    ]  # fmt: skip
    fitted, report = fit_redundancy(dead, DT)
    quantities = {p.quantity for p in fitted.pairs}
    assert "airspeed" not in quantities
    assert {"gyro p", "gyro q", "gyro r"} <= quantities
    assert sum("does not move" in d for d in report["disagreements"]) >= 2


def test_a_pitot_dead_after_take_off_in_most_flights_is_not_taken_for_the_norm():
    """Three flights with a working pitot and four whose pitot reads 18 m/s for 10 s and then 0
    (it moves, so it is not "does not move"; ALFA's 09-11-15-05 and 10-05-14-37 read so): the
    scale of most flights is then a dead unit's, which the median took for the norm, fitting
    the pair at scale 0 and sigma 0 (the detector then divided by zero)."""
    late = np.arange(STEPS) * DT >= 10.0
    dead = [
        _changed(f, pitot_airspeed=np.where(late, 0.0, f.signals["pitot_airspeed"]),
                 pitot_diff_pa=np.where(late, 0.0, f.signals["pitot_diff_pa"]))
        for f in (_flight(s, f"dead-{s}") for s in range(3, 7))
    ]  # fmt: skip
    fitted, report = fit_redundancy([*(_flight(s) for s in range(3)), *dead], DT)
    pitot = next(p for p in fitted.pairs if p.label == "airspeed: pitot / triangle")
    assert pitot.scale == pytest.approx(1.0, abs=0.05)
    assert pitot.sigma > 0
    text = " ".join(report["disagreements"])
    for s in range(3, 7):
        assert f"dead-{s}: airspeed (pitot) reads 0 x triangle: it does not follow it" in text


def test_two_units_that_read_alike_to_the_bit_are_not_a_pair():
    """A unit that copies its partner has no spread to test against (the detector divides by
    it): the pair is left untested, with the reason."""
    gyro = next(c for c in candidates() if c.quantity == "gyro p")
    copy = replace(gyro, first_signal=gyro.second_signal, cross_signals=())
    fitted, _ = fit_pair(copy, [_flight(s) for s in range(3)], DT)
    assert fitted["flights"] == []
    assert fitted["untested"] == "the two read alike to the bit: a copy, not a second unit"


def test_a_pair_fitted_on_fewer_flights_than_asked_is_not_tested():
    """A pitot working in two flights of five: its spread does not carry to the next flight
    (ALFA: 7-9 thresholds out), so the pitot pairs are untested, with the reason; asked for
    two flights (the simulator's configuration asks for one), they are tested."""
    dead = [
        _changed(_flight(s, f"dead-{s}"), pitot_airspeed=np.zeros(STEPS),
                 pitot_diff_pa=np.zeros(STEPS))
        for s in range(2, 5)
    ]  # fmt: skip
    flights = [_flight(0), _flight(1), *dead]
    fitted, report = fit_redundancy(flights, DT)
    assert not [p for p in fitted.pairs if p.first == "pitot"]
    assert {"gyro p", "gyro q", "gyro r"} <= {p.quantity for p in fitted.pairs}
    assert (
        "airspeed: pitot / triangle: fitted on 2 flight(s) where both read alike, 3 wanted: a "
        "spread from fewer does not carry to the next flight; not tested"
    ) in report["disagreements"]
    printed = _format_redundancy(report)  # the fit report says it among what it left out
    assert any(
        line.startswith("  left out: airspeed: pitot / triangle: fitted on 2") for line in printed
    )
    asked, _ = fit_redundancy(flights, DT, min_flights=2)
    assert "airspeed: pitot / triangle" in {p.label for p in asked.pairs}


def test_a_miscalibrated_imu_is_reported_not_fitted_away():
    bad = _flight(5, "bad-imu")
    bad = _changed(bad, imu2_r=1.3 * bad.signals["imu2_r"])
    fitted, report = fit_redundancy([_flight(s) for s in range(3)] + [bad], DT)
    assert any("bad-imu: gyro r, IMU 2 reads 1.3" in d for d in report["disagreements"])
    r = next(p for p in fitted.pairs if p.quantity == "gyro r")
    assert r.scale == pytest.approx(1.0, abs=0.02)


def test_a_pair_whose_scale_strays_in_many_flights_is_not_tested():
    # one flight in four miscalibrated is that flight's problem (above); two in four is no
    # fixed relation between the units, which a threshold fitted on the others would not hold
    flights = [_flight(s, f"flight-{s}") for s in range(4)]
    for i, factor in ((1, 1.3), (3, 0.6)):
        flights[i] = _changed(flights[i], imu2_r=factor * flights[i].signals["imu2_r"])
    fitted, report = fit_redundancy(flights, DT)
    assert "gyro r" not in {p.quantity for p in fitted.pairs}
    assert {"gyro p", "gyro q"} <= {p.quantity for p in fitted.pairs}
    assert any(
        d.startswith("gyro r: IMU 2 / IMU 1: the scale strays by more than 10% in 2 of 4")
        and d.endswith("no fixed relation; not tested")
        for d in report["disagreements"]
    ), report["disagreements"]


def _with_ahrs3(flight: FlightArrays, spread: float, seed: int) -> FlightArrays:
    """``flight`` with an AHRS3 that reads its attitude plus noise of ``spread`` rad."""
    rng = np.random.default_rng(seed)
    extra = {f"ahrs3_{a}": flight.signals[f"att_{a}"] + spread * rng.standard_normal(STEPS)
             for a in ("roll", "pitch")}  # fmt: skip
    fresh = {name: flight.fresh["att_roll"] for name in extra}
    return replace(flight, signals={**flight.signals, **extra}, fresh={**flight.fresh, **fresh})


def test_an_estimate_that_repeats_another_is_named_a_copy_and_a_third_one_is_not():
    flights = [_flight(s) for s in range(3)]
    assert _copies(flights) == []  # no AHRS3: nothing to say
    copies = _copies([_with_ahrs3(f, 1e-4, s) for s, f in enumerate(flights)])
    assert [c.split(" (")[0] for c in copies] == ["AHRS3 repeats ATTITUDE"] * 2
    assert "roll differs by" in copies[0] and "median of 3 flights" in copies[0]
    third = _copies([_with_ahrs3(f, 0.05, s) for s, f in enumerate(flights)])
    assert [c.split(" (")[0] for c in third] == ["AHRS3 is a third attitude estimate"] * 2


def test_units_that_disagree_at_the_start_of_a_flight_are_not_tested(model):
    flight = _flight(12)
    shifted = _changed(flight, imu2_q=flight.signals["imu2_q"] + 0.5)
    detector = RedundancyDetector(model)
    run = run_on_flight(model, shifted)
    assert [f for _, f in run["findings"] if f.quantity == "gyro q"] == []
    assert any("gyro q: IMU 2 against IMU 1: the units disagree from the start by +0.5" in p
               for p in run["problems"])  # fmt: skip
    assert detector.problems == []


def test_the_table_round_trips(model):
    back = load_redundancy(redundancy_table(model))
    assert back.pairs == model.pairs
    assert back.missing == model.missing


def test_a_table_without_quiet_limits_holds_the_baseline_from_a_quarter_of_the_threshold(model):
    table = redundancy_table(model)
    for row in table["pair"]:
        del row["quiet_limit"]  # a file written before the limit was calibrated
    back = load_redundancy(table)
    assert [p.quiet_limit for p in back.pairs] == [0.25 * p.threshold for p in model.pairs]
    table["pair"][0]["quiet_limit"] = -1.0
    with pytest.raises(ValueError, match="quiet_limit"):
        load_redundancy(table)


def test_threshold_for_a_rate_and_back():
    h = threshold_for_rate(0.01, DT, 7, 4)  # each step's chance over 7 pairs of 4 windows
    assert 2.0 * norm.sf(math.sqrt(h)) == pytest.approx(0.01 * DT / (3600.0 * 7 * 4), rel=1e-6)
    assert threshold_for_rate(0.001, DT, 7, 4) > h
    with pytest.raises(ValueError, match="positive rate"):
        threshold_for_rate(0.0, DT, 7, 4)


def test_owner_names():
    assert sensor_name("gyro q", "IMU 2") == "gyro q, IMU 2"
    assert sensor_name("airspeed", "pitot pressure") == "airspeed (pitot)"
    assert sensor_name("baro altitude", "baro") == "baro altitude"


def _scaled_imu2():
    """A SCALED_IMU2 frame from the autopilot (system 1, component 1), packed and decoded."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    link = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = link.scaled_imu2_encode(1000, 0, 0, -1000, 1, 20, -3, 0, 0, 0).pack(link)
    return mavlink.MAVLink(None).decode(bytearray(frame))


def test_after_a_unit_is_named_the_command_path_reads_the_healthy_one(model):
    from fdi_service.airframes import load_airframe
    from fdi_service.command_monitor import CommandMonitor

    monitor = CommandMonitor(replace(load_airframe("carbonz"), redundancy=model))
    flight = _flight(13)
    on = flight.time_s >= 60.0
    biased = _changed(flight, imu2_q=flight.signals["imu2_q"] + 0.05 * on)
    names = list(biased.signals)
    for k in range(int(np.searchsorted(flight.time_s, 64.0))):
        values = {n: float(biased.signals[n][k]) for n in names}
        fresh = {n: bool(biased.fresh[n][k]) for n in names}
        monitor.redundancy.step(values, fresh)
    assert monitor.redundancy.faulty == {"gyro q": "IMU 2"}
    for time_s in (0.0, 1.0):  # the command path's q comes from SCALED_IMU2 (after the first
        monitor.grid.feed(_scaled_imu2(), time_s)  # second, held while its pace is measured)
    assert monitor.grid.source_read("q") == "SCALED_IMU2.ygyro*0.001"
    signals, fresh_now, added = monitor._healthy_units({"q": values["imu2_q"]}, {}, values, fresh)
    assert fresh_now["q"] == fresh["imu1_q"]
    healthy = values["imu1_q"] + 0.01  # IMU 1 carried into IMU 2's frame
    assert signals["q"] == pytest.approx(healthy, abs=0.005)
    assert abs(values["imu2_q"] - healthy) > 0.04
    # the filter is told the substitute's own spread: the pair's about its baseline
    pair = next(p for p in model.pairs if p.quantity == "gyro q" and not p.drift)
    assert list(added) == ["q"]
    assert 0.0 < added["q"] < 4.0 * pair.sigma**2


def test_after_an_actuator_failure_only_a_gyro_pair_names_a_sensor(model):
    """An engine-out glide leaves the pitot's and the baro's fitted relations; two IMUs measure
    the same body rates whatever the aircraft does: once a part has failed, only a gyro pair
    names a sensor (command_monitor.REDUNDANT_AFTER_A_FAILURE)."""
    from fdi_service.airframes import load_airframe
    from fdi_service.command_monitor import CommandMonitor
    from fdi_service.estimation.redundancy import RedundancyFinding
    from fdi_service.estimation.types import FaultClass

    monitor = CommandMonitor(replace(load_airframe("carbonz"), redundancy=model))

    def finding(quantity: str, unit: str) -> RedundancyFinding:
        return RedundancyFinding("isolated", quantity, unit, 50.0, 30.0, "step", "pair")

    pitot, gyro = finding("airspeed", "pitot"), finding("gyro q", "IMU 2")
    assert len(monitor._redundancy_events([pitot])) == 1  # nominal: the pitot is named
    monitor._latch.parts[:], monitor._latch.classes[:] = ["throttle"], [FaultClass.ACTUATOR]
    assert monitor._redundancy_events([finding("baro altitude", "baro")]) == ()
    assert monitor._redundancy_events([finding("airspeed", "pitot pressure")]) == ()
    (event,) = monitor._redundancy_events([gyro])
    assert (event.type, event.channel) == ("isolated", "gyro q, IMU 2")
    assert monitor._latch.parts == ["throttle", "gyro q, IMU 2"]


@pytest.fixture(scope="module")
def two_mountings():
    """Six flights with IMU 2 mounted as IMU 1 and six with its yaw rate seeing 3 % of the
    roll rate (ALFA's Carbon Z between July and September): the pooled fit sits between."""
    flights = [_flight(s, coupling=0.03 * (s % 2)) for s in range(12)]
    fitted, _ = fit_redundancy(flights, DT)
    return fitted


def test_the_fit_finds_the_cross_axis_coupling():
    fitted, report = fit_redundancy([_flight(s, coupling=0.03) for s in range(4)], DT)
    r = next(p for p in fitted.pairs if p.quantity == "gyro r")
    assert r.cross_signals == ("imu1_p", "imu1_q")
    assert r.cross[0] == pytest.approx(0.03, abs=0.003)
    assert r.cross[1] == pytest.approx(0.0, abs=0.005)
    listed = next(p for p in report["pairs"] if p["quantity"] == "gyro r")
    assert listed["cross"]["imu1_p"] == pytest.approx(0.03, abs=0.003)


FAST_ROLL = (2.5, 0.6)  # rad/s for s: a roll far faster than the flights' own rates


def test_a_fast_roll_on_either_mounting_is_no_disagreement(two_mountings):
    r = next(p for p in two_mountings.pairs if p.quantity == "gyro r")
    assert 0.005 < r.cross[0] < 0.025 and r.coupling_sd > 0.01
    for coupling in (0.0, 0.03):
        flight = _flight(20, coupling=coupling, roll_at=70.0, roll=FAST_ROLL)
        assert _events(two_mountings, flight) == []


def test_with_the_coupling_held_at_the_pooled_fit_the_same_roll_is_a_disagreement(two_mountings):
    """What the flight's own estimate of the coupling prevents (so the test above can fail)."""
    held = [replace(p, coupling_sd=0.0) for p in two_mountings.pairs]
    fixed = replace(two_mountings, pairs=tuple(held))
    events = _events(fixed, _flight(20, coupling=0.03, roll_at=70.0, roll=FAST_ROLL))
    assert any(e[1] == "detected" and e[2].startswith("gyro r") for e in events), events


def test_a_bias_is_found_on_the_second_mounting(two_mountings):
    flight = _flight(21, coupling=0.03, roll_at=40.0)
    on = flight.time_s >= 60.0
    biased = _changed(flight, imu2_r=flight.signals["imu2_r"] + 0.05 * on)
    events = _events(two_mountings, biased)
    detected = [e for e in events if e[1] == "detected"]
    assert detected and 60.0 <= detected[0][0] <= 62.0, events
    isolated = [e for e in events if e[1] == "isolated"]
    assert isolated[0][2] == "gyro r, IMU 2"


SUSTAINED = (0.8, 3.0)  # rad/s for s: a roll rate held through a 30-sample window


def test_a_coupled_pairs_departures_are_weighed_with_its_couplings_spread_at_the_rates(
    two_mountings,
):
    """z**2 / (r**2 + c' P c / var) with c the sample's rates and P the coupling's block of the
    pair's covariance (not the baseline's): the plain (z / r)**2 without a coupling."""
    from fdi_service.estimation.redundancy import _coupling_spread, _largest_z2, _PairState

    state = _PairState(var=4e-5, regressors=(-0.3, 0.1, 0.35))
    state.cov = [[9e-6, 1e-6, 0.0, 0.0], [1e-6, 1.6e-5, 0.0, 2e-6],
                 [0.0, 0.0, 1e-5, 0.0], [0.0, 2e-6, 0.0, 1.8e-5]]  # fmt: skip
    rates = np.array(state.regressors)
    block = np.array(state.cov)[1:, 1:]
    held = _coupling_spread(state, floor=1e-6)
    assert held == pytest.approx(rates @ block @ rates / 4e-5, rel=1e-12)
    pair = next(p for p in two_mountings.pairs if p.quantity == "gyro r")
    departures = (0.5, 0.6, 0.7, 0.84)
    ratios = pair.window_ratio
    expected = max(z * z / (r * r + held) for z, r in zip(departures, ratios, strict=True))
    assert _largest_z2(pair, departures, held) == pytest.approx(expected, rel=1e-12)
    plain = max((z / r) ** 2 for z, r in zip(departures, ratios, strict=True))
    assert _largest_z2(pair, departures, 0.0) == plain
    assert expected < plain
    assert _coupling_spread(_PairState(var=4e-5), floor=1e-6) == 0.0  # no coupling estimated


def test_a_bias_during_a_sustained_roll_is_found_and_named(two_mountings):
    flight = _flight(22, coupling=0.03, roll_at=70.0, roll=SUSTAINED)
    on = flight.time_s >= 71.0
    biased = _changed(flight, imu2_r=flight.signals["imu2_r"] + 0.05 * on)
    events = _events(two_mountings, biased)
    detected = [e for e in events if e[1] == "detected"]
    assert detected and 71.0 <= detected[0][0] <= 73.0, events
    assert [e[2] for e in events if e[1] == "isolated"][:1] == ["gyro r, IMU 2"]


def test_a_disagreement_that_passes_before_the_unit_is_named_is_withdrawn(model):
    """Half a second of disagreement (a manoeuvre beyond the nominal flights') is detected but
    names no unit: by the end of the isolation window it no longer stands."""
    flight = _flight(13)
    on = (flight.time_s >= 60.0) & (flight.time_s < 60.5)
    brief = _changed(flight, imu2_r=flight.signals["imu2_r"] + 0.08 * on)
    events = _events(model, brief)
    assert [e[1] for e in events] == ["detected", "withdrawn"], events
    assert 60.0 <= events[0][0] <= 60.6 and events[1][0] - events[0][0] == pytest.approx(1.5)
