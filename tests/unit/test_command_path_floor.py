"""An output at its floor (the throttle at idle): the frozen test holds it from its first sample
there; identify finds the floor where the nominal data sits at it, and fits the throttle on the
loop's demands alone."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.estimation.command_path import (
    REGRESSORS,
    ChannelModel,
    CommandPathDetector,
    CommandPathModel,
    needed_signals,
)
from fdi_service.identification.airframe_file import airframe_document, load_identified, to_toml
from fdi_service.identification.command_path import (
    CHANNEL_REGRESSORS,
    FLOOR_MIN_SAMPLES,
    FlightArrays,
    fit_channel,
)
from fdi_service.identification.servo_map import parse_servo_map
from fdi_service.identification.signals import DEFAULT_SIGNALS
from tests.unit._command_path_support import smooth_signals

DT = 0.1
SIGMA, DRIFT = 4.0, 0.5  # us, us/sqrt(s)


def _spread(k: int, drift: float = DRIFT) -> float:
    """The frozen gap's variance at the k-th sample of a run: the delayed innovation's (delay
    1 s), widened by b's random walk since the run began."""
    return 2.0 * SIGMA**2 + drift**2 * (1.0 + k * DT)


# cruise, one sample on the way down, then idle: an engine failure as SERVO_OUTPUT_RAW shows it
ENGINE_OUT = [1500, 1504, 1496, 1500, 1300, 1100, 1100, 1100, 1100]


def _frozen(floor: float, drift: float = DRIFT) -> list[float]:
    """The frozen statistic at each sample of ENGINE_OUT against a loop that asks for 1500 us
    throughout (one fresh sample a step); ``drift``: b's random walk, us/sqrt(s)."""
    channel = ChannelModel("throttle", np.array([1500.0]), SIGMA, drift, "low", math.inf, 1e9,
                           floor=floor)  # fmt: skip
    model = CommandPathModel(DT, ("bias",), (channel,), frozen_samples=3, startup_s=0.0)
    detector = CommandPathDetector(model)
    steps = [detector.step({}, {"throttle": float(pwm)}, {"throttle": True}) for pwm in ENGINE_OUT]
    return [float(step.frozen_stat[0]) for step in steps]


def _first_frozen(floor: float) -> tuple[int, float]:
    """(the sample the frozen statistic is first positive at, its value there)."""
    statistic = _frozen(floor)
    at = next((k for k, value in enumerate(statistic) if value > 0.0), -1)
    return at, statistic[at] if at >= 0 else 0.0


def test_an_output_at_its_floor_counts_from_its_first_sample_there():
    at, statistic = _first_frozen(1100.0)
    assert at == ENGINE_OUT.index(1100)
    # the gap of that one sample to the loop's 1500 us, in the delayed innovation's sigma
    sd = math.sqrt(_spread(0))
    assert math.isclose(statistic, (400.0 / sd) ** 2, rel_tol=0.02)


def test_each_idle_sample_weighs_by_the_predictions_spread_since_the_run_began():
    """b is held from before the run while the loop's integrators go on, so the k-th sample of
    the run is compared in sqrt(2 sigma^2 + q^2 (delay + k dt)), not in the first one's."""
    drift = 20.0  # us/sqrt(s): the spread grows by a tenth each step of the run
    statistic = _frozen(1100.0, drift)
    first = ENGINE_OUT.index(1100)
    expected = np.cumsum([400.0**2 / _spread(k, drift) for k in range(4)])
    assert np.allclose(statistic[first:], expected, rtol=0.01)


def test_a_cut_just_after_the_loop_asked_for_more_is_judged_from_b_at_the_cut():
    """b follows the throttle up while the loop asks for more than the model predicts; an
    engine cut then is compared with that b, not with b as it was ``delay_s`` before (the
    reference that keeps a slew down out of it: a slew takes b down, never up)."""
    drift = 20.0
    channel = ChannelModel("throttle", np.array([1500.0]), SIGMA, drift, "low", math.inf, 1e9,
                           floor=1100.0)  # fmt: skip
    model = CommandPathModel(DT, ("bias",), (channel,), frozen_samples=3, startup_s=0.0)
    detector = CommandPathDetector(model)
    rising = [1500] * 12 + [1520, 1540, 1560, 1580, 1600]
    for pwm in rising:
        detector.step({}, {"throttle": float(pwm)}, {"throttle": True})
    b_at_cut = detector._states[0].bias
    assert b_at_cut > 40.0  # b followed the loop up
    cut = detector.step({}, {"throttle": 1100.0}, {"throttle": True})
    sd = math.sqrt(_spread(0, drift))
    gap = 1100.0 - 1500.0 - b_at_cut
    assert math.isclose(float(cut.frozen_stat[0]), (gap / sd) ** 2, rel_tol=0.02)


def test_without_a_floor_the_idle_output_must_repeat_frozen_samples_times():
    at, _ = _first_frozen(math.nan)
    assert at == ENGINE_OUT.index(1100) + 2  # 1100 three times


