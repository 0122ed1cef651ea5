"""How fast the pitot's airspeed moves away from the airspeed triangle in nominal flight, on
flights with ground truth: the floor under finding a pitot that falls slowly.

A blocking pitot reads an airspeed that falls a metre per second each second or so while the
aircraft flies on. Its only independent reference is the airspeed triangle (the GPS velocity
less the autopilot's wind), and the pitot's own raw pressure falls with it. The triangle
carries the autopilot's slowly estimated wind, so a gust, which the pitot reads at once, moves
the difference too. This study measures, on each flight's nominal part in flight, the slope of
pitot - triangle fitted over a trailing window (at each fresh pitot sample), for windows of
2, 3 and 5 s, and the departure of the difference from its mean over the 30 s before (what a
drift pair's CUSUM adds up). A test of the slope over a window can only tell a falling pitot
from the nominal flight if the fault's slope stands well clear of the nominal slopes' spread.

    python -m fdi_service.evaluation.pitot_slope ../shared/data/real/alfa --airframe carbonz

A flight whose pitot reads 0 throughout is left out (it has no airspeed to study).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fdi_service.evaluation.baro_throttle import BASELINE_S, departures

WINDOWS_S = (2.0, 3.0, 5.0)
MIN_SAMPLES = 4  # fresh samples a window's slope is fitted on
DEAD_PITOT_MS = 1.0  # a pitot that never reads above this is dead (reads 0 on the ground run)


@dataclass(frozen=True)
class SlopeSpread:
    window_s: float
    sd: float  # m/s^2 over the window's fitted slopes
    largest: float  # the largest |slope| seen
    fits: int


@dataclass(frozen=True)
class FlightSlopes:
    log: str
    sample_s: float  # the pitot's median sample interval
    departure_sd: float  # m/s: of the difference from its mean over the 30 s before
    spreads: tuple[SlopeSpread, ...]


def trailing_slopes(time_s: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    """At each sample, the least-squares slope of ``values`` on ``time_s`` over the samples in
    (t - window_s, t]; NaN where fewer than MIN_SAMPLES are there. ``time_s`` ascends."""
    slopes = np.full(len(values), math.nan)
    start = np.searchsorted(time_s, time_s - window_s, side="right")
    for i, first in enumerate(start):
        t, v = time_s[first : i + 1], values[first : i + 1]
        if len(t) >= MIN_SAMPLES:
            t = t - t.mean()
            slopes[i] = float(t @ (v - v.mean()) / (t @ t))
    return slopes


def flight_slopes(
    log: str, time_s: np.ndarray, pitot: np.ndarray, triangle: np.ndarray, fresh: np.ndarray,
    nominal: np.ndarray, dt: float,
) -> FlightSlopes | None:  # fmt: skip
    """The figures of one flight's nominal part, at its fresh pitot samples (the grid's flags:
    the pitot comes slower than the grid, which holds its value between). None for a dead
    pitot."""
    if not np.nanmax(np.abs(pitot), initial=0.0) > DEAD_PITOT_MS:
        return None
    difference = pitot - triangle
    ok = nominal & fresh & np.isfinite(difference)
    t, d = time_s[ok], difference[ok]
    spreads = []
    for window in WINDOWS_S:
        s = trailing_slopes(t, d, window)
        s = s[np.isfinite(s)]
        spreads.append(SlopeSpread(window, float(np.std(s)), float(np.max(np.abs(s))), len(s)))
    gone = departures(np.where(nominal, difference, math.nan), round(BASELINE_S / dt))
    interval = float(np.median(np.diff(t))) if len(t) > 1 else math.nan
    return FlightSlopes(log, interval, float(np.nanstd(gone)), tuple(spreads))


def measure(folder: Path, airframe: str, servos: str | None) -> list[FlightSlopes]:
    from fdi_service.airframes import load_airframe
    from fdi_service.estimation.redundancy import measurement
    from fdi_service.evaluation.nominal_parts import nominal_parts
    from fdi_service.identification.servo_map import parse_servo_map

    loaded = load_airframe(airframe)
    servo_map = parse_servo_map(servos) if servos else loaded.servo_map
    figures = []
    for part in nominal_parts(folder, servo_map):
        signals = part.flight.signals
        pitot = measurement("pitot_airspeed", signals)
        triangle = measurement("triangle_airspeed", signals)
        every = np.ones(len(part.flight.time_s), dtype=bool)  # a log without flags: each step
        fresh = part.flight.fresh.get("pitot_airspeed", every)
        one = flight_slopes(part.log, part.flight.time_s, pitot, triangle, fresh, part.nominal,
                            part.dt)  # fmt: skip
        if one is not None:
            figures.append(one)
    if not figures:
        raise ValueError(f"{folder}: no flight with a working pitot and ground truth")
    return figures


def _table(figures: list[FlightSlopes]) -> str:
    heads = " | ".join(f"{w:g} s slope sd (largest)" for w in WINDOWS_S)
    lines = [f"| flight | pitot sample s | {heads} | departure sd m/s |",
             "|---|---|" + "---|" * len(WINDOWS_S) + "---|"]  # fmt: skip
    for f in figures:
        cells = " | ".join(f"{s.sd:.2f} ({s.largest:.2f})" for s in f.spreads)
        lines.append(f"| {f.log} | {f.sample_s:.2f} | {cells} | {f.departure_sd:.2f} |")
    lines.append("slopes in m/s per s, of pitot - triangle over the window before each sample")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from fdi_service.evaluation.nominal_parts import study_main

    return study_main(argv, __spec__.name, __doc__, measure, _as_json, _table)


def _as_json(figures: list[FlightSlopes]) -> list[dict]:
    return [_as_dict(f) for f in figures]


def _as_dict(f: FlightSlopes) -> dict:
    return {**vars(f), "spreads": [vars(s) for s in f.spreads]}


if __name__ == "__main__":
    sys.exit(main())
