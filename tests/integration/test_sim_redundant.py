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


def test_a_q_bias_on_imu_1_is_named_that_gyro_of_that_imu(airframe):
    folder, sim = airframe
    events = events_of(folder, sim, fly(folder, "q_bias", 11, "--fault", f"bias:q:0.05@{ONSET:g}-"))
    alarms = [e for e in events if e["type"] in ("detected", "isolated")]
    assert alarms and ONSET <= alarms[0]["time_s"] <= ONSET + 2.0, events
    isolated = next(e for e in events if e["type"] == "isolated")
    assert (isolated["fault_class"], isolated["channel"]) == ("sensor", "gyro q, IMU 1"), events
    assert isolated["time_s"] <= ONSET + 5.0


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
