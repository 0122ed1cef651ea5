"""Every gyro unit a log holds is a unit of the redundancy tests: HIGHRES_IMU is paired with the
numbered IMUs when it is a unit of its own (and a bias on it is named "gyro q, HIGHRES_IMU"),
and reported, not paired, when it repeats one of them (as ArduPilot's and PX4's HIGHRES_IMU
repeat the IMU they fly on)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.estimation.redundancy import (
    GYRO_UNITS,
    UNIT_SIGNALS,
    imu_signal,
    stamp_signal,
)
from fdi_service.identification.command_path import FlightArrays
from fdi_service.identification.redundancy import fit_redundancy, gyro_copies, run_on_flight
from fdi_service.identification.signals import parse_source
from tests.unit.test_redundancy import DT, _changed, _flight


def _with_highres(flight: FlightArrays, seed: int, copy: bool) -> FlightArrays:
    """The flight with a HIGHRES_IMU stamped as IMU 1: IMU 1 itself before its mrad/s rounding
    (``copy``), or a unit of its own (its own noise of 6 mrad/s, and offset)."""
    rng = np.random.default_rng(1000 + seed)
    steps = len(flight.time_s)
    extra = {}
    for axis in "pqr":
        imu1 = flight.signals[f"imu1_{axis}"]
        if copy:
            extra[f"himu_{axis}"] = imu1 + rng.uniform(-0.0005, 0.0005, steps)
        else:
            extra[f"himu_{axis}"] = imu1 - 0.004 + 0.006 * rng.standard_normal(steps)
    extra["himu_ms"] = flight.signals["imu1_ms"].copy()
    changed = _changed(flight, **extra)
    fresh = {**changed.fresh, **{n: np.ones(steps, dtype=bool) for n in extra}}
    return FlightArrays(changed.name, changed.time_s, changed.signals, {}, fresh, changed.use)


def _events(model, flight):
    return [(round(t, 1), f.kind, f.name) for t, f in run_on_flight(model, flight)["findings"]]


@pytest.fixture(scope="module")
def independent():
    flights = [_with_highres(_flight(s), s, copy=False) for s in range(12)]
    return fit_redundancy(flights, DT)


def test_every_gyro_unit_has_its_signals_and_stamp():
    for unit in GYRO_UNITS:
        for axis in "pqr":
            name = imu_signal(unit, axis)
            assert name in UNIT_SIGNALS and stamp_signal(name) in UNIT_SIGNALS
    assert imu_signal("HIGHRES_IMU", "q") == "himu_q"
    assert UNIT_SIGNALS["himu_q"] == ("HIGHRES_IMU.ygyro",)
    with pytest.raises(ValueError, match="no gyro signal for unit 'IMU 4'"):
        imu_signal("IMU 4", "q")


def test_a_source_names_its_instance():
    assert parse_source("IMU[1].GyrY").message == "IMU"
    assert parse_source("IMU[1].GyrY").instance == 1
    assert parse_source("IMU.GyrY").instance == 0
    assert parse_source("IMU[2].TimeUS*0.001").scale == pytest.approx(0.001)
    for bad in ("IMU[x].GyrY", "IMU[].GyrY", "[1].GyrY"):
        with pytest.raises(ValueError, match="an instance is written"):
            parse_source(bad)


def test_an_independent_highres_imu_is_paired_with_each_imu(independent):
    model, report = independent
    labels = {p.label for p in model.pairs}
    for axis in "pqr":
        assert f"gyro {axis}: HIGHRES_IMU / IMU 1" in labels
        assert f"gyro {axis}: HIGHRES_IMU / IMU 2" in labels
    q = next(p for p in model.pairs if p.label == "gyro q: HIGHRES_IMU / IMU 1")
    assert q.scale == pytest.approx(1.0, abs=0.02)
    assert q.offset == pytest.approx(-0.004, abs=0.002)
    assert not any("third IMU" in m for m in model.missing)
    assert any(m.startswith("HIGHRES_IMU is a gyro unit of its own beside IMU 1") for m in
               report["missing"])  # fmt: skip


def test_a_q_bias_on_the_highres_imu_is_named_that_unit_and_cleared(independent):
    model, _ = independent
    flight = _with_highres(_flight(8), 8, copy=False)
    on = (flight.time_s >= 60.0) & (flight.time_s < 80.0)
    biased = _changed(flight, himu_q=flight.signals["himu_q"] + 0.05 * on)
    events = _events(model, biased)
    detected = [e for e in events if e[1] == "detected"]
    assert detected and 60.0 <= detected[0][0] <= 62.0, events
    isolated = [e for e in events if e[1] == "isolated"]
    assert isolated and isolated[0][2] == "gyro q, HIGHRES_IMU", events
    cleared = [e for e in events if e[1] == "cleared"]
    assert cleared and cleared[0][2] == "gyro q, HIGHRES_IMU" and 80.0 < cleared[0][0] <= 85.0


def test_a_bias_on_imu_2_is_still_named_imu_2_beside_the_highres_imu(independent):
    model, _ = independent
    flight = _with_highres(_flight(9), 9, copy=False)
    on = flight.time_s >= 60.0
    isolated = [e for e in _events(model, _changed(flight, imu2_q=flight.signals["imu2_q"]
                                                   + 0.05 * on)) if e[1] == "isolated"]  # fmt: skip
    assert isolated and isolated[0][2] == "gyro q, IMU 2"


def test_a_highres_imu_that_vanishes_is_a_dropout(independent):
    model, _ = independent
    flight = _with_highres(_flight(11), 11, copy=False)
    gone = flight.time_s >= 50.0
    vanished = {f"himu_{a}": np.where(gone, math.nan, flight.signals[f"himu_{a}"]) for a in "pqr"}
    assert _events(model, _changed(flight, **vanished)) == []
    assert _events(model, flight) == []


def test_a_highres_imu_repeating_imu_1_is_reported_a_copy_and_not_paired():
    flights = [_with_highres(_flight(s), s, copy=True) for s in range(3)]
    copied, lines = gyro_copies(flights)
    assert copied == {"HIGHRES_IMU": "IMU 1"}
    assert lines and lines[0].startswith("HIGHRES_IMU repeats IMU 1 (gyros differ by 0.29 mrad/s")
    model, report = fit_redundancy(flights, DT)
    assert not any("HIGHRES_IMU" in (p.first, p.second) for p in model.pairs)
    assert {"gyro p", "gyro q", "gyro r"} <= {p.quantity for p in model.pairs}
    assert any("third IMU" in m for m in report["missing"])  # a copy is not a third unit
    assert lines[0] in report["missing"]


def test_two_imus_that_disagree_by_their_noise_are_not_copies():
    """IMU 2 differs from IMU 1 by its own noise (5 mrad/s against a q spread of about 70
    mrad/s, as ALFA's two IMUs do): two units, not one sent twice."""
    copied, lines = gyro_copies([_flight(s) for s in range(3)])
    assert copied == {} and lines == []


def test_one_imu_and_its_copy_is_no_second_imu():
    flights = []
    for s in range(2):
        flight = _with_highres(_flight(s), s, copy=True)
        kept = {n: v for n, v in flight.signals.items() if not n.startswith("imu2")}
        fresh = {n: v for n, v in flight.fresh.items() if n in kept}
        flights.append(FlightArrays(flight.name, flight.time_s, kept, {}, fresh, flight.use))
    model, report = fit_redundancy(flights, DT)
    assert not any(p.quantity.startswith("gyro") for p in model.pairs)
    assert report["missing"][0] == "no second IMU: the gyros are not tested against each other"
    assert any(m.startswith("HIGHRES_IMU repeats IMU 1") for m in report["missing"])


def test_a_miscalibrated_highres_imu_is_reported_with_its_size():
    flights = [_with_highres(_flight(s), s, copy=False) for s in range(3)]
    bad = _with_highres(_flight(5, "bad-highres"), 5, copy=False)
    flights.append(_changed(bad, himu_r=1.3 * bad.signals["himu_r"]))
    _, report = fit_redundancy(flights, DT)
    assert any(d.startswith("bad-highres: gyro r, HIGHRES_IMU reads 1.3") for d in
               report["disagreements"]), report["disagreements"]  # fmt: skip
