"""The aircraft-response test on the 6-DOF simulator, where the truth is known: identified from
a nominal envelope flight, it finds what the command path cannot see, a failure after the
servo output (an engine loss while the ESC follows the throttle), and a gyro bias, and names
each (actuator throttle, sensor p), and clears a bias that goes away; a fault-free flight
raises nothing."""

from __future__ import annotations

import pytest

from tests.integration._replay_support import (
    fly_envelope,
    identified_from,
    replayed_events,
    shared_envelope,
    without_redundant_units,
)

ONSET = 60.0  # the decisions and delays of an onset at 100 s (measured), 40 s less flown
pytestmark = pytest.mark.slow  # a 600 s envelope flight identified, then four flights


def fly(folder, name, seed, *extra, duration="85"):
    return fly_envelope(folder, name, seed, *extra, duration=duration)


@pytest.fixture(scope="module")
def airframe(tmp_path_factory):
    """Identified from ``fly(folder, "nominal", 1, duration="600")``: the same bytes, made from
    test_sim_redundant's flight of that seed, which is flown once a run (tests/_shared.py), by
    leaving out its redundant units (checked below)."""
    folder = tmp_path_factory.mktemp("response")
    units = shared_envelope(tmp_path_factory, "nominal", 1, "--redundant-units", duration="600")
    return folder, identified_from(without_redundant_units(units, folder / "nominal.tlog"))


def test_a_flight_without_its_redundant_units_is_the_flight_flown_without_them(tmp_path):
    """What the airframe above is identified from: the simulator's flight with its redundant
    units, less their messages and numbered again, is byte for byte its flight without them
    (the units read from random streams of their own; here 30 s of the same seed)."""
    plain = fly(tmp_path, "plain", 1, duration="30")
    units = fly(tmp_path, "units", 1, "--redundant-units", duration="30")
    derived = without_redundant_units(units, tmp_path / "derived.tlog")
    assert units.stat().st_size > derived.stat().st_size  # the units' messages were there
    assert derived.read_bytes() == plain.read_bytes()


def events_of(folder, airframe, tlog):
    return replayed_events(airframe, tlog)


def first(events, kind):
    return next((e for e in events if e["type"] == kind), None)


def test_an_engine_lost_after_the_servo_is_found_and_named(airframe):
    folder, sim = airframe
    fault = ["--fault", f"hardover:throttle:0@{ONSET:g}-", "--fault-site", "actuator"]
    events = events_of(folder, sim, fly(folder, "engine", 11, *fault))
    detected, isolated = first(events, "detected"), first(events, "isolated")
    assert detected is not None and ONSET <= detected["time_s"] <= ONSET + 5.0, events
    assert (isolated["fault_class"], isolated["channel"]) == ("actuator", "throttle")
    assert "response test" in isolated["detail"]


def test_a_roll_rate_gyro_bias_is_found_and_named_a_sensor_fault(airframe):
    folder, sim = airframe
    events = events_of(folder, sim, fly(folder, "gyro", 12, "--fault", f"bias:p:0.08@{ONSET:g}-"))
    detected, isolated = first(events, "detected"), first(events, "isolated")
    assert detected is not None and ONSET <= detected["time_s"] <= ONSET + 5.0, events
    assert (isolated["fault_class"], isolated["channel"]) == ("sensor", "p")
    assert isolated["time_s"] > detected["time_s"]  # detect, then decide (the GLR's window)


def test_a_fault_free_flight_raises_nothing(airframe):
    folder, sim = airframe
    assert events_of(folder, sim, fly(folder, "quiet", 15, duration="125")) == []


def test_a_pitch_gyro_bias_is_held_while_there_and_cleared_once_gone(airframe):
    """The RKF goes on after the sensor fault and the monitor stays on watch: a q bias from 60
    to 120 s is named q, stays named while it lasts (the response filter follows it, so its own
    innovation test falls quiet; the GLR still finds it) and clears within 5 s of its end. Named
    within 15 s (12.6 s here, under 5 s before the thresholds took in the standard error of the
    tails' shape, fitted from the 30 blocks of one 600 s flight; with the redundant units the
    gyro pair names a 0.05 rad/s bias within 1 s, test_sim_redundant)."""
    folder, sim = airframe
    flight = fly(folder, "gyro_q", 47, "--fault", "bias:q:0.1@60-120", duration="140")
    events = events_of(folder, sim, flight)
    isolated, cleared = first(events, "isolated"), first(events, "cleared")
    assert isolated is not None and (isolated["fault_class"], isolated["channel"]) == (
        "sensor",
        "q",
    ), events
    assert 60.0 <= isolated["time_s"] <= 75.0, events
    assert "eq. 22 over" in isolated["detail"]  # the RKF and AKF ran from the detection
    assert cleared is not None and 120.0 <= cleared["time_s"] <= 125.0, events
