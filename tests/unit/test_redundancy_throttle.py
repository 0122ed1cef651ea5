"""The baro / GPS relation with the throttle term: a baro inside the fuselage reads the static
pressure the propeller's slipstream makes there, so the difference moves with the throttle
output. The fit finds the term beside the scale, holds it (never learnt in flight), leaves it
out where a flight lacks the output, and an airframe file may name only its own outputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fdi_service.config import ConfigError
from fdi_service.estimation.redundancy import (
    SEA_LEVEL_PA,
    RedundancyDetector,
    baro_altitude,
    output_channel,
    output_signal,
)
from fdi_service.identification.airframe_file import load_identified
from fdi_service.identification.redundancy import (
    candidates,
    fit_pair,
    with_cross_signals_present,
)
from tests.unit.test_redundancy import DT, _flight

THROTTLE = output_signal("throttle")
PER_US = -0.008  # m of baro altitude per us of throttle (ALFA's Carbon Z: -0.0085 fitted)


def _throttled(seed: int, per_us: float = PER_US) -> object:
    """A synthetic flight whose throttle output wanders over 1100-1900 us, held between its
    3 Hz samples, and whose baro reads ``per_us`` m per us of it."""
    flight = _flight(seed)
    rng = np.random.default_rng(100 + seed)
    steps = len(flight.time_s)
    held = np.repeat(rng.uniform(1100.0, 1900.0, steps // 30 + 1), 30)[:steps]
    throttle = np.round(np.repeat(held[::3], 3)[:steps])
    height = baro_altitude(flight.signals["baro_pa"]) + per_us * (throttle - 1500.0)
    pressure = SEA_LEVEL_PA * np.power(1.0 - height / 44330.77, 1.0 / 0.190263)
    return replace(
        flight,
        signals={**flight.signals, "baro_pa": pressure},
        outputs={"throttle": throttle},
    )


def _baro_step() -> object:
    return next(c for c in candidates() if c.quantity == "baro altitude" and not c.drift)


def test_output_signals_name_their_channel():
    assert THROTTLE == "output:throttle"
    assert output_channel(THROTTLE) == "throttle"
    assert output_channel("imu1_q") is None


def test_the_fit_finds_the_throttle_term_beside_the_scale():
    flights = [_throttled(s) for s in range(4)]
    fitted, disagreements = fit_pair(_baro_step(), flights, DT)
    assert not disagreements
    assert fitted["cross"][0] == pytest.approx(PER_US, rel=0.05)
    # the scale is the one the same flights give without the slipstream (both fits share the
    # GPS altitude's noise in the regressor, which shrinks it alike)
    plain = replace(_baro_step(), cross_signals=())
    alike = fit_pair(plain, [_flight(s) for s in range(4)], DT)[0]["scale"]
    assert fitted["scale"] == pytest.approx(alike, abs=0.02)
    assert fitted["coupling_sd"] == 0.0  # held in flight: not learnt again
    # the spread left is the two altitudes' noise (0.5 m each), not the throttle's 3 m swing
    assert fitted["sigma"] < 0.8
    assert fit_pair(plain, flights, DT)[0]["sigma"] > 1.5


def test_a_flight_without_the_output_leaves_the_term_out():
    with_output = [_throttled(s) for s in range(3)]
    without = replace(_throttled(3), outputs={})
    kept = with_cross_signals_present(_baro_step(), with_output)
    assert kept.cross_signals == (THROTTLE,)
    dropped = with_cross_signals_present(_baro_step(), [*with_output, without])
    assert dropped.cross_signals == ()
    fitted, _ = fit_pair(dropped, [*with_output, without], DT)
    assert fitted["cross"] == () and np.isfinite(fitted["offset"])


def _pressure(height: float) -> float:
    return SEA_LEVEL_PA * (1.0 - height / 44330.77) ** (1.0 / 0.190263)


def _peaks_through_a_throttle_step(cross: float, given: bool = True) -> list[float]:
    """The baro / GPS pair's statistic at each step while the throttle goes from 1300 to
    1800 us at step 20 and the baro reads PER_US m per us of it, the GPS altitude steady."""
    from fdi_service.estimation.redundancy import RedundancyModel, RedundantPair

    pair = RedundantPair("baro altitude", "baro", "GPS", "baro_altitude", "gps_alt", 1.0, 0.0,
                         0, 0.5, (1,), (1.0,), 1e9, 100.0, single=True, sample_on="second",
                         cross_signals=(THROTTLE,), cross=(cross,))  # fmt: skip
    model = RedundancyModel(dt=DT, pairs=(pair,), startup_steps=5, min_startup_samples=3)
    assert model.output_signals == (THROTTLE,)
    detector, peaks = RedundancyDetector(model), []
    rng = np.random.default_rng(3)
    for k in range(40):
        throttle = 1300.0 if k < 20 else 1800.0
        height = 100.0 + PER_US * throttle + 0.05 * rng.standard_normal()
        signals = {"baro_pa": _pressure(height), "gps_alt": 100.0}
        if given:
            signals[THROTTLE] = throttle
        detector.step(signals, {"baro_pa": True, "gps_alt": True})
        peaks.append(detector.peaks()[0])
    return peaks


def test_the_detector_takes_the_throttle_out_of_the_difference():
    with_term = _peaks_through_a_throttle_step(PER_US)
    without = _peaks_through_a_throttle_step(0.0)
    assert max(with_term[20:]) < 1.0  # the 4 m the slipstream moves the baro is explained
    assert max(without[20:]) > 40.0  # 8 spreads: a fault but for the term
    # a stream without servo outputs: the relation cannot be formed, so the pair tests nothing
    assert max(_peaks_through_a_throttle_step(PER_US, given=False)) == 0.0


def test_an_airframe_may_name_only_its_own_outputs(tmp_path):
    import tomllib
    from pathlib import Path

    bundled = Path(__file__).parents[2] / "fdi_service" / "airframes" / "carbonz.toml"
    doc = tomllib.loads(bundled.read_text())
    baro = [p for p in doc["redundancy"]["pair"] if p["quantity"] == "baro altitude"]
    assert baro and all(p["cross_signals"] == [THROTTLE] for p in baro)
    load_identified(doc, "carbonz")  # the bundled file loads
    baro[0]["cross_signals"] = ["output:flaps"]
    with pytest.raises(ConfigError, match="output:flaps"):
        load_identified(doc, "edited")


KNEE = 1400.0  # us: below it the synthetic slipstream is nil


def _kneed(seed: int) -> object:
    """As :func:`_throttled`, the baro reading the throttle only above KNEE."""
    flight = _throttled(seed, per_us=0.0)
    throttle = flight.outputs["throttle"]
    height = baro_altitude(flight.signals["baro_pa"]) + PER_US * np.maximum(throttle - KNEE, 0)
    pressure = SEA_LEVEL_PA * np.power(1.0 - height / 44330.77, 1.0 / 0.190263)
    return replace(flight, signals={**flight.signals, "baro_pa": pressure})


def test_the_fit_finds_the_knee_below_which_the_slipstream_is_nil():
    fitted, _ = fit_pair(_baro_step(), [_kneed(s) for s in range(4)], DT)
    (floor,) = fitted["cross_floors"]
    assert floor == pytest.approx(KNEE, abs=45.0)  # the quantiles tried are 40 us apart here
    assert fitted["cross"][0] == pytest.approx(PER_US, rel=0.1)
    through = fit_pair(_baro_step(), [_throttled(s) for s in range(4)], DT)[0]
    assert through["cross_floors"][0] < 1200.0  # a term through idle keeps (about) no floor
    assert through["cross"][0] == pytest.approx(PER_US, rel=0.05)


def test_the_detector_reads_the_throttle_at_least_at_its_floor():
    from fdi_service.estimation.redundancy import RedundantPair

    pair = RedundantPair("baro altitude", "baro", "GPS", "baro_altitude", "gps_alt", 1.0, 0.0,
                         0, 0.5, (1,), (1.0,), 1e9, 100.0, cross_signals=(THROTTLE,),
                         cross=(PER_US,), cross_floors=(KNEE,))  # fmt: skip
    assert pair.cross_values({THROTTLE: 1100.0}) == (KNEE,)  # an engine cut: the knee's term
    assert pair.cross_values({THROTTLE: 1700.0}) == (1700.0,)
    assert np.isnan(pair.cross_values({})[0])  # absent stays absent
    with pytest.raises(ValueError, match="2 cross floors for 1 cross signals"):
        replace(pair, cross_floors=(KNEE, KNEE))


def test_an_airframe_file_carries_the_floors_and_says_a_wrong_count():
    import tomllib
    from pathlib import Path

    bundled = Path(__file__).parents[2] / "fdi_service" / "airframes" / "carbonz.toml"
    doc = tomllib.loads(bundled.read_text())
    loaded = load_identified(doc, "carbonz").redundancy
    baro = [p for p in loaded.pairs if p.quantity == "baro altitude"]
    assert baro and all(p.cross_floors[0] > 1100.0 for p in baro)  # ALFA's: above idle
    gyro = [p for p in loaded.pairs if p.quantity.startswith("gyro")]
    assert gyro and all(not any(f > -np.inf for f in p.cross_floors) for p in gyro)
    table = next(p for p in doc["redundancy"]["pair"] if p["quantity"] == "baro altitude")
    del table["cross_floors"]  # a file from before the floors: none
    assert next(p for p in load_identified(doc, "old").redundancy.pairs
                if p.quantity == "baro altitude").cross_floors == ()  # fmt: skip
    table["cross_floors"] = [1300.0, 1400.0]
    with pytest.raises(ConfigError, match="cross_floors"):
        load_identified(doc, "edited")
