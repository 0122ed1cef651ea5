"""A gap in the loop's demands (NAV_CONTROLLER_OUTPUT stopped): the tests of the prediction
pause, the tests of the outputs alone go on once the detector was armed before the gap."""

from __future__ import annotations

import math

import numpy as np

from fdi_service.estimation.command_path import (
    ChannelModel,
    CommandPathDetector,
    CommandPathModel,
    PairModel,
)

DT = 0.1
MOVING = [1500.0, 1502.0, 1499.0, 1501.0, 1498.0, 1500.0]


def _surface(name: str, held: float = 5.0) -> ChannelModel:
    """A surface whose loop asks for 1500 us whatever its demand (theta on bias, nav_roll)."""
    return ChannelModel(name, np.array([1500.0, 0.0]), 4.0, 0.5, "both", math.inf, math.inf,
                        held_samples=held)  # fmt: skip


def _model(*channels: ChannelModel, pairs: tuple[PairModel, ...] = ()) -> CommandPathModel:
    return CommandPathModel(DT, ("bias", "nav_roll"), channels, startup_s=0.0, pairs=pairs)


def _run(detector: CommandPathDetector, outputs: list[dict[str, float]], demand: list[float]):
    steps = []
    for pwm, nav_roll in zip(outputs, demand, strict=True):
        fresh = dict.fromkeys(pwm, True)
        steps.append(detector.step({"nav_roll": nav_roll, "mode": 10.0}, pwm, fresh))
    return steps


def test_a_surface_stuck_in_a_gap_of_the_demands_is_named_as_with_them():
    stuck = MOVING + [1500.0] * 8
    outputs = [{"elevator": v} for v in stuck]
    with_demand = _run(CommandPathDetector(_model(_surface("elevator"))), outputs, [0.0] * 14)
    gap = [0.0] * len(MOVING) + [math.nan] * 8  # the demands stop as the surface sticks
    without = _run(CommandPathDetector(_model(_surface("elevator"))), outputs, gap)

    def named(steps):
        return [(k, f.channel, f.test) for k, s in enumerate(steps) for f in s.findings]

    assert named(without) == named(with_demand) and named(without)[0] == (9, "elevator", "held")
    assert not without[-1].observable and math.isnan(without[-1].residual_stat[0])
    assert without[-1].held_stat[0] == with_demand[-1].held_stat[0] == 9.0


def test_without_the_demands_ever_the_outputs_alone_name_nothing():
    """On the ground before the demands first come, nothing was armed (no envelope seen)."""
    detector = CommandPathDetector(_model(_surface("elevator")))
    steps = _run(detector, [{"elevator": 1500.0}] * 20, [math.nan] * 20)
    assert not any(s.findings for s in steps)
    assert steps[-1].held_stat[0] == 20.0  # the run is counted all the same


def _ailerons() -> CommandPathDetector:
    pair = PairModel("aileron_left", "aileron_right", 1.0, 0.0, 1.0, 24.0)
    channels = (_surface("aileron_left", 50.0), _surface("aileron_right", 50.0))
    return CommandPathDetector(_model(*channels, pairs=(pair,)))


def test_in_a_gap_a_pair_names_the_output_that_froze_and_no_one_where_both_move():
    armed = [{"aileron_left": v, "aileron_right": v} for v in MOVING]
    froze = [{"aileron_left": v, "aileron_right": 1500.0} for v in (1530.0, 1470.0, 1540.0)]
    gap = [0.0] * len(MOVING) + [math.nan] * 3
    steps = _run(_ailerons(), armed + froze, gap)
    named = [(f.channel, f.test, f.partner) for s in steps for f in s.findings]
    assert named and set(named) == {("aileron_right", "pair", "aileron_left")}
    apart = [{"aileron_left": v, "aileron_right": v + 20.0} for v in (1530.0, 1470.0, 1540.0)]
    steps = _run(_ailerons(), armed + apart, gap)
    assert steps[-1].pair_stat[0] > 24.0  # they disagree: the statistic says so
    assert not any(s.findings for s in steps)  # but not which one: no prediction to say it
