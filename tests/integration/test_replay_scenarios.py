"""Replays of real simulator logs checked against the simulator's truth file."""

from __future__ import annotations

import json
from functools import partial

import numpy as np
import pytest
from _replay_support import replay, shared_sim_log, truth_header

from fdi_service.model.linear_model import INPUT_NAMES, STATE_NAMES

SCENARIOS = ("paper_bias", "paper_noise", "paper_actuator")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The paper's scenarios flown (test_replay_kernels replays two of the same flights)."""
    run = partial(shared_sim_log, tmp_path_factory, duration=80.0)
    return {name: run(name, "--scenario", name) for name in SCENARIOS}


@pytest.fixture(scope="module")
def replays(logs):
    return {name: replay(tlog) for name, (tlog, _) in logs.items()}


def truth_lines(truth):
    with truth.open() as fh:
        next(fh)
        return {line["step"]: line for line in map(json.loads, fh)}


def test_ingested_measurements_are_what_the_simulator_sent(logs, replays):
    _, truth = logs["paper_bias"]
    _, steps = replays["paper_bias"]
    lines = truth_lines(truth)
    assert len(steps) == len(lines) == 801
    for s in steps:
        sent = lines[round(s.boot_time_s * 10)]["z_sent"]
        expected = np.array([sent[c] for c in STATE_NAMES])
        # float32 fields, altitude in whole millimetres
        np.testing.assert_allclose(s.measurement, expected, rtol=1e-5, atol=1e-3)
        assert s.missing == () and s.stale == ()


def test_the_control_given_with_step_j_is_the_command_of_step_j_minus_1(logs, replays):
    _, truth = logs["paper_actuator"]
    _, steps = replays["paper_actuator"]
    lines = truth_lines(truth)
    for s in steps[1:]:
        j = round(s.boot_time_s * 10)
        commanded = lines[j - 1]["commanded_input"]
        expected = np.array([commanded[name] for name in INPUT_NAMES])
        np.testing.assert_allclose(s.control, expected, atol=1.1e-3)  # PWM in whole us


@pytest.mark.parametrize("name", SCENARIOS)
def test_report_matches_the_truth_fault_window_class_and_channel(name, logs, replays):
    _, truth = logs[name]
    report, _ = replays[name]
    (fault,) = truth_header(truth)["faults"]
    events = report["events"]
    assert events, "no event at all"
    first = events[0]
    assert first["type"] == "detected"
    assert fault["start"] <= first["time_s"] <= fault["end"]
    isolated = [e for e in events if e["type"] == "isolated"]
    assert isolated and isolated[0]["time_s"] <= fault["end"]
    assert isolated[0]["fault_class"] == fault["domain"]
    assert isolated[0]["channel"] == fault["target"]
    assert all(fault["start"] <= e["time_s"] <= fault["end"] + 5.0 for e in events)
    stats = report["stats"]
    assert stats["bad_frames"] == 0 and stats["rejected_steps"] == 0
    assert stats["steps"] == 801 and stats["frames"] == stats["reader"]["frames"]
