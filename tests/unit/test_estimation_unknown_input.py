"""Lost input samples are unknown input, not faults: the ZAGI model, servo samples
lost at random (5 %) or at the worst moments (the edges of the excitation's steps), as when
SERVO_OUTPUT_RAW frames are dropped on the link."""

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


def _fault_free(zagi):
    plan = FaultPlan(
        kind=np.full(RUNS, -1),
        is_actuator=np.zeros(RUNS, dtype=bool),
        target=np.zeros(RUNS, dtype=int),
        magnitude=np.zeros(RUNS),
        onset=np.zeros(RUNS, dtype=int),
        end=np.zeros(RUNS, dtype=int),
    )
    return fly(zagi, plan, STEPS, np.random.default_rng(11))


def test_five_percent_of_inputs_lost_raise_no_alarm(zagi):
    flights = _fault_free(zagi)
    assert _events(zagi, flights, _lose(flights.command, 0.05, seed=1)) == []


def test_inputs_lost_on_the_edges_of_manoeuvres_raise_no_alarm(zagi):
    """Before: the held input's error was taken as Gaussian with the variance of the input's
    past changes; a sample lost where a doublet steps (6 to 8 of those sigmas) gave an NQI of
    about 70 and false alarms in 3 of these 8 flights."""
    flights = _fault_free(zagi)
    command = flights.command
    change = np.abs(np.diff(command, axis=0)).max(axis=2)  # (steps - 1, runs)
    edges = np.zeros(command.shape[:2], dtype=bool)
    edges[1:] = change > np.percentile(change, 98)  # the 2 % largest steps of the command
    assert _events(zagi, flights, np.where(edges[..., None], np.nan, command)) == []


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


def test_an_unknown_input_is_held_with_the_unknown_variance_whatever_the_outage():
    inputs = Inputs.empty(runs=2, inputs=1, unknown_std=1.0)
    known = np.zeros(2, dtype=bool)
    assert inputs.fill(np.array([[0.3], [0.1]]), 1e6, known)[1] is None
    for _ in range(3):  # every step of an outage is as unknown as the first
        held, variance = inputs.fill(np.array([[np.nan], [0.2]]), 1e6, known)
        np.testing.assert_array_equal(held, [[0.3], [0.2]])
        np.testing.assert_array_equal(variance, [[1.0], [0.0]])
    refused = np.array([True, False])  # a refused step leaves the record as it was
    held, variance = inputs.fill(np.array([[np.nan], [0.4]]), 1e6, refused)
    assert variance is None and held[0, 0] == 0.3
    assert inputs.unknown_steps[0, 0] == 3
    held, variance = inputs.fill(np.array([[0.5], [2e6]]), 1e6, known)  # out of range: unknown
    np.testing.assert_array_equal(held, [[0.5], [0.4]])
    np.testing.assert_array_equal(variance, [[0.0], [1.0]])
    np.testing.assert_array_equal(inputs.unknown_steps, [[0], [1]])