def test_above_its_floor_a_repeat_counts_only_after_frozen_samples():
    # a floor that the outputs never reach changes nothing
    assert _first_frozen(1000.0)[0] == _first_frozen(math.nan)[0]


def _throttle_flight(seed: int, idle_samples: int, steps: int = 3000) -> FlightArrays:
    """Smooth random demands and states; the throttle follows the demands, and sits at
    1100 us in ``idle_samples`` fresh samples (where the loop asks for less)."""
    rng = np.random.default_rng(seed)
    signals = smooth_signals(rng, steps)
    y = 1400.0 + 30.0 * signals["aspd_error"] + 20.0 * signals["alt_error"]
    y = y + rng.normal(0.0, SIGMA, steps)
    fresh = np.zeros(steps, dtype=bool)
    fresh[::3] = True
    idle = np.flatnonzero(fresh)[100 : 100 + idle_samples]
    y[idle] = 1100.0
    y = np.maximum(np.round(y), 1101.0 if idle_samples == 0 else 1100.0)
    return FlightArrays(
        name=f"throttle-{seed}",
        time_s=np.arange(steps) * DT,
        signals=signals,
        outputs={"throttle": y},
        fresh={"throttle": fresh},
        use=np.ones(steps, dtype=bool),
    )


def test_identify_takes_the_floor_where_the_nominal_throttle_sits_at_it():
    channel, _ = fit_channel([_throttle_flight(1, FLOOR_MIN_SAMPLES)], "throttle", REGRESSORS, DT)
    assert channel.floor == 1100.0
    assert channel.direction == "low"


def test_an_output_that_only_passes_its_lowest_value_has_no_floor():
    flight = _throttle_flight(2, FLOOR_MIN_SAMPLES - 1)
    assert math.isnan(fit_channel([flight], "throttle", REGRESSORS, DT)[0].floor)
    surface = FlightArrays(  # a two-sided output gets no floor, wherever it sits
        flight.name, flight.time_s, flight.signals, {"elevator": flight.outputs["throttle"]},
        {"elevator": flight.fresh["throttle"]}, flight.use,
    )  # fmt: skip
    assert math.isnan(fit_channel([surface], "elevator", REGRESSORS, DT)[0].floor)


def test_the_throttle_is_fitted_on_the_loops_demands_alone():
    channel, _ = fit_channel([_throttle_flight(3, 10)], "throttle", REGRESSORS, DT)
    demands = np.array([name in CHANNEL_REGRESSORS["throttle"] for name in REGRESSORS])
    assert np.all(channel.theta[~demands] == 0.0)  # no aircraft state in its prediction
    aspd = REGRESSORS.index("aspd_error")
    assert abs(channel.theta[aspd] - 30.0) < 3.0  # the demand it follows, recovered


SIGNALS = {name: DEFAULT_SIGNALS[name] for name in needed_signals(REGRESSORS)}  # read by the file


def _document(channel: ChannelModel, servos: str = "3:throttle") -> dict:
    """The airframe document of a command path of ``channel`` alone (in mode 10)."""
    return airframe_document(
        name="t",
        description="test",
        servo_map=parse_servo_map(servos),
        signals=SIGNALS,
        model=CommandPathModel(DT, REGRESSORS, (channel,), modes=(10,)),
        provenance={},
        fit={},
    )


def test_the_floor_round_trips_through_the_airframe_file():
    flight = _throttle_flight(4, 10)
    channel, _ = fit_channel([flight], "throttle", REGRESSORS, DT)
    loaded = load_identified(tomllib.loads(to_toml(_document(channel))), "test").command_path
    assert loaded.channels[0].floor == 1100.0
    doc = _document(replace(channel, floor=math.nan))
    assert "floor_us" not in to_toml(doc)
    loaded = load_identified(tomllib.loads(to_toml(doc)), "test").command_path
    assert math.isnan(loaded.channels[0].floor)


def test_a_run_at_idle_under_way_when_the_tests_start_brings_nothing_it_summed_before():
    """A log that begins in an idle descent: the throttle sits at its floor through the whole
    start-up while the loop asks for about 4 sigma more. What the frozen sum would have
    gathered meanwhile is not carried into the first judged step: the sum starts there, and
    the gap must add up to the threshold again after it."""
    threshold, allowance = 27.6, 9.0
    channel = ChannelModel("throttle", np.array([1123.0]), SIGMA, DRIFT, "low", math.inf,
                           threshold, floor=1100.0, frozen_allowance=allowance)  # fmt: skip
    model = CommandPathModel(DT, ("bias",), (channel,), frozen_samples=3, startup_s=2.0)
    detector = CommandPathDetector(model)
    outputs = [1123.0] + [1100.0] * 40  # b starts where the loop is, then idle from step 1
    steps = [detector.step({}, {"throttle": y}, {"throttle": True}) for y in outputs]
    first = next(k for k, step in enumerate(steps) if step.started)
    assert first >= 19  # 2 s of start-up at 0.1 s, the run at idle all through it
    assert all(step.frozen_stat[0] == 0.0 for step in steps[1:first])
    # the first judged sample adds its own gap over the allowance, in the spread the
    # prediction has by then (b held since the run began at step 1)
    assert steps[first].frozen_stat[0] == pytest.approx(
        23.0**2 / _spread(first - 1) - allowance, rel=1e-6
    )
    alarms = [k for k, step in enumerate(steps) if any(f.test == "frozen" for f in step.findings)]
    gains = [23.0**2 / _spread(k - 1) - allowance for k in range(first, len(steps))]
    crossing = first + next(i for i, total in enumerate(np.cumsum(gains)) if total > threshold)
    assert alarms and alarms[0] == crossing > first  # found again, not at the first judged step


