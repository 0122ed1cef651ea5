"""Identified on 15 shared ALFA flights, a 16th replayed with a baro drifting 0.5 m/s and
with a pitot falling 1 m/s each second written into its frames: the drift pairs find both
while they last, name them in the owner's terms, raise nothing before, clear after, and the
engine failure later in the flight is still named."""

from __future__ import annotations

import math

import pytest

from tests.integration._replay_support import held_out_fold, real_data_dir

HELD_OUT = "07-30-16-39-00_1_engine_failure"  # a July flight: its pitot works
# test_redundancy_alfa's flight, held out too: the two modules share one identification
BIAS_HELD_OUT = "07-18-16-37-39_1_no_failure"
pytestmark = pytest.mark.slow  # identified on 15 ALFA flights


@pytest.fixture(scope="module")
def fold(tmp_path_factory):
    """The held-out flight and an airframe identified on the nominal parts of the other 15
    (neither this flight nor the bias module's)."""
    path, truth, doc = held_out_fold(tmp_path_factory, HELD_OUT, BIAS_HELD_OUT)
    return path, truth, doc


def test_the_airframe_holds_a_drift_pair_for_the_pitot_and_the_baro(fold):
    _, _, doc = fold
    drift = {(p["quantity"], p["first"], p["second"]) for p in doc["redundancy"]["pair"]
             if p.get("drift", 0.0) > 0}  # fmt: skip
    assert drift == {("airspeed", "pitot", "triangle"), ("baro altitude", "baro", "GPS")}


def test_a_baro_drift_and_a_falling_pitot_are_found_named_and_cleared(fold, tmp_path):
    from fdi_service.config import load_config
    from fdi_service.evaluation.log_faults import FaultSpec, score_flight

    path, truth, doc = fold
    specs = (FaultSpec("drift", "baro_alt", 0.5), FaultSpec("drift", "airspeed", -1.0))
    rows = score_flight(0, path, truth, doc, load_config(), specs, 12.0, tmp_path)
    for row in rows:  # from half-way to the engine failure (58 s) for 12 s
        assert not row["false_alarm"], row
        assert row["found_during_fault"] and row["named_during_fault"], row
        assert 5.0 < row["delay_s"] < 12.0, row  # slow: after the 3-5 s windows (docs)
        assert row["cleared_in_5s"], row
        assert row["failure_found_5s"], row  # the engine failure after it is still named


def test_a_baro_step_of_3_m_is_found_named_and_cleared(fold, tmp_path):
    """The baro / GPS pair's relation carries the throttle (the slipstream's pressure at the
    baro): without that term its nominal tail stood at 38 spreads and a 3 m step went unseen
    (docs/sensor-faults-on-real-flights.md, the baro reads the throttle)."""
    from fdi_service.config import load_config
    from fdi_service.evaluation.log_faults import FaultSpec, score_flight

    path, truth, doc = fold
    baro = next(p for p in doc["redundancy"]["pair"] if p["quantity"] == "baro altitude")
    assert baro["cross_signals"] == ["output:throttle"]
    assert -0.012 < baro["cross"][0] < -0.004  # m per us: the study's -0.51 m per 100 us pooled
    (row,) = score_flight(0, path, truth, doc, load_config(), (FaultSpec("bias", "baro_alt", 3.0),),
                          10.0, tmp_path)  # fmt: skip
    assert not row["false_alarm"], row
    assert row["detected_in_5s"] and row["named_right"], row
    assert row["cleared_in_5s"] and row["failure_found_5s"], row


def test_a_gyro_bias_after_the_engine_failure_is_named_beside_it(fold, tmp_path):
    """IMU 1's roll rate 0.05 rad/s off from 3 s after the engine failure, to the end of the
    log: two IMUs measure the same body rates in the glide too, so the unit is named beside
    the throttle, and nothing else is (the pitot and baro relations do not hold in the glide)."""
    from fdi_service.config import load_config, with_airframe
    from fdi_service.evaluation.log_faults import LogFault, write_fault
    from fdi_service.identification.airframe_file import to_toml
    from fdi_service.replay import replay_log

    path, truth, doc = fold
    start = truth["failure_start_s"] + 3.0
    faulty = tmp_path / path.name
    write_fault(path, faulty, LogFault("gyro_p", "RAW_IMU", "bias", 0.05, start))
    airframe = tmp_path / "fold.toml"
    airframe.write_text(to_toml(doc))
    events = replay_log(faulty, with_airframe(load_config(), str(airframe))).report["events"]
    named = [(e["channel"], e["time_s"]) for e in events if e["type"] == "isolated"]
    assert [channel for channel, _ in named] == ["throttle", "gyro p, IMU 1"], named
    assert start < named[1][1] < start + 2.0


