"""The frozen test's allowance on a one-sided output (the throttle): each sample of a run adds
only what its squared gap has over the allowance, the sum kept at 0 or more; identify gives it
to the throttle and not to the surfaces, and the airframe file keeps it (a file without it
adds every gap, as before)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from fdi_service.config import ConfigError
from fdi_service.estimation.command_path import (
    REGRESSORS,
    ChannelModel,
    CommandPathDetector,
    CommandPathModel,
)
from fdi_service.identification.airframe_file import load_identified, to_toml
from fdi_service.identification.command_path import FROZEN_ALLOWANCE_ONE_SIDED, fit_channel
from tests.unit.test_command_path_floor import (
    DRIFT,
    DT,
    ENGINE_OUT,
    SIGMA,
    _document,
    _spread,
    _throttle_flight,
)

SD = math.sqrt(_spread(0))  # the delayed innovation's sigma (delay 1 s)


def _frozen(outputs: list[float], allowance: float, asked: float = 1500.0) -> list[float]:
    """The frozen statistic at each sample of ``outputs`` (one fresh sample a step) against a
    loop asking for ``asked`` throughout, the throttle's floor at 1100 us."""
    channel = ChannelModel("throttle", np.array([asked]), SIGMA, DRIFT, "low", math.inf, 1e9,
                           floor=1100.0, frozen_allowance=allowance)  # fmt: skip
    model = CommandPathModel(DT, ("bias",), (channel,), frozen_samples=3, startup_s=0.0)
    detector = CommandPathDetector(model)
    steps = [detector.step({}, {"throttle": float(y)}, {"throttle": True}) for y in outputs]
    return [float(step.frozen_stat[0]) for step in steps]


def test_an_engine_cut_adds_its_squared_gap_less_the_allowance_at_each_idle_sample():
    without = _frozen(ENGINE_OUT, 0.0)
    statistic = _frozen(ENGINE_OUT, 9.0)
    first = ENGINE_OUT.index(1100)
    expected = np.cumsum([400.0**2 / _spread(k) - 9.0 for k in range(len(ENGINE_OUT) - first)])
    np.testing.assert_allclose(statistic[first:], expected, rtol=1e-9)
    assert statistic[first] == pytest.approx((400.0 / SD) ** 2 - 9.0, rel=0.02)
    # before the idle, nothing either way; at idle, the allowance takes 9 off each sample
    assert statistic[:first] == without[:first] == [0.0] * first
    taken = np.subtract(without, statistic)[first:]
    np.testing.assert_allclose(taken, 9.0 * np.arange(1, len(taken) + 1), rtol=1e-9)


def test_an_idle_within_three_sigma_of_the_loops_wish_adds_nothing():
    # the loop asks for 2.5 sigma over idle: a TECS idling through a descent, as the linear
    # model of it stands in nominal flight
    asked = 1100.0 + 2.5 * SD
    idle = [asked, asked, asked, 1100.0, 1100.0, 1100.0, 1100.0, 1100.0, 1100.0]
    statistic = _frozen(idle, 9.0)
    assert max(statistic) == min(statistic) == 0.0  # never under 0 either: kept there
    without = _frozen(idle, 0.0)
    assert without[-1] == pytest.approx(sum(2.5**2 * SD**2 / _spread(k) for k in range(6)))


def test_identify_gives_the_allowance_to_the_throttle_alone():
    flight = _throttle_flight(5, 10)
    throttle, _ = fit_channel([flight], "throttle", REGRESSORS, DT)
    assert throttle.frozen_allowance == FROZEN_ALLOWANCE_ONE_SIDED == 9.0
    surface = replace(
        flight, outputs={"elevator": flight.outputs["throttle"]},
        fresh={"elevator": flight.fresh["throttle"]},
    )  # fmt: skip
    elevator, _ = fit_channel([surface], "elevator", REGRESSORS, DT)
    assert elevator.frozen_allowance == 0.0


def test_the_allowance_round_trips_through_the_airframe_file():
    throttle, _ = fit_channel([_throttle_flight(6, 10)], "throttle", REGRESSORS, DT)
    text = to_toml(_document(throttle))
    assert "frozen_allowance_sigma2 = 9.0" in text
    loaded = load_identified(tomllib.loads(text), "test").command_path
    assert loaded.channels[0].frozen_allowance == 9.0


def test_a_file_without_the_allowance_adds_every_gap_and_a_negative_one_is_refused():
    throttle, _ = fit_channel([_throttle_flight(7, 10)], "throttle", REGRESSORS, DT)
    doc = tomllib.loads(to_toml(_document(throttle)))
    del doc["command_path"]["channel"][0]["frozen_allowance_sigma2"]  # a file from before
    assert load_identified(doc, "old").command_path.channels[0].frozen_allowance == 0.0
    doc["command_path"]["channel"][0]["frozen_allowance_sigma2"] = -1.0
    with pytest.raises(ConfigError, match="frozen_allowance_sigma2"):
        load_identified(doc, "bad")
    # a surface's channel carries none in the file
    surface = replace(throttle, name="elevator", direction="both", floor=math.nan,
                      frozen_allowance=0.0)  # fmt: skip
    assert "frozen_allowance" not in to_toml(_document(surface, "2:elevator"))
