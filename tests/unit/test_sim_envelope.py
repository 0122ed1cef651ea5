"""The envelope excitation and the Dryden turbulence: seeded, bounded, the intensity asked for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.alfa_truth import alfa_truth
from sim_bridge.envelope import EnvelopeSpec, envelope_schedule, targets
from sim_bridge.plant.turbulence import DrydenGusts


def test_schedule_is_seeded_and_stays_in_the_envelope():
    spec = EnvelopeSpec()
    legs = envelope_schedule(600.0, 4, spec, 12.0)
    assert legs == envelope_schedule(600.0, 4, spec, 12.0)
    assert legs != envelope_schedule(600.0, 5, spec, 12.0)
    flown = [targets(legs, t) for t in np.arange(0.0, 600.0, 0.1)]
    speeds = np.array([x.airspeed for x in flown])
    banks = np.degrees([x.bank for x in flown])
    heights = np.array([x.altitude for x in flown])
    assert speeds.min() >= min(spec.v_min, 12.0) and speeds.max() <= spec.v_max
    assert speeds.max() - speeds.min() > 2.0  # a range of airspeeds, not one trim point
    assert banks.max() > 5 and banks.min() < -5 and np.abs(banks).max() <= spec.max_bank_deg
    assert np.abs(heights).max() <= spec.ceiling_m and np.ptp(heights) > 5
    # ramps: no step in any target between two model steps
    assert np.abs(np.diff(speeds)).max() <= 0.5 * 0.1 + 1e-9


def test_dryden_gusts_are_seeded_with_the_asked_intensity():
    a, b = DrydenGusts(12.0, 0.1, 0.5, seed=3), DrydenGusts(12.0, 0.1, 0.5, seed=3)
    run_a = np.array([a.step() for _ in range(40000)])  # the intensity: a long run's spread
    run_b = np.array([b.step() for _ in range(4000)])  # the seed: the same gusts from the start
    np.testing.assert_array_equal(run_a[: len(run_b)], run_b)
    std = run_a.std(axis=0)
    np.testing.assert_allclose(std, a.sigmas, rtol=0.15)
    assert a.sigmas[2] == pytest.approx(0.5) and a.sigmas[0] > a.sigmas[2]
    with pytest.raises(ValueError, match=">= 0"):
        DrydenGusts(12.0, 0.1, -1.0, seed=0)


def test_alfa_truth_names_the_part_and_refuses_sensor_faults():
    header = {"faults": [{"spec": "hardover:throttle:0@100-", "kind": "hardover",
                          "target": "throttle", "start": 100.0, "end": None}],
              "duration_s": 200.0, "seed": 2, "fidelity": "nonlinear"}  # fmt: skip
    doc = alfa_truth(header, "run")
    assert doc["failure_type"] == "engine" and doc["failure_start_s"] == 100.0
    assert alfa_truth({"faults": []}, "calm")["failure_type"] == "none"
    sensor = {"faults": [{"spec": "bias:theta:2@1-2", "target": "theta"}]}
    with pytest.raises(ValueError, match="only actuator faults"):
        alfa_truth(sensor, "bad")
    assert math.isfinite(doc["duration_s"])
