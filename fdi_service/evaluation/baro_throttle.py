"""How the baro's reading against the GPS altitude moves with the throttle, on flights with
ground truth.

The baro / GPS pair (fdi_service.estimation.redundancy) takes the difference of the baro's
pressure altitude and the GPS altitude, scaled and offset as fitted, as a constant plus noise.
A barometer inside a fuselage also reads the static pressure the propeller's slipstream makes
there, which moves with the throttle. This study measures that on each flight's nominal part
in flight: the slope of the difference on the throttle output (m per 100 us, with the flight's
own offset) and its correlation; the slope pooled over the flights (one offset per flight);
how far the difference departs from its mean over the 30 s before, with and without the pooled
slope taken out (the spread a pair's window is tested against); and at each failure's onset
the step of the difference (the mean of the 10 s from 1 s after the onset against the 10 s
before) beside the step the pooled slope gives for the throttle's own change.

    python -m fdi_service.evaluation.baro_throttle ../shared/data/real/alfa --airframe carbonz

The pair's scale and offset are the airframe's; its thresholds are not used. Where the pair
carries a throttle term itself (identify fits one beside the scale), the departures are given
with that term taken out too.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.estimation.redundancy import BARO_QUANTITY, output_channel

PER_US = 100.0  # the slope's unit of throttle: m per 100 us
BASELINE_S = 30.0  # the departures' mean before, as the pairs' baseline (RedundancyModel)
STEP_WINDOW_S = (1.0, 11.0)  # the onset's step: from 1 s to 11 s after, against the 10 s before


@dataclass(frozen=True)
class FlightFigures:
    log: str
    slope: float  # m per PER_US of throttle, the flight's own fit
    correlation: float
    throttle_range_us: tuple[float, float]  # its 5 % and 95 % in the nominal part
    onset_step_m: float | None = None  # the difference's step at the failure's onset
    throttle_step_us: float | None = None  # the throttle output's own change there
    term_step_m: float | None = None  # the step the airframe's own term gives there


def throttle_slope(difference: np.ndarray, throttle: np.ndarray) -> tuple[float, float]:
    """(m per PER_US, correlation) of ``difference`` on ``throttle`` where both are finite."""
    ok = np.isfinite(difference) & np.isfinite(throttle)
    if ok.sum() < 10 or np.ptp(throttle[ok]) == 0:
        return math.nan, math.nan
    slope = np.polyfit(throttle[ok] / PER_US, difference[ok], 1)[0]
    return float(slope), float(np.corrcoef(throttle[ok], difference[ok])[0, 1])


def pooled_slope(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
    """The slope over every (difference, throttle) pair of arrays, one offset each."""
    xs, ys = [], []
    for difference, throttle in pairs:
        ok = np.isfinite(difference) & np.isfinite(throttle)
        if ok.sum() >= 10:
            xs.append(throttle[ok] / PER_US - np.mean(throttle[ok] / PER_US))
            ys.append(difference[ok] - np.mean(difference[ok]))
    if not xs:
        raise ValueError("no flight holds both the baro / GPS difference and the throttle")
    x, y = np.concatenate(xs), np.concatenate(ys)
    return float(x @ y / (x @ x))


def departures(values: np.ndarray, steps: int) -> np.ndarray:
    """Each value less the mean of the finite ones among the ``steps`` before it (NaN where
    fewer than half of them are)."""
    finite = np.isfinite(values)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, values, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    k = np.arange(len(values))
    start = np.maximum(k - steps, 0)
    n = counts[k] - counts[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (sums[k] - sums[start]) / n
    return np.where(n > steps // 2, values - mean, math.nan)


def _step(values: np.ndarray, time_s: np.ndarray, onset: float) -> float:
    before = (time_s >= onset - 10.0) & (time_s < onset)
    after = (time_s >= onset + STEP_WINDOW_S[0]) & (time_s < onset + STEP_WINDOW_S[1])
    return float(np.nanmean(values[after]) - np.nanmean(values[before]))


def measure(folder: Path, airframe: str, servos: str | None) -> dict:
    """Each flight's figures, the pooled slope and the departures' spread with and without it."""
    from fdi_service.airframes import load_airframe
    from fdi_service.estimation.redundancy import measurement
    from fdi_service.evaluation.nominal_parts import nominal_parts
    from fdi_service.identification.servo_map import parse_servo_map

    loaded = load_airframe(airframe)
    redundancy = getattr(loaded, "redundancy", None)
    pair = next((p for p in getattr(redundancy, "pairs", ()) if p.quantity == BARO_QUANTITY
                 and not p.drift), None)  # fmt: skip
    if pair is None:
        raise ValueError(f"{airframe}: no baro / GPS pair to take the scale and offset from")
    servo_map = parse_servo_map(servos) if servos else loaded.servo_map
    own = _own_term(pair)
    figures, pairs, dt = [], [], math.nan
    for part in nominal_parts(folder, servo_map):
        flight, onset, dt = part.flight, part.onset_s, part.dt
        difference = measurement("baro_altitude", flight.signals) - (
            pair.scale * measurement("gps_alt", flight.signals) + pair.offset
        )
        throttle = flight.outputs.get("throttle", np.full(len(flight.time_s), math.nan))
        nominal = part.nominal
        d, u = np.where(nominal, difference, math.nan), np.where(nominal, throttle, math.nan)
        slope, r = throttle_slope(d, u)
        finite = u[np.isfinite(u)]
        span = tuple(float(v) for v in np.percentile(finite, [5, 95])) if finite.size else ()
        steps: dict[str, float] = {}
        if onset:
            flying = part.flying
            both = np.where(flying, difference, math.nan), np.where(flying, throttle, math.nan)
            steps = {"onset_step_m": _step(both[0], flight.time_s, onset),
                     "throttle_step_us": _step(both[1], flight.time_s, onset)}  # fmt: skip
            if own is not None:
                steps["term_step_m"] = _step(_term(own, both[1]), flight.time_s, onset)
        figures.append(FlightFigures(part.log, slope, r, span, **steps))
        pairs.append((d, u))
    pooled = pooled_slope(pairs)
    steps_30s = round(BASELINE_S / dt)
    spread = {}
    terms = [("without a throttle term", (0.0, -math.inf)),
             ("the pooled slope taken out", (pooled, -math.inf))]  # fmt: skip
    if own is not None:
        terms.append(("the airframe's term taken out", own))
    for label, term in terms:
        each = [departures(d - _term(term, u), steps_30s) for d, u in pairs]
        spread[label] = {
            "median_sd_m": float(np.median([np.nanstd(e) for e in each])),
            "worst_999_m": float(max(np.nanpercentile(np.abs(e), 99.9) for e in each)),
        }
    return {"flights": figures, "pooled_slope": pooled,
            "airframe_term": None if own is None else own[0],
            "airframe_floor_us": None if own is None else own[1],
            "departures": spread}  # fmt: skip


def _own_term(pair: Any) -> tuple[float, float] | None:
    """The pair's own throttle term: (m per PER_US, the throttle's floor in it, -inf for
    none); None where it has none."""
    for name, coefficient, floor in zip(pair.cross_signals, pair.cross, pair.floors, strict=True):
        if output_channel(name) == "throttle":
            return coefficient * PER_US, floor
    return None


def _term(term: tuple[float, float], throttle: np.ndarray) -> np.ndarray:
    """The metres a (slope per PER_US, floor) term gives for each throttle value."""
    slope, floor = term
    return slope * np.maximum(throttle, floor) / PER_US  # NaN, absent, stays NaN


def _table(result: dict) -> str:
    header = ("| flight | slope m/100 us | r | throttle 5-95 % us | step at onset m | "
              "throttle step us | the pooled slope's step m | the airframe's term's step m "
              "|")  # fmt: skip
    lines = [header, "|---|---|---|---|---|---|---|---|"]
    pooled = result["pooled_slope"]
    for f in result["flights"]:
        span = "-".join(f"{v:.0f}" for v in f.throttle_range_us)
        own = "-" if f.term_step_m is None else f"{f.term_step_m:.2f}"
        onset = "- | - | - | -" if f.onset_step_m is None else (
            f"{f.onset_step_m:.2f} | {f.throttle_step_us:.0f} | "
            f"{pooled * f.throttle_step_us / PER_US:.2f} | {own}")  # fmt: skip
        lines.append(f"| {f.log} | {f.slope:.2f} | {f.correlation:.2f} | {span} | {onset} |")
    lines.append(f"pooled slope {pooled:.3f} m per 100 us")
    if result["airframe_term"] is not None:
        lines.append(f"the airframe's own term {result['airframe_term']:.3f} m per 100 us "
                     f"above {result['airframe_floor_us']:.0f} us "
                     "(fitted with its scale)")  # fmt: skip
    for label, s in result["departures"].items():
        lines.append(f"departure from the 30 s before, {label}: median sd {s['median_sd_m']:.2f}"
                     f" m, worst 99.9 % {s['worst_999_m']:.2f} m")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from fdi_service.evaluation.nominal_parts import study_main

    return study_main(argv, __spec__.name, __doc__, measure, _as_json, _table)


def _as_json(result: dict) -> dict:
    return {**result, "flights": [vars(f) for f in result["flights"]]}


if __name__ == "__main__":
    sys.exit(main())
