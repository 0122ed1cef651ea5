"""Monte Carlo flights, fault injection and scoring (fdi_service.evaluation)."""

from __future__ import annotations

import json
from dataclasses import astuple

import numpy as np
import pytest
from _compare import assert_same

from fdi_service.cli import main
from fdi_service.estimation import SupervisorConfig
from fdi_service.evaluation.flights import (
    ACTUATOR_KINDS,
    SENSOR_KINDS,
    FaultPlan,
    Flights,
    fly,
    paper_plan,
)
from fdi_service.evaluation.montecarlo import (
    MODES,
    compiled_nominal_filter_estimates,
    evaluate,
    evaluate_chunks,
    monitor,
    nominal_filter_estimates,
    score_runs,
    summarise,
)
from fdi_service.model import load_model


@pytest.fixture(scope="module")
def model():
    return load_model("zagi")


def plan_of(rows):
    """rows: (kind, is_actuator, target, magnitude, onset, end) per run; kind None = no fault."""
    kinds = [
        -1 if kind is None else (ACTUATOR_KINDS if act else SENSOR_KINDS).index(kind)
        for kind, act, *_ in rows
    ]
    return FaultPlan(
        kind=np.array(kinds),
        is_actuator=np.array([r[1] for r in rows]),
        target=np.array([r[2] for r in rows]),
        magnitude=np.array([r[3] for r in rows], dtype=float),
        onset=np.array([r[4] for r in rows]),
        end=np.array([r[5] for r in rows]),
    )


def test_sensor_faults_change_only_their_channel_in_their_window(model):
    rows = [
        ("bias", False, 3, 0.1, 50, 80),
        ("dropout", False, 4, 0.0, 50, 80),
        ("stuck", False, 0, 0.0, 50, 80),
        ("noise", False, 2, 5.0, 50, 80),
        ("drift", False, 8, 0.01, 50, 80),
    ]
    plan = plan_of(rows)
    faulty = fly(model, plan, 120, np.random.default_rng(1))
    clean = fly(model, plan_of([(None, False, 0, 0, 0, 0)] * 5), 120, np.random.default_rng(1))
    np.testing.assert_array_equal(faulty.truth, clean.truth)  # sensor faults do not fly
    for run, (_, _, channel, _, onset, end) in enumerate(rows):
        diff = faulty.measurement[:, run] != clean.measurement[:, run]
        changed_steps = np.flatnonzero(diff.any(axis=1))
        assert changed_steps.min() >= onset and changed_steps.max() <= end
        assert set(np.flatnonzero(diff.any(axis=0))) == {channel}
    np.testing.assert_allclose(
        faulty.measurement[50:81, 0, 3] - clean.measurement[50:81, 0, 3], 0.1, atol=1e-12
    )
    assert np.isnan(faulty.measurement[50:81, 1, 4]).all()
    assert (faulty.measurement[50:81, 2, 0] == faulty.measurement[50, 2, 0]).all()
    ramp = faulty.measurement[50:81, 4, 8] - clean.measurement[50:81, 4, 8]
    np.testing.assert_allclose(ramp, 0.01 * np.arange(1, 32), atol=1e-12)


def test_actuator_faults_change_the_plant_not_the_command(model):
    elevator = model.input_names.index("elevator")
    plan = plan_of(
        [("loe", True, elevator, 0.25, 100, 200), ("stuck", True, elevator, 0, 100, 200)]
    )
    flights = fly(model, plan, 250, np.random.default_rng(2))
    for run in range(2):
        gap = flights.applied[:, run] != flights.command[:, run]
        changed = np.flatnonzero(gap.any(axis=1))
        assert changed.min() >= 100 and changed.max() <= 200
    np.testing.assert_allclose(
        flights.applied[100:201, 0, elevator], 0.25 * flights.command[100:201, 0, elevator]
    )
    assert np.all(flights.applied[100:201, 1, elevator] == flights.command[100, 1, elevator])


def test_scoring_counts_detection_isolation_and_false_alarms(model):
    theta = model.measurement_names.index("theta")
    plan = plan_of([("bias", False, theta, 0.1, 200, 400), (None, False, 0, 0, 0, 0)])
    flights = fly(model, plan, 600, np.random.default_rng(3))
    config = SupervisorConfig.from_config(MODES["default"])
    estimates, events = monitor(model, config, flights)
    scores = score_runs(
        model, plan, flights, estimates, events, nominal_filter_estimates(model, flights)
    )
    biased, clean = scores
    assert biased.detected_step is not None and 200 <= biased.detected_step <= 205
    assert (biased.isolated_class, biased.isolated_channel) == ("sensor", "theta")
    assert biased.size_sigma == pytest.approx(0.1 / np.sqrt(model.R[theta, theta]))
    assert biased.rmse_active < biased.rmse_okf  # the RKF rides through the bias
    assert clean.false_alarms == 0 and clean.detected_step is None
    summary = summarise(scores, model.dt)
    assert summary["detection_rate"] == 1.0
    assert summary["isolation_accuracy"] == 1.0
    assert summary["false_alarms_per_flight_hour"] == 0.0


