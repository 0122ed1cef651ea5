"""The held test: a surface repeating one PWM value for ``held_samples`` fresh samples in a row
is named, wherever the loop's prediction stands (an elevator stuck at neutral while the loop
asks for about neutral); its threshold is the run length of the geometric tails of the nominal
runs (those at the surface's rest value and the others, each its own) for the test's share of
the rate; the throttle, which rests at idle or full, has none."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.estimation.command_path import ChannelModel, CommandPathDetector, CommandPathModel
from fdi_service.identification.airframe_file import airframe_document, load_identified, to_toml
from fdi_service.identification.command_path import (
    HELD_FROM,
    HELD_MAX_SAMPLES,
    HELD_MIN_SAMPLES,
    held_tail,
)
from fdi_service.identification.servo_map import parse_servo_map

DT = 0.1
SIGMA, DRIFT = 4.0, 0.5  # us, us/sqrt(s)


def _channel(name: str, direction: str, held: float) -> ChannelModel:
    """A channel whose loop asks for 1500 us throughout (theta on a constant regressor)."""
    return ChannelModel(name, np.array([1500.0]), SIGMA, DRIFT, direction, math.inf, math.inf,
                        held_samples=held)  # fmt: skip


def _findings(channel: ChannelModel, outputs: list[float]) -> list[tuple[int, str, float]]:
    model = CommandPathModel(DT, ("bias",), (channel,), startup_s=0.0)
    detector = CommandPathDetector(model)
    found = []
    for k, pwm in enumerate(outputs):
        step = detector.step({}, {channel.name: pwm}, {channel.name: True})
        found += [(k, f.test, f.statistic) for f in step.findings]
    return found


# a surface under the loop, moving a microsecond or more a sample, then stuck where it stood
MOVING = [1500.0, 1502.0, 1499.0, 1501.0, 1498.0, 1500.0]
STUCK = MOVING + [1500.0] * 8


def test_a_surface_stuck_where_the_loop_wants_it_is_named_at_its_held_samples():
    found = _findings(_channel("elevator", "both", 5.0), STUCK)
    # the run of 1500 us begins at the last moving sample: its fifth sample is the first named
    first = len(MOVING) - 1 + 4
    assert found[0] == (first, "held", 5.0)
    assert all(test == "held" for _, test, _ in found)  # the prediction's gap is nil: not frozen


def test_a_moving_surface_and_a_resting_throttle_are_not_held():
    assert _findings(_channel("elevator", "both", 5.0), MOVING * 3) == []
    throttle = _channel("throttle", "low", 5.0)  # at full or idle it rests by design
    model = CommandPathModel(DT, ("bias",), (throttle,), startup_s=0.0)
    detector = CommandPathDetector(model)
    for _ in range(20):
        step = detector.step({}, {"throttle": 1500.0}, {"throttle": True})
        assert not step.findings and math.isnan(step.held_stat[0])


def _runs(continuation: float, runs: int, seed: int = 0) -> np.ndarray:
    """The run length at each fresh sample of ``runs`` runs of one value whose lengths are
    1 + geometric: each sample goes on with the chance ``continuation``."""
    rng = np.random.default_rng(seed)
    lengths = rng.geometric(1.0 - continuation, runs)
    return np.concatenate([np.arange(1, n + 1, dtype=float) for n in lengths])


def test_the_threshold_is_the_least_run_whose_geometric_tail_is_under_the_share():
    lengths = _runs(0.15, 4000)
    hours, rate = 0.4, 0.005
    tail = held_tail(lengths, hours, rate, margin=1.0)
    law = tail.elsewhere
    assert tail.at_rest is None and tail.rest_us is None  # no values: one kind of run
    assert law.continuation == pytest.approx(0.15, abs=0.03)  # the fit finds the law's
    assert law.continuation < law.cautious < law.continuation + 0.03  # one standard error
    per_hour = lambda k: (law.runs + 1) / hours * law.cautious ** (k - HELD_FROM)  # noqa: E731
    assert per_hour(tail.samples) <= rate < per_hour(tail.samples - 1)
    assert tail.per_hour == pytest.approx(per_hour(tail.samples))
    assert held_tail(lengths, hours, rate / 100, margin=1.0).samples > tail.samples


def _at(values: list[float], lengths: np.ndarray, seed: int) -> np.ndarray:
    """A value for each run of ``lengths`` (a run begins at each 1), drawn from ``values``."""
    draws = np.random.default_rng(seed).choice(values, int(np.sum(lengths == 1)))
    return draws[np.cumsum(lengths == 1) - 1]


def test_runs_at_the_rest_value_have_a_law_of_their_own_and_the_threshold_covers_both():
    # many short runs at values about trim, a few at trim that go on far more often (a
    # surface whose loop has nothing to correct rests at its trim): one law over all of them
    # takes the few long ones for the many short ones' tail
    moving, resting = _runs(0.1, 4000, seed=1), _runs(0.5, 300, seed=2)
    lengths = np.concatenate([moving, resting])
    about = [1500.0 + d for d in range(-10, 11) if d]  # each taken less often than trim
    values = np.concatenate([_at(about, moving, 3),
                             np.full(len(resting), 1500.0)])  # fmt: skip
    hours, rate = 0.4, 0.005
    tail = held_tail(lengths, hours, rate, margin=1.0, values=values)
    assert tail.rest_us == 1500.0
    assert tail.at_rest.continuation == pytest.approx(0.5, abs=0.06)
    assert tail.elsewhere.continuation == pytest.approx(0.1, abs=0.02)
    both = lambda k: tail.elsewhere.per_hour(k, hours) + tail.at_rest.per_hour(k, hours)  # noqa: E731
    assert both(tail.samples) <= rate < both(tail.samples - 1)
    assert tail.per_hour == pytest.approx(both(tail.samples))
    pooled = held_tail(lengths, hours, rate, margin=1.0)  # one law: too short a threshold
    assert pooled.samples < tail.samples
    assert tail.at_rest.per_hour(pooled.samples, hours) > 10 * rate
    figures = tail.figures()
    assert figures["held_rest_us"] == 1500.0 and figures["held_rest_runs"] == tail.at_rest.runs


def test_a_surface_that_rests_in_nominal_flight_or_no_data_gives_no_short_threshold():
    resting = held_tail(_runs(0.97, 300), 0.4, 0.005, margin=1.0)
    assert resting.samples == math.inf and resting.per_hour is None  # over HELD_MAX_SAMPLES
    nothing = held_tail(np.full(10, math.nan), 0.4, 0.005, margin=1.0)
    # one run going on and one not: no evidence either way
    assert nothing.elsewhere.continuation == 0.5
    assert HELD_MIN_SAMPLES <= nothing.samples <= HELD_MAX_SAMPLES
    never = held_tail(np.ones(5000), 0.4, 0.005, margin=1.0)  # every sample moved: no run
    assert HELD_MIN_SAMPLES <= never.samples <= HELD_MAX_SAMPLES  # to fit a tail to either


def test_the_airframe_file_keeps_a_surfaces_held_samples_and_reads_older_files_as_untested():
    servo_map = parse_servo_map("2:elevator,3:throttle")
    channels = (_channel("elevator", "both", 9.0), _channel("throttle", "low", math.inf))
    model = CommandPathModel(DT, ("bias",), channels, envelope=((0.0, 2.0),))
    doc = airframe_document(name="t", description="", servo_map=servo_map, signals={},
                            model=model, provenance={}, fit={})  # fmt: skip
    written = tomllib.loads(to_toml(doc))
    rows = written["command_path"]["channel"]
    assert rows[0]["held_samples"] == 9.0 and "held_samples" not in rows[1]
    assert load_identified(written, "t").command_path.held_thresholds.tolist() == [9.0, math.inf]
    del rows[0]["held_samples"]  # a file from before the held test
    assert load_identified(written, "t").command_path.channels[0].held_samples == math.inf
    # the servo rate the tests' sample counts hold at: kept, and an older file has none
    assert "servo_rate_hz" not in written["command_path"]  # none was measured for this model
    rated = replace(model, servo_rate_hz=2.99)
    doc = airframe_document(name="t", description="", servo_map=servo_map, signals={},
                            model=rated, provenance={}, fit={})  # fmt: skip
    assert load_identified(tomllib.loads(to_toml(doc)), "t").command_path.servo_rate_hz == 2.99
    assert math.isnan(load_identified(written, "t").command_path.servo_rate_hz)


def test_the_fit_report_gives_each_surfaces_two_laws():
    from fdi_service.identification.fit_report import _format_held_laws

    tail = held_tail(np.array([1.0, 2.0, 3.0, 1.0, 2.0]), 0.4, 0.005, 1.0,
                     values=np.array([1500.0, 1500.0, 1500.0, 1497.0, 1497.0]))  # fmt: skip
    report = {"channels": {"elevator": tail.figures(), "throttle": {"threshold": 100.0}}}
    (line,) = _format_held_laws(report)
    rest, elsewhere = tail.at_rest.cautious, tail.elsewhere.cautious
    assert f"elevator 1500 us {rest:.2f}, elsewhere {elsewhere:.2f}" in line
    assert "throttle" not in line  # no held test
    assert _format_held_laws({"channels": {"throttle": {}}}) == []


def test_a_servo_stream_off_the_identified_rate_is_a_problem_and_a_file_without_one_is_not():
    from fdi_service.estimation.command_path import SERVO_RATE_MIN_S, servo_rate_problem

    minute = 60.0
    assert servo_rate_problem(3.0, int(3.1 * minute), minute) is None  # ALFA's 2.9-3.1 Hz
    assert servo_rate_problem(3.0, int(2.1 * minute), minute) is None  # within 1.5 times
    faster = servo_rate_problem(3.0, int(10 * minute), minute)
    assert faster and faster.startswith("servo outputs arrive at 10 Hz")
    assert servo_rate_problem(3.0, int(1.5 * minute), minute)  # half the rate
    assert servo_rate_problem(math.nan, 600, minute) is None  # an older file: no rate
    assert servo_rate_problem(3.0, 10, SERVO_RATE_MIN_S / 2) is None  # too short to judge
    none = servo_rate_problem(3.0, 0, minute)  # a link that does not stream them
    assert none == "no servo outputs (SERVO_OUTPUT_RAW) in 60 s: the tests cannot run"
