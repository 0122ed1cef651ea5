"""Find the redundant measurements a log holds and fit what each pair needs (scale, offset, lag).

The candidates are every pair of units of one quantity the autopilot may stream (the IMUs'
gyros axis by axis; the pitot's airspeed, its pressure and the airspeed triangle; the baro and
GPS altitudes; the attitude estimates ATTITUDE and AHRS2, see
:data:`fdi_service.estimation.redundancy.UNIT_SIGNALS`). A pair is fitted
where both units are present and moving in flight. A unit that does not move while its partner
does (a pitot reading 0 while the triangle says 18 m/s), or whose scale is far from its
partner's on one flight (a miscalibrated IMU), is reported with its size and left out of the
fit; a unit that no log holds is reported by name ("no IMU 3").

A gyro pair relates one IMU's axis to the other IMU's whole rate vector: its own axis (the
scale) and the other two (the cross-axis coupling of two units not mounted exactly alike, a per
cent or two on ALFA's Carbon Z), fitted jointly by least squares. Without the cross terms a
fast roll shows on the yaw-rate pair as a disagreement. The baro / GPS pairs relate the baro to
the GPS altitude and the throttle output (the slipstream's static pressure at the baro), where
every flight of the pair holds that output; fitted the same way, never learnt in flight.

The test's spreads are measured by running the online detector itself over the nominal data
(its running baseline and sigma included), so what is fitted is what flies.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from fdi_service.estimation.chisquare import norm
from fdi_service.estimation.redundancy import (
    ATTITUDE_ANGLES,
    BARO_QUANTITY,
    GYRO_AXES,
    GYRO_UNITS,
    HIGHRES_UNITS,
    PITOT_PRESSURE,
    QUIET_SHARE,
    ROUGHNESS_GAP_STEPS,
    UNIT_SIGNALS,
    RedundancyDetector,
    RedundancyModel,
    RedundantPair,
    _cusum_step,
    _PairState,
    _sampled,
    gyro_quantity,
    imu_signal,
    low_passed,
    measurement,
    output_channel,
    output_signal,
    quiet_sample,
    sensor_name,
    threshold_for_rate,
)
from fdi_service.identification.command_path import FlightArrays, step_rows
from fdi_service.identification.thresholds import SHAPE_SE_MARGIN

if TYPE_CHECKING:
    from fdi_service.identification.thresholds import TailFit

WINDOWS = (1, 3, 10, 30)  # steps of the step test's windows
MAX_LAG = 3  # steps of lag tried between two units
# The gains a step tried for a smoothed pair's low-pass of its second unit, with each lag. The
# airspeed an ArduPlane reports is its pitot's pressure low-passed (on ALFA a gain of 0.3 a
# 0.1-s step, no lag: the pitot against its own pressure 0.08-0.13 m/s rms a flight, against
# 0.31 m/s read as sampled, a step later)
SMOOTHING = (1.0, 0.8, 0.6, 0.5, 0.4, 0.3, 0.25, 0.2, 0.15, 0.1)
# The floors tried for a servo output's term (quantiles of its nominal values; the least is none):
# a baro reads the propeller's slipstream, which is nil at and near idle (on ALFA the term
# fitted through idle gave an engine cut's step 1.3-4.5 m larger than the baro showed)
OUTPUT_FLOOR_QUANTILES = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
RATE_PER_HOUR = 0.01  # stated false alarms per flight hour, all redundancy tests together
TAIL_QUANTILE = 0.999  # the spreads are set so that this quantile of |z| is Gaussian's
TAIL_GAUSSIAN = float(norm.isf((1.0 - TAIL_QUANTILE) / 2.0))  # that quantile of a Gaussian |z|
MIN_PRESENT = 0.5  # a unit is present in a flight when finite in this fraction of it
# A pair is tested only when fitted on this many flights with both units reading alike: a
# spread from fewer does not carry to the next day's flight (on ALFA a pitot pair fitted on one or
# two of its five pitot flights came 7 to 9 thresholds out on another; on three or four, 0.65)
MIN_PAIR_FLIGHTS = 3
COUPLING_SD_FLOOR = 0.003  # the least spread of a coupled pair's coefficients between flights
# A pair is a redundancy only where one relation holds from flight to flight: when the scale
# strays in more than a quarter of the flights whose unit reads at all (on ALFA the EKF's and the
# DCM's pitch, ATTITUDE / AHRS2, at 0.41-0.98 x from flight to flight), the pair is not tested.
MIN_AGREEING_SHARE = 0.75
# A flight whose unit reads under this part of its partner is a dead unit: the two read one
# quantity in one unit (the scale is near 1), so a scale near 0 is never a calibration
DEAD_SCALE = 0.1
# A drift pair's CUSUM allowance, in spreads of its window's departure (whose 0.999 quantile the
# window ratio sets to the Gaussian 3.29): on ALFA's 17 shared flights the sums are then positive
# in a few blocks only (largest 0.6 for the baro, 1.1 for the pitot; 3.0 for the baro at 2.75).
DRIFT_ALLOWANCE = 3.0
# The roughness pair's windows, in samples of the pitot (2.5 Hz on ALFA: 2 s and 4 s). The
# longer finds a 2 m/s noise sooner (the mean of ten squared changes spreads less); the shorter
# clears within 5 s of the noise ending (the clearing window is the first of 3 samples or more).
ROUGHNESS_WINDOWS = (5, 10)
PRESSURE_ROUGHNESS_WINDOWS = (10, 20)  # samples of the pitot's pressure (8-10 Hz on ALFA: 1-2 s)
# Estimates an autopilot may stream beside the ones tested, read only to say what they are: on
# ALFA's ArduPlane, AHRS3 is the EKF that ATTITUDE reports (roll within 1-3 mrad, pitch 0.5 mrad,
# against 0.14-0.48 and 0.05-0.12 rad of their own spread), one estimator sent twice.
REPORTED_SIGNALS: dict[str, tuple[str, ...]] = {
    "ahrs3_roll": ("AHRS3.roll",),
    "ahrs3_pitch": ("AHRS3.pitch",),
}
COPY_SHARE = 0.02  # a unit whose difference from another spreads under this part of its own
# A gyro unit is a copy of another when, on samples of one instant, their difference spreads
# under this part of the rate's own spread on every axis, or under GYRO_COPY_SD (median over the
# flights): ALFA's two IMUs (RAW_IMU, SCALED_IMU2) differ by 2.0-7.8 % per flight and axis, 3.9-12
# mrad/s; a unit sent twice differs by its rounding only (the simulator's HIGHRES_IMU from its
# RAW_IMU, whose integer mrad/s round it: 0.29 mrad/s, 0.5 % of the spread).
GYRO_COPY_SHARE = 0.01
GYRO_COPY_SD = 0.0005  # rad/s


@dataclass(frozen=True)
class Candidate:
    """A pair that may be in a log: how to tell it moves, how far its scale may stray."""

    quantity: str
    first: str
    second: str
    first_signal: str
    second_signal: str
    moving: float  # a unit whose spread in flight is under this is not moving
    scale_tolerance: float  # a flight's scale further than this from the pooled one disagrees
    start_floor: float  # the least start limit (units of the quantity)
    single: bool = False
    frozen_samples: int = 0
    min_second: float = -math.inf
    unit_of: str = ""
    scale_fit: str = "ls"  # "ls": least squares (per-flight offsets); "ratio": of the medians
    sample_on: str = "both"
    cross_signals: tuple[str, ...] = ()  # fitted beside the second unit's own value
    learns_coupling: bool = False  # the cross coefficients are learnt again in flight (gyros)
    windows: tuple[int, ...] = WINDOWS  # the test's windows (a drift pair's CUSUM reads the first)
    drift: float = 0.0  # > 0: the test is a CUSUM with this allowance (estimation.redundancy)
    roughness: bool = False  # the test is of the difference's change between samples (noise)
    smoothed: bool = False  # the second is low-passed, the gain fitted with the lag (SMOOTHING)


# A baro's reading repeats itself exactly while its driver or bus has frozen; in ALFA's nominal
# flight it repeats at most 3 samples in a row (at about 10 Hz, 14,000 samples), so 8 is stuck.
BARO_FROZEN_SAMPLES = 8
# The baro against the GPS altitude: the throttle's slipstream moves the baro's static pressure
# (on ALFA's Carbon Z -0.85 m per 100 us, fitted on the 17 nominal parts; the study
# fdi_service.evaluation.baro_throttle), a term fitted beside the GPS altitude.
BARO = {"moving": 0.5, "scale_tolerance": 0.25, "start_floor": 30.0, "single": True,
        "unit_of": "m", "sample_on": "second", "frozen_samples": BARO_FROZEN_SAMPLES,
        "cross_signals": (output_signal("throttle"),)}  # fmt: skip


def candidates() -> list[Candidate]:
    """Every pair the monitor knows how to test, in the order they are reported."""
    out = []
    for axis in GYRO_AXES:
        for i, a in enumerate(GYRO_UNITS):
            for b in GYRO_UNITS[i + 1 :]:
                out.append(
                    Candidate(gyro_quantity(axis), b, a, imu_signal(b, axis), imu_signal(a, axis),
                              moving=0.01, scale_tolerance=0.1, start_floor=0.05,
                              frozen_samples=8, unit_of="rad/s", sample_on="both",
                              cross_signals=tuple(imu_signal(a, o) for o in GYRO_AXES
                                                  if o != axis), learns_coupling=True)
                )  # fmt: skip
    speed = {"moving": 1.0, "scale_tolerance": 0.25, "start_floor": 4.0, "single": True,
             "min_second": 8.0, "unit_of": "m/s", "scale_fit": "ratio",
             "sample_on": "first"}  # fmt: skip
    out += [
        Candidate("airspeed", "pitot", "triangle", "pitot_airspeed", "triangle_airspeed",
                  frozen_samples=4, **speed),
        Candidate("airspeed", "pitot", PITOT_PRESSURE, "pitot_airspeed",
                  "pitot_pressure_airspeed", frozen_samples=4, smoothed=True, **speed),
        Candidate("airspeed", PITOT_PRESSURE, "triangle", "pitot_pressure_airspeed",
                  "triangle_airspeed", frozen_samples=12, **speed),
        Candidate(BARO_QUANTITY, "baro", "GPS", "baro_altitude", "gps_alt", **BARO),
    ]  # fmt: skip
    out += [
        Candidate(angle, "ATTITUDE", "AHRS2", f"att_{angle}", f"ahrs2_{angle}", moving=0.01,
                  scale_tolerance=0.1, start_floor=0.05, single=True, unit_of="rad")
        for angle in ATTITUDE_ANGLES
    ]  # fmt: skip
    return out + drift_candidates(speed) + roughness_candidates(speed)


def drift_candidates(speed: dict[str, Any]) -> list[Candidate]:
    """The pitot against the triangle and the baro against GPS once more, tested for a slow
    drift (a CUSUM of one window's departures, allowance DRIFT_ALLOWANCE spreads): a pitot
    falling 1 m/s each second or a baro drifting 0.5 m/s departs less than the nominal wander
    within any one window for several seconds, but keeps departing on one side."""
    drift = {"drift": DRIFT_ALLOWANCE}
    return [
        Candidate("airspeed", "pitot", "triangle", "pitot_airspeed", "triangle_airspeed",
                  windows=(5,), **speed, **drift),
        Candidate(BARO_QUANTITY, "baro", "GPS", "baro_altitude", "gps_alt", windows=(10,),
                  **BARO, **drift),
    ]  # fmt: skip


def roughness_candidates(speed: dict[str, Any]) -> list[Candidate]:
    """The pitot against the triangle once more, tested for noise: a pitot with water in its
    line reads erratically about the right value, which moves no window's mean but makes the
    difference's change from one pitot sample to the next far larger than the smooth
    triangle's (on ALFA 0.44-0.87 m/s rms nominally). The mean square change over the
    ROUGHNESS_WINDOWS, tested upward only."""
    return [
        Candidate("airspeed", "pitot", "triangle", "pitot_airspeed", "triangle_airspeed",
                  windows=ROUGHNESS_WINDOWS, roughness=True, **speed),
        Candidate("airspeed", PITOT_PRESSURE, "triangle", "pitot_pressure_airspeed",
                  "triangle_airspeed", windows=PRESSURE_ROUGHNESS_WINDOWS, roughness=True,
                  **speed),
    ]  # fmt: skip


def _series(flight: FlightArrays, name: str) -> np.ndarray:
    channel = output_channel(name)
    if channel is not None:  # a servo output, held between its samples as the monitor holds it
        values = flight.outputs.get(channel, np.full(len(flight.time_s), math.nan))
    else:
        values = measurement(name, flight.signals)
    return np.where(flight.use, values, math.nan)


def with_cross_signals_present(c: Candidate, flights: Sequence[FlightArrays]) -> Candidate:
    """The candidate, without its servo-output cross signals unless every flight that holds
    both units holds them too (a log without servo outputs, an airframe without a throttle):
    one flight without the term would leave its offset unknown."""
    outputs = [n for n in c.cross_signals if output_channel(n) is not None]
    if not outputs:
        return c
    holding = [
        f for f in flights
        if _present(_series(f, c.first_signal), f.use)
        and _present(_series(f, c.second_signal), f.use)
    ]  # fmt: skip
    if holding and all(_present(_series(f, n), f.use) for f in holding for n in outputs):
        return c
    return replace(c, cross_signals=tuple(n for n in c.cross_signals if n not in outputs))


def _sampled_steps(c: Candidate, flight: FlightArrays) -> np.ndarray:
    """The steps holding a new sample of the difference, as the detector takes them."""
    probe = RedundantPair(c.quantity, c.first, c.second, c.first_signal, c.second_signal, 1.0,
                          0.0, 0, 1.0, WINDOWS, (1.0,) * len(WINDOWS), 1.0, 1.0,
                          sample_on=c.sample_on)  # fmt: skip
    steps = len(flight.time_s)
    fresh = {n: np.asarray(v, dtype=bool) for n, v in flight.fresh.items() if n in UNIT_SIGNALS}
    stamps = {n: np.asarray(v, dtype=float) for n, v in flight.signals.items()
              if n.endswith("_ms")}  # fmt: skip
    with np.errstate(invalid="ignore"):  # an absent stamp (NaN) is no sample
        sampled = _sampled(probe, fresh, stamps)  # the detector's own rule, on every step at once
    return np.broadcast_to(np.asarray(sampled, dtype=bool), (steps,)).copy()


def _present(values: np.ndarray, use: np.ndarray) -> bool:
    return bool(use.any()) and np.isfinite(values[use]).mean() >= MIN_PRESENT


def _lagged(values: np.ndarray, lag: int) -> np.ndarray:
    """``values`` delayed by ``lag`` steps (rows), NaN where nothing came yet."""
    if lag == 0:
        return values
    out = np.full_like(values, math.nan)
    out[lag:] = values[:-lag]
    return out


def _scale(pairs: Sequence[tuple[np.ndarray, np.ndarray]], how: str) -> tuple[np.ndarray, float]:
    """(coefficients, residual variance): the second unit's columns (its own value, then its
    cross signals) by least squares with one offset per flight, or for a speed (whose own range
    is small beside its noise, so least squares would shrink the scale) the ratio of the
    medians."""
    if how == "ls":
        return _pooled_fit(pairs)
    a = np.concatenate([a for a, _ in pairs]) if pairs else np.zeros(0)
    b = np.concatenate([b[:, 0] for _, b in pairs]) if pairs else np.zeros(0)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 10 or np.median(b[ok]) == 0:
        return np.array([1.0]), math.inf
    scale = float(np.median(a[ok]) / np.median(b[ok]))
    return np.array([scale]), float(np.var(a[ok] - scale * b[ok]))


def _pooled_fit(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, float]:
    """first ~ second_columns @ c + offset_f with one offset per flight: (c, residual var).
    Each flight's data are centred (which takes out its offset) and the normal equations
    summed over the flights."""
    columns = pairs[0][1].shape[1] if pairs else 1
    xx, xy, n = np.zeros((columns, columns)), np.zeros(columns), 0
    centred = []
    for a, b in pairs:
        ok = np.isfinite(a) & np.all(np.isfinite(b), axis=1)
        if ok.sum() < 10:
            continue
        x, y = b[ok] - b[ok].mean(axis=0), a[ok] - a[ok].mean()
        xx, xy, n = xx + x.T @ x, xy + x.T @ y, n + int(ok.sum())
        centred.append((x, y))
    if n == 0 or xx[0, 0] <= 0 or np.linalg.cond(xx) > 1e12:
        return np.r_[1.0, np.zeros(columns - 1)], math.inf
    coef = np.linalg.solve(xx, xy)
    rss = sum(float(np.sum((y - x @ coef) ** 2)) for x, y in centred)
    return coef, rss / n


@dataclass
class _Usable:
    flights: list[int]
    disagree: list[str]


def _usable(c: Candidate, flights: Sequence[FlightArrays]) -> _Usable | None:
    """The flights where both units are present and moving; None when none holds both."""
    usable, disagree, held = [], [], False
    for i, f in enumerate(flights):
        a, b = _series(f, c.first_signal), _series(f, c.second_signal)
        in_range = f.use & (np.nan_to_num(b, nan=-math.inf) > c.min_second)
        if not (_present(a, f.use) and _present(b, f.use)) or not in_range.any():
            continue
        held = True
        spread_a, spread_b = np.nanstd(a[in_range]), np.nanstd(b[in_range])
        if spread_b >= c.moving > spread_a:
            disagree.append(
                f"{f.name}: {sensor_name(c.quantity, c.first)} does not move (reads "
                f"{np.nanmedian(a[in_range]):.3g} {c.unit_of}, spread {spread_a:.2g}) while "
                f"{c.second} reads {np.nanmedian(b[in_range]):.3g} {c.unit_of}"
            )
            continue
        usable.append(i)
    return _Usable(usable, disagree) if held else None


def fit_pair(
    c: Candidate, flights: Sequence[FlightArrays], dt: float, min_flights: int = MIN_PAIR_FLIGHTS
) -> tuple[dict, list[str]]:
    """Lag, scale and offsets of one pair on its usable flights; the disagreements found.
    Untested (with the reason) when fewer than ``min_flights`` flights agree."""
    found = _usable(c, flights)
    if found is None:
        return {"flights": []}, []
    disagree = list(found.disagree)
    best = None
    for gain in SMOOTHING if c.smoothed else (1.0,):
        read = _pair_data(c, [flights[i] for i in found.flights], gain)
        for floors in _floor_choices(c, read):
            data = _floored(read, floors)
            for lag in range(MAX_LAG + 1):
                coef, var = _scale([(a, _lagged(b, lag)) for _, a, b in data], c.scale_fit)
                if best is None or var < best[2]:
                    best = (lag, coef, var, gain, data, floors)
    lag, coef, _, gain, data, floors = best
    ones = [_flight_scale(c, a, _lagged(b, lag), coef) for _, a, b in data]
    disagree += _dead(c, data, ones)
    reading = [one for one in ones if not _is_dead(one)]
    if not reading:
        untested = f"{sensor_name(c.quantity, c.first)} follows {c.second} in no flight"
        return {"flights": [], "untested": untested}, disagree
    # the dead flights are left out of the median, which a miscalibrated flight does not move:
    # with more dead flights than reading ones it would be a dead unit's scale
    typical = float(np.median(reading))
    kept, offsets = [], []
    for (f, a, b), one in zip(data, ones, strict=True):
        b = _lagged(b, lag)
        if _is_dead(one):
            continue
        if abs(one / typical - 1.0) > c.scale_tolerance:
            disagree.append(
                f"{f.name}: {sensor_name(c.quantity, c.first)} reads {one:.3g} x {c.second} "
                f"where the flights read {typical:.3g} x: miscalibrated (not fitted)"
            )
            continue
        kept.append((f, a, b))
        offsets.append(float(np.nanmean(a - b @ coef)))
    unstable = _no_fixed_relation(c, reading, len(kept))
    if unstable:
        return {"flights": [], "untested": unstable}, disagree
    if 0 < len(kept) < min_flights:
        few = (
            f"fitted on {len(kept)} flight(s) where both read alike, {min_flights} wanted: a "
            "spread from fewer does not carry to the next flight"
        )
        return {"flights": [], "untested": few}, disagree
    if kept and len(kept) < len(data):
        coef, _ = _scale([(a, b) for _, a, b in kept], c.scale_fit)
        offsets = [float(np.nanmean(a - b @ coef)) for _, a, b in kept]
    spread = float(np.std(offsets)) if len(offsets) > 1 else 0.0
    coupling_sd = 0.0  # how far one flight's coefficients stray: the online estimate's prior
    if c.learns_coupling and kept:
        each = np.array([_scale([(a, b)], c.scale_fit)[0] for _, a, b in kept])
        coupling_sd = max(COUPLING_SD_FLOOR, float(np.max(np.std(each, axis=0))))
    sigma = math.nan  # no flight agrees: the caller reports the pair untested
    if kept:
        residual = np.concatenate(
            [a - b @ coef - o for (_, a, b), o in zip(kept, offsets, strict=True)]
        )
        sigma = float(np.sqrt(np.nanmean(residual**2)))
    fitted = {
        "lag": lag,
        "scale": float(coef[0]),
        "cross": tuple(float(v) for v in coef[1:]),
        "cross_floors": floors,
        "coupling_sd": coupling_sd,
        "offset": float(np.median(offsets)) if offsets else 0.0,
        "sigma": sigma,
        "start_limit": max(c.start_floor, 4.0 * spread, 6.0 * sigma),
        "flights": [f.name for f, _, _ in kept],
        "smoothing": gain,
    }
    if c.roughness and kept:
        fitted.update(_roughness_fit(c, kept, coef, offsets))
    if kept and not fitted["sigma"] > 0:  # the detector divides by it
        why = "too few samples for its spread"
        if fitted["sigma"] == 0:
            why = "the two read alike to the bit: a copy, not a second unit"
        return {"flights": [], "untested": why}, disagree
    return fitted, disagree


def _flight_scale(c: Candidate, a: np.ndarray, b: np.ndarray, pooled: np.ndarray) -> float:
    """One flight's scale of the first unit on the second. A gyro pair's cross terms are fitted
    with it (each installation's own, as the monitor learns them again in flight); a fixed term
    (the baro's throttle) is held at its pooled value: fitted again on one flight, whose climbs
    come at full throttle, it trades with the scale (on ALFA two flights then read 0.52 and 0.62
    x GPS against the pooled 0.92)."""
    if c.learns_coupling or b.shape[1] == 1:
        return float(_scale([(a, b)], c.scale_fit)[0][0])
    return float(_scale([(a - b[:, 1:] @ pooled[1:], b[:, :1])], c.scale_fit)[0][0])


def _pair_data(
    c: Candidate, flights: Sequence[FlightArrays], gain: float
) -> list[tuple[FlightArrays, np.ndarray, np.ndarray]]:
    """Per flight: the first unit on the pair's sampled steps (NaN elsewhere) and the second's
    columns (its own value, low-passed with ``gain`` as the detector does, then its cross
    signals)."""
    data = []
    for f in flights:
        a = np.where(_sampled_steps(c, f), _series(f, c.first_signal), math.nan)
        second = _series(f, c.second_signal)
        if gain < 1.0:
            second = low_passed(second, gain)
        second = np.where(second > c.min_second, second, math.nan)
        b = np.column_stack([second, *(_series(f, n) for n in c.cross_signals)])
        data.append((f, a, b))
    return data


def _floor_choices(
    c: Candidate, data: Sequence[tuple[FlightArrays, np.ndarray, np.ndarray]]
) -> list[tuple[float, ...]]:
    """The floors tried for the cross signals (one tuple each choice, -inf where a signal has
    none): for a servo output, its pooled values' OUTPUT_FLOOR_QUANTILES, the least being none;
    a pair without an output term has one choice, no floors."""
    outputs = [j for j, n in enumerate(c.cross_signals) if output_channel(n) is not None]
    if not outputs or not data:
        return [()]
    choices = [[-math.inf] * len(c.cross_signals) for _ in OUTPUT_FLOOR_QUANTILES]
    for j in outputs:
        values = np.concatenate([b[:, 1 + j] for _, _, b in data])
        values = values[np.isfinite(values)]
        if not values.size:
            continue
        levels = np.quantile(values, OUTPUT_FLOOR_QUANTILES[1:])  # the first is none
        for floors, level in zip(choices[1:], levels, strict=True):
            floors[j] = float(level)
    return [tuple(floors) for floors in choices]


def _floored(
    data: list[tuple[FlightArrays, np.ndarray, np.ndarray]], floors: tuple[float, ...]
) -> list[tuple[FlightArrays, np.ndarray, np.ndarray]]:
    """The pair's data with each cross column at least its floor (as the detector reads it:
    RedundantPair.cross_values)."""
    if not any(f > -math.inf for f in floors):
        return data
    bound = np.array([-math.inf, *floors])  # the second unit's own column has none
    return [(f, a, np.maximum(b, bound)) for f, a, b in data]  # NaN, absent, stays NaN


def _floors_said(p: RedundantPair) -> dict[str, dict[str, float]]:
    """The report's entry of a pair's cross floors, where it has any."""
    floors = {n: f for n, f in zip(p.cross_signals, p.floors, strict=True) if f > -math.inf}
    return {"cross_floors": floors} if floors else {}


def _is_dead(scale: float) -> bool:
    """A flight's scale of a unit that does not follow its partner (DEAD_SCALE; NaN too)."""
    return not abs(scale) >= DEAD_SCALE


def _dead(c: Candidate, data: Sequence[tuple], ones: Sequence[float]) -> list[str]:
    """The flights whose first unit moves but does not follow the second."""
    return [
        f"{f.name}: {sensor_name(c.quantity, c.first)} reads {one:.3g} x {c.second}: it does "
        "not follow it, a dead unit (not fitted)"
        for (f, _, _), one in zip(data, ones, strict=True)
        if _is_dead(one)
    ]


def _roughness_fit(
    c: Candidate,
    kept: Sequence[tuple[FlightArrays, np.ndarray, np.ndarray]],
    coef: np.ndarray,
    offsets: Sequence[float],
) -> dict[str, float]:
    """A roughness pair's sigma, of its value ``(d(j) - d(j-1))**2`` rather than of the
    difference: the rms about each flight's mean, uncapped (the cap is in these sigmas). Its
    start limit stays the difference's: the step pair's verdict at the start is the
    roughness pair's too."""
    centred = []
    for (f, a, b), o in zip(kept, offsets, strict=True):
        values = _roughness_values(c, f, a - b @ coef - o)
        values = values[np.isfinite(values)]
        if len(values) >= 10:
            centred.append(values - np.mean(values))
    if not centred:
        return {"sigma": math.nan}
    return {"sigma": float(np.sqrt(np.mean(np.concatenate(centred) ** 2)))}


def _roughness_values(c: Candidate, flight: FlightArrays, d: np.ndarray) -> np.ndarray:
    """The detector's roughness values over one flight: the squared change of ``d`` between
    consecutive sampled steps of its ``use`` steps (NaN after a gap, as
    ``estimation.redundancy.roughness``)."""
    steps = np.flatnonzero(flight.use & _sampled_steps(c, flight))
    position = np.cumsum(flight.use) - 1  # the detector counts the use steps only
    values = d[steps]
    change = np.diff(values) ** 2
    gap = np.diff(position[steps]) > ROUGHNESS_GAP_STEPS
    return np.where(gap, math.nan, change)


def _no_fixed_relation(c: Candidate, reading: list[float], agreeing: int) -> str:
    """Why the pair is not tested when its scale strays in too many flights (MIN_AGREEING_SHARE
    of those whose unit reads at all, ``reading``; a dead unit is its own disagreement), else
    ""."""
    if agreeing >= MIN_AGREEING_SHARE * len(reading):
        return ""
    return (
        f"the scale strays by more than {c.scale_tolerance:.0%} in {len(reading) - agreeing} of "
        f"{len(reading)} flights ({min(reading):.3g}-{max(reading):.3g} x): no fixed relation"
    )


def _pair_of(
    c: Candidate, fitted: dict, ratios: Sequence[float], threshold: float
) -> RedundantPair:
    return RedundantPair(
        quantity=c.quantity,
        first=c.first,
        second=c.second,
        first_signal=c.first_signal,
        second_signal=c.second_signal,
        scale=fitted["scale"],
        offset=fitted["offset"],
        lag=int(fitted["lag"]),
        sigma=fitted["sigma"],
        windows=c.windows,
        window_ratio=tuple(float(r) for r in ratios)[: len(c.windows)],
        threshold=threshold,
        start_limit=fitted["start_limit"],
        frozen_samples=c.frozen_samples,
        single=c.single,
        min_second=c.min_second,
        sample_on=c.sample_on,
        cross_signals=c.cross_signals,
        cross=fitted["cross"],
        cross_floors=fitted.get("cross_floors", ()),
        coupling_sd=fitted["coupling_sd"],
        drift=c.drift,
        roughness=c.roughness,
        smoothing=fitted.get("smoothing", 1.0),
    )


def run_on_flight(model: RedundancyModel, flight: FlightArrays) -> dict[str, Any]:
    """The online detector over one flight's arrays (its ``use`` steps): per step, each pair's
    statistic, departures and their coupling spread (``held``; NaN and 0 where it had no new
    sample), whether it had a new sample, and the findings."""
    detector = RedundancyDetector(model)
    names = [n for n in flight.signals if n in UNIT_SIGNALS or n == "airspeed"]
    idx = np.flatnonzero(flight.use)
    findings = []
    columns = {n: flight.signals[n] for n in names}
    columns.update({n: _series(flight, n) for n in model.output_signals})
    always = np.ones(len(flight.time_s), dtype=bool)  # a signal without fresh flags: every step
    fresh = {n: always if flight.fresh.get(n) is None else flight.fresh[n] for n in names}
    rows = zip(step_rows(columns, idx, float), step_rows(fresh, idx, bool), strict=True)
    times = flight.time_s[idx].tolist()
    peaks = []  # per step, each pair's statistic
    tested: list[tuple[list[int], list[tuple[float, ...]], list[float]]] = [
        ([], [], []) for _ in model.pairs
    ]
    for row, (signals, is_fresh) in enumerate(rows):
        findings += [(times[row], finding) for finding in detector.step(signals, is_fresh)]
        peaks.append(detector.peaks())
        each = zip(detector.departures(), detector.held(), tested, strict=True)
        for departures, held, (at, values, helds) in each:
            if departures:  # the steps with departures, and theirs
                at.append(row)
                values.append(departures)
                helds.append(held)
    stats = np.array(peaks, dtype=float).reshape((len(idx), len(model.pairs)))
    departures = np.full((len(idx), len(model.pairs), len(WINDOWS)), math.nan)
    held = np.zeros((len(idx), len(model.pairs)))
    for j, (pair, (at, values, helds)) in enumerate(zip(model.pairs, tested, strict=True)):
        if at:  # one departure per window of the pair's
            departures[at, j, : len(pair.windows)] = values
            held[at, j] = helds
    sampled = np.zeros((len(flight.time_s), len(model.pairs)), dtype=bool)
    flags = {n: np.asarray(v, dtype=bool) for n, v in fresh.items()}
    for j, pair in enumerate(model.pairs):
        with np.errstate(invalid="ignore"):  # an absent stamp (NaN) is no sample
            sampled[:, j] = _sampled(pair, flags, columns)  # the detector's own rule
    return {"time_s": flight.time_s[idx], "statistics": stats, "departures": departures,
            "held": held, "sampled": sampled[idx], "findings": findings,
            "problems": list(detector.problems)}  # fmt: skip


def _statistics_with_ratios(model: RedundancyModel, run: dict[str, Any]) -> np.ndarray | None:
    """The statistics a run of ``model`` would give, from a run over the same flight of a model
    that differs from it only in its window ratios, where no threshold can be crossed (both
    thresholds infinite), the baseline follows every sample (both quiet limits infinite) and
    nothing was found: then no pair ever alarms, the detector's state does not depend on the
    ratios, and each step's statistic is max_k (z_k / ratio_k)^2 over
    the departures of the pairs sampled in it (0 elsewhere). None where that does not hold
    (a finding, a statistic out of range): the detector has to run again."""
    limits = [limit for p in model.pairs for limit in (p.threshold, p.quiet_limit)]
    if run["findings"] or any(map(math.isfinite, limits)):
        return None
    if not model.pairs:
        return np.zeros((len(run["time_s"]), 0))
    width = run["departures"].shape[-1]  # a pair with fewer windows: NaN departures beyond them
    ratios = np.array([(*p.window_ratio, *(1.0,) * (width - len(p.window_ratio)))
                       for p in model.pairs])  # fmt: skip
    departures = run["departures"]
    rough = np.array([p.roughness for p in model.pairs])[None, :, None]
    departures = np.where(rough & (departures < 0.0), 0.0, departures)  # upward only
    held = run["held"][:, :, None]  # a coupled pair's spread from its coupling (_largest_z2)
    with np.errstate(invalid="ignore", over="ignore"):
        # float_power is the C library's pow, as the detector's (z / r) ** 2 on floats
        plain = np.float_power(departures / ratios, 2.0)
        coupled = departures * departures / (ratios * ratios + held)
        z2 = np.where(np.isnan(departures), -np.inf, np.where(held != 0, coupled, plain))
    statistics = np.where(run["sampled"], np.maximum(z2.max(axis=-1), 0.0), 0.0)
    for j, pair in enumerate(model.pairs):
        if pair.drift > 0:  # a CUSUM of the first window, not the windows' largest z**2
            statistics[:, j] = _cusum_statistics(pair, departures[:, j, 0], run["sampled"][:, j])
    if not np.array_equal(np.isfinite(statistics), np.isfinite(run["statistics"])):
        return None  # an overflow that the first run did not have: run it exactly
    return statistics


def _cusum_statistics(
    pair: RedundantPair, departures: np.ndarray, sampled: np.ndarray
) -> np.ndarray:
    """A drift pair's statistic at each step from its first window's departures, as the
    detector's own ``_cusum_step``: on the sampled steps with a departure, 0 elsewhere
    (where a window is not yet complete the sums have not begun, so they are 0 there too)."""
    out = np.zeros(len(sampled))
    state = _PairState()
    for k in np.flatnonzero(sampled):
        if departures[k] == departures[k]:
            state.departures = (float(departures[k]),)
            out[k] = _cusum_step(pair, state)
    return out


def fit_redundancy(
    flights: Sequence[FlightArrays],
    dt: float,
    rate_per_hour: float = RATE_PER_HOUR,
    held_out: bool = False,
    min_flights: int = MIN_PAIR_FLIGHTS,
    shape_margin: float = SHAPE_SE_MARGIN,
) -> tuple[RedundancyModel, dict[str, Any]]:
    """The redundancy model of nominal flights and its report (pairs, missing, disagreements;
    with ``held_out`` each pair's closest approach on a flight its threshold was set without:
    :func:`_held_out_approaches`; a pair fitted on fewer than ``min_flights`` is not tested;
    the tails' shapes raised by ``shape_margin`` standard errors, as the command path's)."""
    chosen, missing, disagreements = [], [], []
    copied, copy_lines = gyro_copies(flights)
    for c in candidates():
        if c.first in copied or c.second in copied or _usable(c, flights) is None:
            continue
        c = with_cross_signals_present(c, flights)
        fitted, disagree = fit_pair(c, flights, dt, min_flights)
        disagreements += disagree
        if fitted["flights"]:
            chosen.append((c, fitted))
        else:
            why = fitted.get("untested", "no flight agrees")
            disagreements.append(f"{c.quantity}: {c.first} / {c.second}: {why}; not tested")
    missing = _missing(flights, copied) + copy_lines + _copies(flights)
    disagreements = list(dict.fromkeys(disagreements))
    pairs = [_pair_of(c, f, [1.0] * len(WINDOWS), math.inf) for c, f in chosen]
    model = RedundancyModel(dt=dt, pairs=tuple(pairs), rate_per_hour=rate_per_hour,
                            missing=tuple(missing), disagreements=tuple(disagreements),
                            signals=dict(UNIT_SIGNALS))  # fmt: skip
    runs = [run_on_flight(model, flight) for flight in flights]
    ratios = _window_ratios(model, flights, runs)
    floor = threshold_for_rate(rate_per_hour, dt, max(1, len(pairs)), len(WINDOWS))
    pairs = [_pair_of(c, f, r, math.inf) for (c, f), r in zip(chosen, ratios, strict=True)]
    model = replace(model, pairs=tuple(pairs))
    # first with the baseline following every sample, then again with it held from a quarter
    # of the threshold that gave (quiet_limit), as the detector holds it online: a held
    # baseline lets a nominal departure grow further (on ALFA a gyro pair's largest nominal
    # statistic, 17.9 with the baseline always following, was 23.2 with it held)
    share = rate_per_hour / max(1, len(pairs))
    statistics = _nominal_statistics(model, flights, runs)
    tails = _tails(model, statistics, shape_margin)
    pairs = [
        replace(pair, quiet_limit=QUIET_SHARE * tail.threshold(share, _floor(pair, floor)))
        for pair, tail in zip(pairs, tails, strict=True)
    ]
    model = replace(model, pairs=tuple(pairs))
    statistics = [_held_again(model, s, f) for s, f in zip(statistics, flights, strict=True)]
    tails = _tails(model, statistics, shape_margin)
    pairs = [
        replace(pair, threshold=tail.threshold(share, _floor(pair, floor)))
        for pair, tail in zip(pairs, tails, strict=True)
    ]
    model = replace(model, pairs=tuple(pairs))
    report = redundancy_report(model, chosen, tails)
    report["shape_margin"] = shape_margin
    if held_out:
        approaches = _held_out_approaches(model, statistics, flights, share, floor, shape_margin)
        for row, approach in zip(report["pairs"], approaches, strict=True):
            row["heldout_peak_over_threshold"], row["heldout_flight"] = approach
    return model, report


def _nominal_statistics(
    model: RedundancyModel,
    flights: Sequence[FlightArrays],
    earlier: Sequence[dict[str, Any]] | None = None,
) -> list[np.ndarray]:
    """Per flight, each pair's statistic at every used step, the thresholds and quiet limits
    infinite (no alarm, the baseline following every sample). ``earlier``: runs over the same
    flights of this model with its window ratios at 1, whose statistics are reused where they
    tell this model's (:func:`_statistics_with_ratios`)."""
    out = []
    for i, flight in enumerate(flights):
        stats = None if earlier is None else _statistics_with_ratios(model, earlier[i])
        out.append(run_on_flight(model, flight)["statistics"] if stats is None else stats)
    return out


def _held_again(model: RedundancyModel, statistics: np.ndarray, flight: FlightArrays) -> np.ndarray:
    """A flight's statistics with the model's quiet limits, from ``statistics`` (those without
    any): a quantity none of whose pairs reached its limit there is the same as without one
    (the baseline followed every sample either way); the others are run again, alone (the
    pairs of one quantity share its faults and their clearing, but nothing joins two
    quantities, and none alarms with the thresholds infinite)."""
    if not len(statistics):
        return statistics
    with np.errstate(invalid="ignore"):
        peaks = np.fmax.reduce(statistics, axis=0, initial=-np.inf)
    held = {
        p.quantity for peak, p in zip(peaks, model.pairs, strict=True) if not quiet_sample(p, peak)
    }
    columns = [j for j, p in enumerate(model.pairs) if p.quantity in held]
    if not columns:
        return statistics
    alone = replace(model, pairs=tuple(model.pairs[j] for j in columns))
    out = statistics.copy()
    out[:, columns] = run_on_flight(alone, flight)["statistics"]
    return out


def _tails(
    model: RedundancyModel,
    statistics: Sequence[np.ndarray],
    shape_margin: float = SHAPE_SE_MARGIN,
) -> list[TailFit]:
    """Each pair's extreme-value fit of its nominal statistic's block maxima over the flights
    (``identification.thresholds``, as the command path's tests), whose quantile for the
    pair's share of the rate is its threshold, never below the Gaussian floor (:func:`_floor`):
    the whitened differences have heavier tails than a Gaussian (gusts, the wind estimate, the
    baro's lag), so the Gaussian threshold alone fired on nominal flight."""
    from fdi_service.identification.thresholds import BLOCK_S, fit_tail

    blocks = [b for b in _block_maxima(model, statistics) if b is not None]
    return [
        fit_tail(
            np.concatenate([b[:, j] for b in blocks]) if blocks else np.zeros(0),
            BLOCK_S,
            shape_margin,
        )
        for j in range(len(model.pairs))
    ]


def _block_maxima(model: RedundancyModel, statistics: Sequence[np.ndarray]) -> list[Any]:
    """Per flight, each pair's statistic's maxima over blocks of BLOCK_S (blocks x pairs; None
    for a flight without a statistic)."""
    from fdi_service.identification.thresholds import BLOCK_S, block_maxima

    block_steps = max(1, round(BLOCK_S / model.dt))
    return [
        block_maxima(s, np.ones(len(s), dtype=bool), block_steps) if len(s) else None
        for s in statistics
    ]


def _held_out_approaches(
    model: RedundancyModel,
    statistics: Sequence[np.ndarray],
    flights: Sequence[FlightArrays],
    share: float,
    floor: float,
    shape_margin: float = SHAPE_SE_MARGIN,
) -> list[tuple[float | None, str | None]]:
    """Per pair, (its largest statistic on a flight over the threshold set without that flight,
    the flight) at the flight where that ratio is largest; 1 would have been a false alarm.
    Only the threshold is set again (the tail fitted on the other flights' block maxima, the
    same share of the rate and floor); the pair's scale, offset and coupling stay those fitted
    on every flight, which ``score --leave-one-out`` fits again as well. (None, None) with
    fewer than two flights with a statistic."""
    from fdi_service.identification.thresholds import BLOCK_S, fit_tail

    blocks = _block_maxima(model, statistics)
    seen = [i for i, b in enumerate(blocks) if b is not None]
    out: list[tuple[float | None, str | None]] = []
    for j, pair in enumerate(model.pairs):
        best: tuple[float | None, str | None] = (None, None)
        for i in seen if len(seen) > 1 else ():
            others = np.concatenate([blocks[k][:, j] for k in seen if k != i])
            tail = fit_tail(others, BLOCK_S, shape_margin)
            threshold = tail.threshold(share, _floor(pair, floor))
            with np.errstate(invalid="ignore"):
                peak = float(np.fmax.reduce(statistics[i][:, j], initial=0.0))
            ratio = round(peak / threshold, 3)
            if best[0] is None or ratio > best[0]:
                best = (ratio, flights[i].name)
        out.append(best)
    return out


def _floor(pair: RedundantPair, floor: float) -> float:
    """The least threshold of a pair: the Gaussian one on ``z**2``; for a drift pair's CUSUM
    (a sum of ``z`` less its allowance) the ``|z|`` one sample alone would need."""
    return math.sqrt(floor) if pair.drift > 0 else floor


def _window_ratios(
    model: RedundancyModel,
    flights: Sequence[FlightArrays],
    runs: Sequence[dict[str, Any]] | None = None,
) -> list[list[float]]:
    """Per pair and window: the spread of the departure, from the detector run on the data
    (``runs``: already run), set so that the TAIL_QUANTILE of |z| is the Gaussian one (a
    heavier tail widens it). A drift pair's is the flights' own spreads' mean plus one standard
    deviation where that is wider (as the tails take their shape plus one standard error): its
    CUSUM adds up every departure past its allowance, so on a flight whose slow wander is wider
    than the flights pooled it adds the nominal wander itself up (on ALFA 09-11-17-27's baro /
    GPS difference wanders 1.5 m in 10 s; held out of a fold of 9 flights, its drift pair came
    8.7-15 thresholds out with the pooled spread, none with this one)."""
    pooled = [[] for _ in model.pairs]
    for i, flight in enumerate(flights):
        run = run_on_flight(model, flight) if runs is None else runs[i]
        for j in range(len(model.pairs)):
            pooled[j].append(run["departures"][:, j, :])
    ratios = []
    for pair, chunks in zip(model.pairs, pooled, strict=True):
        values = np.concatenate(chunks) if chunks else np.full((0, len(WINDOWS)), math.nan)
        row = [_spread(values[:, w]) for w in range(len(WINDOWS))]
        if pair.drift > 0:
            each = np.array([[_spread(c[:, w]) for w in range(len(WINDOWS))] for c in chunks])
            each = each[np.isfinite(each[:, 0])] if len(each) else each  # too few samples: none
            if len(each) > 1:
                spread = each.mean(axis=0) + each.std(axis=0)
                row = [max(r, float(v)) for r, v in zip(row, spread, strict=True)]
        ratios.append([1.0 if r != r else r for r in row])
    return ratios


def _spread(values: np.ndarray) -> float:
    """A window's departures' spread: their rms, or the TAIL_QUANTILE of |z| over the Gaussian
    one where that is wider; NaN from under 100 samples."""
    v = np.abs(values[np.isfinite(values)])
    if len(v) < 100:
        return math.nan
    rms = float(np.sqrt(np.mean(v**2)))
    return max(rms, float(np.quantile(v, TAIL_QUANTILE)) / TAIL_GAUSSIAN, 1e-3)


def _missing(flights: Sequence[FlightArrays], copied: Mapping[str, str]) -> list[str]:
    """Redundancies no flight holds, named for the owner; a gyro unit that repeats another
    (``copied``) is not a second IMU."""

    def held(name: str) -> bool:
        return any(_present(_series(f, name), f.use) for f in flights)

    imus = [u for u in GYRO_UNITS if u not in copied and held(imu_signal(u, "q"))]
    out = []
    if len(imus) < 2:
        out.append("no second IMU: the gyros are not tested against each other")
    elif len(imus) == 2:
        out.append("no third IMU: a gyro disagreement is named by the unit's own readings "
                   "(stuck, noisy) or by the attitude kinematics")  # fmt: skip
    if not held("pitot_airspeed") and not held("pitot_pressure_airspeed"):
        out.append("no pitot airspeed: no airspeed test")
    if not held("triangle_airspeed"):
        out.append("no airspeed triangle (GPS velocity and WIND): the pitot is tested only "
                   "against its own pressure")  # fmt: skip
    if not held("baro_altitude") or not held("gps_alt"):
        out.append("no baro or no GPS altitude: no altitude test")
    if held("att_roll") and not held("ahrs2_roll"):
        out.append("no second attitude estimate (AHRS2): the attitude is not tested")
    if not held("att_roll"):
        out.append("no attitude (ATTITUDE): a gyro disagreement cannot name its IMU")
    return out


def gyro_copies(flights: Sequence[FlightArrays]) -> tuple[dict[str, str], list[str]]:
    """Gyro units that repeat another (copy -> the unit it repeats) and the report's lines.

    HIGHRES_IMU is sent from the IMU the autopilot flies on, so it may be that IMU a second
    time: tested against it, a fault of the IMU would show on both and the pair would see
    nothing, and tested against a third unit it would be one IMU counted twice. A unit is a
    copy of an earlier one (in GYRO_UNITS order) when their difference on the samples of one
    instant spreads under GYRO_COPY_SHARE of the rate's own spread on every axis, or under
    GYRO_COPY_SD (medians over the flights that hold both). HIGHRES_IMU found to be a unit of
    its own is said so too."""
    copied: dict[str, str] = {}
    lines: list[str] = []
    for j, unit in enumerate(GYRO_UNITS):
        own: list[str] = []  # said only if the unit repeats none of the units before it
        for other in GYRO_UNITS[:j]:
            if other in copied:
                continue
            shares, spreads = _gyro_differences(flights, unit, other)
            if not shares:
                continue
            share, spread = float(np.median(shares)), float(np.median(spreads))
            flights_text = f"{len(shares)} flight" + ("s" if len(shares) > 1 else "")
            size = (f"gyros differ by {spread * 1e3:.2g} mrad/s sd, {share:.1%} of their "
                    f"spread, on the worst axis, median of {flights_text}")  # fmt: skip
            if share < GYRO_COPY_SHARE or spread < GYRO_COPY_SD:
                copied[unit] = other
                lines.append(f"{unit} repeats {other} ({size}): one IMU sent twice, not a "
                             "second unit; not tested")  # fmt: skip
                break
            if unit in HIGHRES_UNITS:
                own.append(f"{unit} is a gyro unit of its own beside {other} ({size}): "
                           "tested against it")  # fmt: skip
        if unit not in copied:
            lines += own
    return copied, lines


def _gyro_differences(
    flights: Sequence[FlightArrays], unit: str, other: str
) -> tuple[list[float], list[float]]:
    """Per flight holding both units: the largest over the axes of the spread of ``unit -
    other`` over the rate's own spread, and of that difference's spread (rad/s), on the steps
    where both units sampled one instant (the detector's own rule, their time stamps agreeing)."""
    probe = Candidate(gyro_quantity("q"), unit, other, imu_signal(unit, "q"),
                      imu_signal(other, "q"), moving=0.0, scale_tolerance=0.0,
                      start_floor=0.0)  # fmt: skip
    shares, spreads = [], []
    for flight in flights:
        names = [(imu_signal(unit, a), imu_signal(other, a)) for a in GYRO_AXES]
        if any(n not in flight.signals for pair in names for n in pair):
            continue
        both = flight.use & _sampled_steps(probe, flight)
        ratios, differences = [], []
        for mine, theirs in names:
            sizes = _difference_spread(flight.signals[mine][both], flight.signals[theirs][both])
            if sizes is None:
                break  # too few samples of one instant, or a rate that does not move
            differences.append(sizes[0])
            ratios.append(sizes[1])
        else:
            shares.append(max(ratios))
            spreads.append(max(differences))
    return shares, spreads


def _difference_spread(copy: np.ndarray, reference: np.ndarray) -> tuple[float, float] | None:
    """The spread (sd) of ``copy - reference`` where both are finite, and that over the
    reference's own spread: how far a unit that may repeat another is from it. None under 10
    samples, or for a reference that does not move."""
    ok = np.isfinite(copy) & np.isfinite(reference)
    if ok.sum() < 10:
        return None
    own = float(np.std(reference[ok]))
    if own <= 0.0:
        return None
    spread = float(np.std(copy[ok] - reference[ok]))
    return spread, spread / own


def _copies(flights: Sequence[FlightArrays]) -> list[str]:
    """What the estimates of :data:`REPORTED_SIGNALS` are, named for the owner: a copy of
    ATTITUDE (the difference spreads under COPY_SHARE of the angle's own spread, median over the
    flights that hold both) is no second unit; otherwise a third estimate the monitor leaves
    untested."""
    out = []
    for angle in ATTITUDE_ANGLES:
        ratios, spreads = [], []
        for flight in flights:
            first, second = f"att_{angle}", f"ahrs3_{angle}"
            if second not in flight.signals or first not in flight.signals:
                continue
            both = flight.use & flight.fresh.get(first, False) & flight.fresh.get(second, False)
            sizes = _difference_spread(flight.signals[second][both], flight.signals[first][both])
            if sizes is not None:
                spreads.append(sizes[0])
                ratios.append(sizes[1])
        if not ratios:
            continue
        share, spread = float(np.median(ratios)), float(np.median(spreads))
        size = f"{angle} differs by {spread * 1e3:.2g} mrad sd, {share:.1%} of its spread"
        of = f"median of {len(ratios)} flights"
        if share < COPY_SHARE:
            out.append(f"AHRS3 repeats ATTITUDE ({size}, {of}): one estimator sent twice, "
                       "not a second unit; not tested")  # fmt: skip
        else:
            out.append(f"AHRS3 is a third attitude estimate ({size}, {of}); not tested")
    return out


def redundancy_report(
    model: RedundancyModel,
    chosen: Sequence[tuple[Candidate, dict]],
    tails: Sequence[TailFit],
) -> dict:
    """The pairs with their fit and their tail (:func:`_tails`): the largest nominal statistic,
    the tail's shape and positive blocks, and the false alarms per flight hour expected at the
    threshold (None for a pair whose nominal statistic was positive in too few blocks to fit a
    tail: it has the floor, or twice its largest value, and claims no rate); their sum."""
    rows = []
    for p, (_, fitted), tail in zip(model.pairs, chosen, tails, strict=True):
        rate = tail.rate_per_hour(p.threshold)
        rows.append({
            "quantity": p.quantity,
            "first": p.first,
            "second": p.second,
            "scale": round(p.scale, 4),
            "cross": {n: round(v, 4) for n, v in zip(p.cross_signals, p.cross, strict=True)},
            **_floors_said(p),
            "coupling_sd": round(p.coupling_sd, 4),
            "offset": round(p.offset, 4),
            "lag_steps": p.lag,
            **({"smoothing": p.smoothing} if p.smoothing < 1.0 else {}),
            "sigma": round(p.sigma, 4),
            "threshold": round(p.threshold, 2),
            "flights": len(fitted["flights"]),
            **({"drift_allowance": p.drift} if p.drift > 0 else {}),
            "test": p.test,
            "nominal_peak": round(tail.largest, 3),
            "per_hour": _rounded_or_none(rate, 6),
            "tail_shape": _rounded_or_none(tail.shape, 3),
            "tail_shape_fitted": _rounded_or_none(tail.fitted_shape, 3),
            "positive_blocks": round(tail.positive_fraction * tail.blocks),
            "blocks": tail.blocks,
        })  # fmt: skip
    rates = [r["per_hour"] for r in rows]
    return {
        "pairs": rows,
        "expected_false_alarms_per_hour": round(sum(r for r in rates if r is not None), 6),
        "asked_per_hour": model.rate_per_hour,
        "tests_without_a_tail": sum(r is None for r in rates),
        "missing": list(model.missing),
        "disagreements": list(model.disagreements),
    }


def _rounded_or_none(value: float, digits: int) -> float | None:
    """A figure of the JSON report: None where it is not a number."""
    return round(float(value), digits) if math.isfinite(value) else None