def test_compiled_plain_okf_equals_the_numpy_reference(model):
    """Runs that keep every channel share one covariance in the kernel; runs that lose some
    (a dropout, an infinite value, a missing first measurement) carry their own."""
    rows = [(None, False, 0, 0, 0, 0), ("bias", False, 3, 0.1, 40, 80)]
    rows += [("dropout", False, 4, 0.0, 50, 90), ("dropout", False, 0, 0.0, 0, 30)]
    rows += [("stuck", False, 2, 0.0, 60, 100), ("loe", True, 0, 0.3, 20, 120)]
    flights = fly(model, plan_of(rows), 150, np.random.default_rng(6))
    flights.measurement[70:75, 1, [1, 5]] = np.inf
    want = nominal_filter_estimates(model, flights)
    got = compiled_nominal_filter_estimates(model, flights)
    assert np.isnan(flights.measurement[0, 3]).any()  # the run that starts without channel u
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    for run in (0, 2):  # a run alone gets what it gets in the batch, shared or not
        alone = Flights(*(values[:, run : run + 1] for values in astuple(flights)))
        np.testing.assert_allclose(
            compiled_nominal_filter_estimates(model, alone)[:, 0],
            got[:, run],
            rtol=1e-12,
            atol=1e-15,
        )


def test_paper_detector_false_alarms_about_alpha_per_step(model):
    plan = plan_of([(None, False, 0, 0, 0, 0)] * 4)
    flights = fly(model, plan, 600, np.random.default_rng(4))
    config = SupervisorConfig.from_config(MODES["paper"])
    _, events = monitor(model, config, flights)
    alarms = sum(1 for run in events for e in run if e.type == "detected")
    # Each alarm is followed by m = 20 isolation steps and at least the 30-step clearing
    # window, so about 2400 / (50 + 1/0.05) alarms at most; many more than zero in any case.
    assert 10 <= alarms <= 60


def test_paper_plan_matches_the_paper_windows():
    plan = paper_plan("noise", 3, 11.0, 300, 600)
    assert plan.active(300).all() and plan.active(600).all()
    assert not plan.active(299).any() and not plan.active(601).any()


def test_evaluate_is_reproducible_and_reports_every_figure(model):
    first = summarise(evaluate(model, "default", runs=12, steps=400, seed=5, workers=1), 0.1)
    again = summarise(evaluate(model, "default", runs=12, steps=400, seed=5, workers=1), 0.1)
    assert json.dumps(first, sort_keys=True) == json.dumps(again, sort_keys=True)
    for key in (
        "detection_rate",
        "detection_delay_s",
        "false_alarms_per_flight_hour",
        "isolation_accuracy",
        "channel_accuracy",
        "rmse_during_fault",
        "by_kind",
    ):
        assert key in first


def test_evaluate_command_json(capsys):
    code = main(["evaluate", "--runs", "6", "--steps", "300", "--workers", "1", "--json"])
    assert code == 0
    document = json.loads(capsys.readouterr().out)
    assert set(document["modes"]) == {"paper", "default"}
    assert document["modes"]["default"]["runs"] == 6


def test_chunks_monitored_together_score_as_each_alone(model):
    """A process monitors several chunks as one batch; the runs never interact, so each chunk
    scores as it does alone, and the batch size does not change evaluate's runs."""
    chunks = [(9, 11), (7, 12)]
    together = evaluate_chunks(model, "default", chunks, 400)
    alone = [evaluate_chunks(model, "default", [chunk], 400)[0] for chunk in chunks]
    assert [len(c) for c in together] == [9, 7]
    # the same decisions and steps; the RMSEs to the last bits a batch's sums may reorder
    assert_same(together, alone)
    assert any(s.detected_step is not None for c in together for s in c)  # not all trivial
    batched = evaluate(model, "default", runs=12, steps=300, seed=3, workers=1, chunk_runs=4)
    single = evaluate(
        model, "default", runs=12, steps=300, seed=3, workers=1, chunk_runs=4, batch_runs=4
    )
    assert_same(batched, single)
