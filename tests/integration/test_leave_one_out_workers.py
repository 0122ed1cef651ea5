"""The leave-one-out folds identified in worker processes give the airframes a single process
gives (three shared ALFA nominal flights, skipped when absent); a fold may hold several flights
out; a worker count below one is refused with a message naming it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.integration._replay_support import alfa_nominal_inputs, alfa_subset

NAMES = ("07-18-16-37-39_1_no_failure", "09-11-14-16-55_no_failure", "10-05-14-34-20_1_no_failure")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Three no-failure flights, as the run's other ALFA modules read them (whole)."""
    from fdi_service.identification.identify import IdentifyOptions

    flights, every = alfa_nominal_inputs(tmp_path_factory)
    return alfa_subset(every, flights, list(NAMES)), IdentifyOptions()


def _figures(airframe) -> dict[str, np.ndarray]:
    model = airframe.command_path
    return {
        "theta": np.array([c.theta for c in model.channels]),
        "residual": model.residual_thresholds,
        "frozen": model.frozen_thresholds,
        "pair": model.pair_thresholds,
        "response": model.response_thresholds,
        "response_a": model.response.a,
        "unit_pair": np.array([p.threshold for p in airframe.redundancy.pairs]),
    }


def _names(airframe) -> tuple[list[str], list[str]]:
    """The command-path channels and the redundant pairs the airframe tests."""
    return (
        [c.name for c in airframe.command_path.channels],
        [p.label for p in airframe.redundancy.pairs],
    )


@pytest.fixture(scope="module")
def pooled(inputs):
    """The folds identified in two worker processes, each with a task run on it there (one
    pool for the tests of the airframes and of the tasks: each fold is identified once)."""
    from fdi_service.identification.leave_one_out import each_fold

    flights, options = inputs
    return each_fold(flights, options, held_out_name, workers=2)


def test_folds_in_two_processes_are_the_folds_of_one(inputs, pooled):
    from fdi_service.identification.leave_one_out import airframes_without_each

    flights, options = inputs
    alone = airframes_without_each(flights, options, workers=1)
    pooled = [airframe for airframe, _ in pooled]
    assert (
        [a.name for a in pooled]
        == [a.name for a in alone]
        == [f"without-{f.name}" for f in flights.flights]
    )
    for mine, theirs in zip(pooled, alone, strict=True):
        assert mine.command_path.modes == theirs.command_path.modes
        assert _names(mine) == _names(theirs)
        for key, values in _figures(mine).items():
            np.testing.assert_allclose(values, _figures(theirs)[key], rtol=1e-9, err_msg=key)


def test_a_worker_count_below_one_is_refused(inputs):
    from fdi_service.identification.leave_one_out import airframes_without_each

    flights, options = inputs
    with pytest.raises(ValueError, match="workers must be at least 1, got 0"):
        airframes_without_each(flights, options, workers=0)


def held_out_name(i: int, airframe, flight) -> tuple[int, str, str]:
    """A fold task (module level, so a spawned worker can unpickle it)."""
    return i, airframe.name, flight.name


def test_a_fold_task_runs_in_the_worker_on_that_fold_and_its_held_out_flight(inputs, pooled):
    flights, _ = inputs
    done = pooled
    names = [f.name for f in flights.flights]
    assert [results for _, results in done] == [
        [(i, f"without-{name}", name)] for i, name in enumerate(names)
    ]
    assert [airframe.name for airframe, _ in done] == [f"without-{n}" for n in names]


def test_a_fold_that_holds_two_out_runs_its_task_on_each_of_them(inputs):
    from fdi_service.identification.leave_one_out import each_fold

    flights, options = inputs
    names = [f.name for f in flights.flights]
    options = replace(options, min_flight_s=20.0)  # one of these flights is 30 s in the air
    ((airframe, results),) = each_fold(flights, options, held_out_name, workers=1, folds=[(1, 2)])
    assert airframe.name == f"without-{names[1]}+{names[2]}"
    assert results == [(1, airframe.name, names[1]), (2, airframe.name, names[2])]
