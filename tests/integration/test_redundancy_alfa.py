"""Identified on 15 shared ALFA flights, a 16th replayed with a gyro bias written into one
IMU's frames, or its pitot reading 0, is found by the redundancy tests, named in the owner's
terms (the quantity and the unit) and cleared when the sensor comes right."""

from __future__ import annotations

import pytest

from tests.integration._replay_support import fold_replay, held_out_fold

HELD_OUT = "07-18-16-37-39_1_no_failure"
# test_redundancy_drift_alfa's flight, held out too: the two modules share one identification
DRIFT_HELD_OUT = "07-30-16-39-00_1_engine_failure"
pytestmark = pytest.mark.slow  # identified on 15 ALFA flights


@pytest.fixture(scope="module")
def fold(tmp_path_factory):
    """The held-out flight and an airframe identified on the nominal parts of the other 15
    (neither this flight nor the drift module's): the thresholds are set for a rate from the
    nominal block maxima, which a fit on two or three flights cannot place (too few blocks: it
    takes the heaviest tail)."""
    path, _, doc = held_out_fold(tmp_path_factory, HELD_OUT, DRIFT_HELD_OUT)
    return path, doc


def test_the_airframe_lists_its_redundancies(fold):
    _, doc = fold
    labels = {(p["quantity"], p["first"], p["second"]) for p in doc["redundancy"]["pair"]}
    assert ("gyro q", "IMU 2", "IMU 1") in labels
    assert ("airspeed", "pitot", "triangle") in labels
    assert ("baro altitude", "baro", "GPS") in labels
    # ArduPlane's AHRS3 is the EKF that ATTITUDE reports: said so, not tested as a second unit
    copies = [m for m in doc["redundancy"]["missing"] if m.startswith("AHRS3 repeats ATTITUDE")]
    assert [c.split()[3] for c in copies] == ["(roll", "(pitch"], doc["redundancy"]["missing"]


def test_a_gyro_bias_on_each_imu_and_a_zero_pitot_are_found_named_and_cleared(fold, tmp_path):
    from fdi_service.config import load_config
    from fdi_service.evaluation.log_faults import FaultSpec, score_flight

    path, doc = fold
    specs = (
        FaultSpec("bias", "gyro_q", 0.05, "SCALED_IMU2"),
        FaultSpec("bias", "gyro_p", 0.05, "RAW_IMU"),
        FaultSpec("zero", "airspeed", 0.0),
    )
    rows = score_flight(0, path, {}, doc, load_config(), specs, 6.0, tmp_path)
    for row in rows:
        assert not row["false_alarm"], row
        assert row["detected_in_window"], row
        assert row["named_right"], row
        assert row["cleared_in_5s"], row
    assert [r["named_as"] for r in rows] == [
        "sensor gyro q, IMU 2",
        "sensor gyro p, IMU 1",
        "sensor airspeed (pitot)",
    ]


def test_a_reported_airspeed_turned_noisy_is_found_named_and_cleared(fold, tmp_path):
    """Gaussian noise of 4 m/s on the held-out flight's reported airspeed (VFR_HUD, frame by
    frame, its pressure as it was) for 6 s from half-way: the airspeed (pitot) is named, nothing
    is raised before it, and it clears once the airspeed reads smoothly again. (Noise on the
    tube's pressure, which the autopilot reports low-passed, is barely seen: 2 of 5 flights at
    4 m/s, docs/sensor-faults-on-real-flights.md, A noisy pitot.)"""
    from fdi_service.config import load_config
    from fdi_service.evaluation.log_faults import FaultSpec, score_flight

    path, doc = fold
    rough = [p for p in doc["redundancy"]["pair"] if p.get("roughness")]
    assert [(p["first"], p["second"]) for p in rough] == [
        ("pitot", "triangle"), ("pitot pressure", "triangle")
    ]  # fmt: skip
    noisy = FaultSpec("noise", "airspeed", 4.0, "VFR_HUD")
    (row,) = score_flight(0, path, {}, doc, load_config(), (noisy,), 6.0, tmp_path)
    assert not row["false_alarm"], row
    assert row["detected_in_5s"] and row["named_right"], row
    assert row["named_as"] == "sensor airspeed (pitot)", row
    assert row["cleared_in_5s"], row


def test_a_noisy_pitot_tube_named_by_its_pressure_leaves_the_airspeed_to_the_triangle(
    fold, tmp_path
):
    """2 m/s of noise on the pitot's pressure, VFR_HUD reporting it low-passed (a noisy tube):
    the pressure's roughness pair names the unit "pitot pressure", the same pitot, so the
    airspeed the command path reads is taken from the airspeed triangle until it clears, and
    the estimate stays with the fault-free run's within its stated 2 sigma. (Before the pitot
    and its pressure were one unit to the substitute, nothing replaced the airspeed: the
    estimate ran on the model alone, 16 to 48 m/s in 10 s on 07-30-17-20.)"""
    from fdi_service.config import load_config
    from fdi_service.evaluation.log_faults import FaultSpec, score_flight

    path, doc = fold
    noisy = FaultSpec("noise", "airspeed", 2.0)
    (row,) = score_flight(0, path, {}, doc, load_config(), (noisy,), 10.0, tmp_path)
    assert not row["false_alarm"], row
    assert row["named_as"] == "sensor airspeed (pitot)", row
    assert row["cleared_in_5s"], row
    assert row["estimate_kept"] >= 0.8, row


# the fold of `score --leave-out 8 --folds 12 --seed 1` that holds 09-11-17-55 out with seven
# others: identified on the other nine, mostly of one IMU installation
TURN_FOLD = (
    "09-11-17-55-30_1_right_aileron_failure",
    "07-18-16-37-39_1_no_failure",
    "09-11-14-16-55_no_failure",
    "09-11-15-06-34_1_rudder_right_failure",
    "10-05-14-37-22_3_left_aileron_failure",
    "10-05-15-55-10_engine_failure_with_emr",
    "10-18-11-03-57_engine_failure_with_emr",
    "10-18-11-04-35_engine_failure_with_emr",
)


@pytest.mark.slow
def test_a_sustained_turn_the_coupling_was_not_learnt_for_raises_nothing_before_the_failure(
    tmp_path_factory,
):
    """At 94 s of 09-11-17-55 a 3-s turn (r -0.3, q +0.35 rad/s) stood the gyro r pair's
    30-sample window 0.84 sigma off: 1.22 thresholds, a false alarm, while the pair's departures
    left out its coupling's own uncertainty at those rates. With it, nothing is raised before
    the right aileron fails at 111.95 s, which is found and named."""
    path, truth, doc = held_out_fold(tmp_path_factory, *TURN_FOLD)
    before, named = fold_replay(tmp_path_factory, doc, path, truth)
    assert before == []
    assert named[:1] == ["aileron_right"], named
