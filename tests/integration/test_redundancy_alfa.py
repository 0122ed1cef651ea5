"""Identified on two shared ALFA flights, a third replayed with a gyro bias written into one
IMU's frames, or its pitot reading 0, is found by the redundancy tests, named in the owner's
terms (the quantity and the unit) and cleared when the sensor comes right."""

from __future__ import annotations

import pytest

from tests.integration._replay_support import real_data_dir

NAMES = (
    "07-18-16-37-39_1_no_failure",
    "07-18-15-53-31_1_engine_failure",
    "07-30-16-39-00_1_engine_failure",
)


@pytest.fixture(scope="module")
def fold():
    from fdi_service.evaluation.log_faults import fold_documents
    from fdi_service.identification.identify import IdentifyOptions
    from fdi_service.identification.leave_one_out import nominal_parts
    from fdi_service.identification.servo_map import parse_servo_map

    alfa = real_data_dir() / "alfa"
    paths = [alfa / f"carbonZ_2018-{n}.tlog" for n in NAMES]
    if not all(p.is_file() for p in paths):
        pytest.skip("the shared ALFA logs are not here")
    truths = [{"failure_start_s": None}, {"failure_start_s": 116.269}, {"failure_start_s": 116.8}]
    options = IdentifyOptions()
    servo_map = parse_servo_map("2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right")
    inputs = nominal_parts(list(zip(paths, truths, strict=True)), servo_map, options.dt)
    ((_, doc),) = fold_documents(inputs, options, [0])
    return paths[0], doc


def test_the_airframe_lists_its_redundancies(fold):
    _, doc = fold
    labels = {(p["quantity"], p["first"], p["second"]) for p in doc["redundancy"]["pair"]}
    assert ("gyro q", "IMU 2", "IMU 1") in labels
    assert ("airspeed", "pitot", "triangle") in labels
    assert ("baro altitude", "baro", "GPS") in labels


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