def test_a_run_at_idle_begun_after_b_followed_the_loop_is_summed_from_its_first_sample():
    """An engine cut in the stream's first start-up, b having followed the loop for longer than
    delay_s before it: its run at idle is summed from its first sample there, as anywhere later
    in a flight, and found at the first judged step (judged from the arming only, its gap would
    stand in the spread b's random walk has reached by then). After a change of mode the loop
    settles anew, and the same run gathers nothing until the start-up is over."""
    threshold, allowance = 27.6, 9.0
    channel = ChannelModel("throttle", np.array([1500.0]), SIGMA, DRIFT, "low", math.inf,
                           threshold, floor=1100.0, frozen_allowance=allowance)  # fmt: skip
    model = CommandPathModel(DT, ("bias",), (channel,), frozen_samples=3, startup_s=2.0)
    outputs = [1500.0, 1502.0, 1498.0] * 4 + [1100.0] * 20  # cruise for 1.2 s, then idle

    def run(modes: list[float]) -> list:
        detector = CommandPathDetector(model)
        return [detector.step({"mode": m}, {"throttle": y}, {"throttle": True})
                for m, y in zip(modes, outputs, strict=True)]  # fmt: skip

    steps = run([15.0] * len(outputs))
    first = next(k for k, step in enumerate(steps) if step.started)
    assert first > 12  # the run at idle begins inside the start-up
    assert steps[12].frozen_stat[0] > threshold  # its first sample at idle already counts
    alarms = [k for k, step in enumerate(steps) if any(f.test == "frozen" for f in step.findings)]
    assert alarms and alarms[0] == first
    changed = run([10.0] * 6 + [15.0] * (len(outputs) - 6))  # into this mode at 0.6 s
    first = next(k for k, step in enumerate(changed) if step.started)
    assert first > 12 and all(step.frozen_stat[0] == 0.0 for step in changed[12:first])


def _at_full(ceiling: float) -> list[float]:
    """The frozen statistic at each step of a climb at full throttle: the loop's prediction
    rises from 1690 to 1740 us while the output sits at 1700 us."""
    channel = ChannelModel("throttle", np.array([1690.0, 10.0]), SIGMA, DRIFT, "low", math.inf,
                           27.6, floor=1100.0, ceiling=ceiling)  # fmt: skip
    model = CommandPathModel(DT, ("bias", "alt_error"), (channel,), frozen_samples=3,
                             startup_s=0.0)  # fmt: skip
    detector = CommandPathDetector(model)
    demand = [0.0, *np.linspace(1.0, 5.0, 20).tolist()]  # the loop asks for ever more
    outputs = [1690.0] + [1700.0] * 20
    steps = [
        detector.step({"alt_error": a}, {"throttle": y}, {"throttle": True})
        for a, y in zip(demand, outputs, strict=True)
    ]
    return [float(step.frozen_stat[0]) for step in steps]


def test_a_one_sided_output_at_the_top_of_its_identified_range_is_no_shortfall():
    assert max(_at_full(1700.0)) == 0.0  # full throttle under a loop asking for more
    assert max(_at_full(1750.0)) > 27.6  # under its ceiling the same gap is evidence
    assert max(_at_full(math.nan)) > 27.6  # a file from before the ceiling: as any value


def test_identify_takes_the_highest_nominal_throttle_as_its_ceiling():
    flight = _throttle_flight(8, FLOOR_MIN_SAMPLES)
    channel, _ = fit_channel([flight], "throttle", REGRESSORS, DT)
    used = flight.outputs["throttle"][flight.fresh["throttle"]]
    assert channel.ceiling == float(used.max())  # reached once or many times
    surface = replace(
        flight, outputs={"elevator": flight.outputs["throttle"]},
        fresh={"elevator": flight.fresh["throttle"]},
    )  # fmt: skip
    assert math.isnan(fit_channel([surface], "elevator", REGRESSORS, DT)[0].ceiling)


def test_the_ceiling_round_trips_through_the_airframe_file():
    channel, _ = fit_channel([_throttle_flight(9, 10)], "throttle", REGRESSORS, DT)
    text = to_toml(_document(replace(channel, ceiling=1700.0)))
    assert "ceiling_us = 1700.0" in text
    assert load_identified(tomllib.loads(text), "test").command_path.channels[0].ceiling == 1700.0
    old = tomllib.loads(text)
    del old["command_path"]["channel"][0]["ceiling_us"]  # a file from before
    assert math.isnan(load_identified(old, "old").command_path.channels[0].ceiling)
