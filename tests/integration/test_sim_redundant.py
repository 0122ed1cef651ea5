"""Redundant units on the 6-DOF simulator, end to end: an airframe identified from a nominal
envelope flight with the units an ArduPlane streams (sim-bridge run --redundant-units) finds
the pairs (each gyro axis IMU 2 against IMU 1, the baro against the GPS, the attitude estimates),
names a q bias on IMU 1 "gyro q, IMU 1", noise on the attitude estimate "pitch (ATTITUDE)" and a
baro bias "baro altitude", through real pymavlink frames in a .tlog, and raises nothing on a
fault-free flight."""

from __future__ import annotations

import tomllib

import pytest

from tests.integration._replay_support import (
    fly_envelope,
    identified_from,
    replayed_events,
    shared_envelope,
)

ONSET = 60.0
pytestmark = pytest.mark.slow  # a 600 s envelope flight identified, then four flights


def fly(folder, name, seed, *extra, duration="100"):
    return fly_envelope(folder, name, seed, "--redundant-units", *extra, duration=duration)


@pytest.fixture(scope="module")
def airframe(tmp_path_factory):
    """Identified from the nominal flight, flown once a run: test_sim_response identifies from
    it too, without its redundant units (tests/_shared.py)."""
    folder = tmp_path_factory.mktemp("redundant")
    nominal = shared_envelope(tmp_path_factory, "nominal", 1, "--redundant-units", duration="600")
    return folder, identified_from(nominal, folder)


def events_of(folder, airframe, tlog):
    return replayed_events(airframe, tlog)


def test_identify_finds_the_pairs_of_the_redundant_units(airframe):
    _, sim = airframe
    doc = tomllib.loads(sim.read_text())
    pairs = {(p["quantity"], p["first"], p["second"]) for p in doc["redundancy"]["pair"]}
    for axis in "pqr":
        assert (f"gyro {axis}", "IMU 2", "IMU 1") in pairs
    assert ("baro altitude", "baro", "GPS") in pairs
    assert {("roll", "ATTITUDE", "AHRS2"), ("pitch", "ATTITUDE", "AHRS2")} <= pairs
    assert not any("second IMU" in m for m in doc["redundancy"].get("missing", []))


@pytest.fixture(scope="module")
def q_bias(airframe):
    folder, _ = airframe
    return fly(folder, "q_bias", 11, "--fault", f"bias:q:0.05@{ONSET:g}-")


def test_a_q_bias_on_imu_1_is_named_that_gyro_of_that_imu(airframe, q_bias):
    folder, sim = airframe
    events = events_of(folder, sim, q_bias)
    alarms = [e for e in events if e["type"] in ("detected", "isolated")]
    assert alarms and ONSET <= alarms[0]["time_s"] <= ONSET + 2.0, events
    isolated = next(e for e in events if e["type"] == "isolated")
    assert (isolated["fault_class"], isolated["channel"]) == ("sensor", "gyro q, IMU 1"), events
    assert isolated["time_s"] <= ONSET + 5.0
    # a bias gives neither unit away by its own readings: the report says what chose the unit
    assert "; the unit named by the attitude kinematics;" in isolated["detail"], isolated


def test_the_q_bias_streamed_ten_times_faster_is_found_as_in_the_replay(airframe, q_bias):
    """The monitor the daemon runs, fed the flight's frames as a simulator run at 10x sends
    them (2 ms of arrival jitter, 20 ms of the flight's time): the same steps raise the same
    events as the log's replay, its grid placing the frames on the autopilot's stamps."""
    import numpy as np

    from fdi_service.airframes import load_airframe
    from fdi_service.command_monitor import CommandMonitor
    from fdi_service.ingest.readers import READERS

    folder, sim = airframe
    replayed = [(e["type"], e["channel"], e["step"]) for e in events_of(folder, sim, q_bias)]
    monitor = CommandMonitor(load_airframe(str(sim)))
    jitter = np.random.default_rng(5)
    steps = []
    first = None
    for stamp, msg, _ in READERS["tlog"](q_bias, monitor, {}):
        first = stamp if first is None else first
        steps += monitor.feed(msg, 1000.0 + (stamp - first) / 10.0 + jitter.uniform(0, 0.002))
    steps += monitor.flush()
    live = [(str(e.type), e.channel, s.step.step) for s in steps for e in s.step.events]
    assert monitor.stats()["stream_pace"] == pytest.approx(10.0, rel=0.01)
    assert [e[:2] for e in live] == [e[:2] for e in replayed] and replayed
    # the grid's steps may start a step apart (its first message placed by its arrival); the
    # events' steps are the replay's, from the same one
    shift = live[0][2] - replayed[0][2]
    assert abs(shift) <= 1
    assert [e[2] - shift for e in live] == [e[2] for e in replayed]


@pytest.mark.parametrize(
    ("fault", "seed", "named"),
    [("noise:theta:10", 12, "pitch (ATTITUDE)"), ("bias:h:3", 13, "baro altitude")],
)
def test_theta_noise_and_a_baro_bias_are_named_their_unit(airframe, fault, seed, named):
    """Theta noise of std 0.05 rad (10 x the attitude's 0.005 rad) on ATTITUDE, and 3 m on the
    baro: each disagrees with its other unit (AHRS2, the GPS altitude)."""
    folder, sim = airframe
    flight = fly(folder, fault.split(":")[1], seed, "--fault", f"{fault}@{ONSET:g}-")
    events = events_of(folder, sim, flight)
    alarms = [e for e in events if e["type"] in ("detected", "isolated")]
    assert alarms and ONSET <= alarms[0]["time_s"] <= ONSET + 5.0, events
    isolated = next(e for e in events if e["type"] == "isolated")
    assert (isolated["fault_class"], isolated["channel"]) == ("sensor", named), events


def test_a_fault_free_redundant_flight_raises_nothing(airframe):
    folder, sim = airframe
    assert events_of(folder, sim, fly(folder, "quiet", 15)) == []


def test_the_highres_imu_repeating_imu_1_is_reported_a_copy_and_not_paired(airframe):
    """The simulator's HIGHRES_IMU carries IMU 1's p, q, r (RAW_IMU, rounded to mrad/s): one
    IMU sent twice, which identify says with its size and does not test as a third unit."""
    _, sim = airframe
    doc = tomllib.loads(sim.read_text())
    missing = doc["redundancy"].get("missing", [])
    copy = [m for m in missing if m.startswith("HIGHRES_IMU repeats IMU 1 (gyros differ by")]
    assert copy and copy[0].endswith("one IMU sent twice, not a second unit; not tested"), missing
    assert any("no third IMU" in m for m in missing), missing
    units = {u for p in doc["redundancy"]["pair"] for u in (p["first"], p["second"])}
    assert "HIGHRES_IMU" not in units