# 09-11-17-27 is the roughest baro of the shared flights (its baro / GPS difference wanders
# 1.5 m in 10 s); held out with seven others, the airframe is identified on the other nine
ROUGH_FOLD = (
    "09-11-17-27-13_2_both_ailerons_failure",
    "07-18-15-53-31_1_engine_failure",
    "07-18-16-37-39_1_no_failure",
    "07-30-16-39-00_1_engine_failure",
    "09-11-11-56-30_engine_failure",
    "09-11-14-16-55_no_failure",
    "10-05-15-52-12_1_no_failure",
    "10-18-11-04-35_engine_failure_with_emr_traj",
)


def test_a_flight_rougher_than_the_nine_identified_raises_no_drift_alarm(tmp_path_factory):
    """With the drift pair's spread pooled over the nine flights its CUSUM summed that nominal
    wander up to 8.7 thresholds before the ailerons failed (`score --leave-out 8 --seed 1`);
    with the flights' mean spread plus one standard deviation nothing is raised before the
    failure at 65.8 s, which is found and named."""
    from tests.integration._replay_support import fold_replay

    path, truth, doc = held_out_fold(tmp_path_factory, *ROUGH_FOLD)
    before, named = fold_replay(tmp_path_factory, doc, path, truth)
    assert before == []
    assert named[:2] == ["aileron_left", "aileron_right"], named


def test_a_baro_drift_that_lasts_is_found_where_an_unbounded_spread_kept_up_with_it(
    tmp_path, monkeypatch
):
    """10-18-11-03 with the baro drifting 0.5 m/s from 52.1 s to its end, the bundled airframe's
    redundancy pairs run over it alone. A drift pair's running spread free to widen with every
    square (unclipped, the cap lifted) rose with the departure (1.0 to 11 m by the failure at
    104.2 s) and nothing was found. Either bound finds the baro before the failure: the cap at
    DRIFT_SPREAD_CAP nominal sigmas, or the baro drift pair's spread following as a step pair's
    (clipped, and only while its CUSUM holds nothing), which the airframe runs with both."""
    from fdi_service.airframes import load_airframe
    from fdi_service.estimation import redundancy
    from fdi_service.evaluation.log_faults import LogFault, write_fault
    from fdi_service.identification.identify import LogSpec, read_inputs
    from fdi_service.identification.redundancy import run_on_flight
    from fdi_service.identification.servo_map import parse_servo_map

    src = real_data_dir() / "alfa" / "carbonZ_2018-10-18-11-03-57_engine_failure_with_emr_traj.tlog"
    if not src.is_file():
        pytest.skip(f"ALFA flights not in {src.parent}")
    faulty = tmp_path / "drifting.tlog"
    write_fault(src, faulty, LogFault("baro_alt", "baro", "drift", 0.5, 52.1, None))
    servos = parse_servo_map("2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right")
    flight = read_inputs([LogSpec(faulty, ())], servos, 0.1).flights[0]
    flight.use[:] = True  # the whole log, the failure's part too: no monitor stops the pairs here
    model = load_airframe("carbonz").redundancy

    def first_named() -> float:
        findings = run_on_flight(model, flight)["findings"]
        named = [(t, f.name, f.test) for t, f in findings if f.kind == "isolated"]
        assert not named or named[0][1:] == ("baro altitude", "drift"), named
        return named[0][0] if named else math.inf

    assert 60.0 < first_named() < 104.2  # both bounds
    with monkeypatch.context() as unclipped:
        unclipped.setattr(redundancy, "_steady_drift", lambda pair: False)
        assert 60.0 < first_named() < 104.2  # the cap alone (72.7 s when written)
        unclipped.setattr(redundancy, "DRIFT_SPREAD_CAP", float("inf"))
        assert first_named() > 104.2  # neither
    monkeypatch.setattr(redundancy, "DRIFT_SPREAD_CAP", float("inf"))
    assert 60.0 < first_named() < 104.2  # the clipped spread alone
