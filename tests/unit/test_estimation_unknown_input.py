"""Lost input samples are unknown input, not faults (issue 9): the ZAGI model, 5 % of the
servo samples lost, as when SERVO_OUTPUT_RAW frames are dropped on the link."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_service.estimation import BatchSupervisor, SupervisorConfig
from fdi_service.estimation.state import Inputs
from fdi_service.evaluation.flights import FaultPlan, fly
from fdi_service.evaluation.reproduction import STEPS, scenario_plan
from fdi_service.model import load_model

RUNS = 8


@pytest.fixture(scope="module")
def zagi():
    return load_model("zagi")


def _lose(command: np.ndarray, rate: float, seed: int) -> np.ndarray:
    """u(j) with whole samples (every input of a step) replaced by NaN at ``rate``."""
    lost = np.random.default_rng(seed).random(command.shape[:2]) < rate
    return np.where(lost[..., None], np.nan, command)


def _events(model, flights, command):
    supervisor = BatchSupervisor(model, SupervisorConfig.from_config(), runs=command.shape[1])
    events = []
    for j in range(command.shape[0]):
        u = command[j - 1] if j else np.zeros_like(command[0])
        batch = supervisor.step(flights.measurement[j], u)
        assert not any(batch.rejected)  # an unknown input never refuses the step
        events += batch.events
    return events


def test_five_percent_of_inputs_lost_raise_no_alarm(zagi):
    plan = FaultPlan(
        kind=np.full(RUNS, -1),
        is_actuator=np.zeros(RUNS, dtype=bool),
        target=np.zeros(RUNS, dtype=int),
        magnitude=np.zeros(RUNS),
        onset=np.zeros(RUNS, dtype=int),
        end=np.zeros(RUNS, dtype=int),
    )
    flights = fly(zagi, plan, STEPS, np.random.default_rng(11))
    assert _events(zagi, flights, _lose(flights.command, 0.05, seed=1)) == []


@pytest.mark.parametrize(
    ("scenario", "fault_class", "channel"),
    [("bias", "sensor", "theta"), ("actuator", "actuator", "elevator")],
)
def test_faults_are_still_found_with_inputs_lost(zagi, scenario, fault_class, channel):
    flights = fly(zagi, scenario_plan(scenario, zagi), STEPS, np.random.default_rng(3))
    events = _events(zagi, flights, _lose(flights.command, 0.05, seed=2))
    isolated = [e for _, e in events if e.type == "isolated"]
    assert isolated and (str(isolated[0].fault_class), isolated[0].channel) == (
        fault_class,
        channel,
    )
    assert min(e.step for _, e in events) >= 300  # nothing before the onset


def test_held_input_error_grows_with_the_outage_and_is_bounded():
    inputs = Inputs.empty(runs=1, inputs=1, prior_std=0.02, window=100)
    level = 0.3 * np.sin(np.arange(1000) / 50.0)
    known = np.zeros(1, dtype=bool)  # no step refused
    for value in level:
        assert inputs.fill(np.array([[value]]), 1e6, known)[1] is None
    lost = np.array([[np.nan]])
    held, first = inputs.fill(lost, 1e6, known)
    assert held[0, 0] == level[-1]  # held at the last known value
    mean_square_change = np.mean(np.diff(level[-100:]) ** 2)
    assert first[0, 0] == pytest.approx(mean_square_change, rel=0.5)
    second, third = (inputs.fill(lost, 1e6, known)[1][0, 0] for _ in range(2))
    assert (second, third) == pytest.approx((2 * first[0, 0], 3 * first[0, 0]))
    for _ in range(5000):
        _, variance = inputs.fill(lost, 1e6, known)
    assert variance[0, 0] == pytest.approx(2 * inputs.spread[0, 0])  # bounded
    assert inputs.spread[0, 0] == pytest.approx(0.3**2 / 2, rel=0.5)  # the sine's variance
