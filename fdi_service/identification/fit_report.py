"""The fit report: per channel, prediction errors on held-out data against the channel's noise,
and a warning where the data does not excite a channel."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from fdi_service.estimation.command_path import SERVO_RATE_TOLERANCE, CommandPathModel
from fdi_service.identification.command_path import FlightArrays, regressor_matrix
from fdi_service.identification.response import prediction_errors

HORIZON = 10  # steps of the multi-step prediction (b frozen over it)
EXCITATION_SIGMA = 3.0  # an output moving less than this many sigma is not excited


def _errors(model: CommandPathModel, flights: Sequence[FlightArrays], index: int) -> np.ndarray:
    """One-step and HORIZON-step errors: b from the fresh samples before, frozen ahead."""
    channel = model.channels[index]
    one, many = [], []
    for flight in flights:
        phi = regressor_matrix(flight, model.regressors)
        y = flight.outputs[channel.name]
        ok = flight.use & flight.fresh[channel.name] & np.isfinite(y)
        ok &= np.all(np.isfinite(phi), axis=1)
        idx = np.flatnonzero(ok)
        if len(idx) < 3:
            continue
        residual = y[idx] - phi[idx] @ channel.theta
        one.append(np.diff(residual))  # b = the previous sample's offset
        times = flight.time_s[idx]
        for j in range(len(idx)):
            back = np.searchsorted(times, times[j] - HORIZON * model.dt, side="right") - 1
            if back >= 0:
                many.append(residual[j] - residual[back])
    if not one:
        return np.array([np.nan, np.nan])
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    return np.array([rms(np.concatenate(one)), rms(np.array(many)) if many else np.nan])


def fit_report(
    holdout_model: CommandPathModel,
    model: CommandPathModel,
    held: Sequence[FlightArrays],
    flights: Sequence[FlightArrays],
    options: Any,
) -> dict[str, Any]:
    channels: dict[str, dict[str, Any]] = {}
    warnings: list[str] = []
    for i, channel in enumerate(model.channels):
        one, many = _errors(holdout_model, held, i)
        values = np.concatenate(
            [f.outputs[channel.name][f.use & f.fresh[channel.name]] for f in flights]
        )
        values = values[np.isfinite(values)]
        spread = float(values.std()) if len(values) else 0.0
        channels[channel.name] = {
            "samples": len(values),
            "noise_sigma_us": round(channel.sigma, 2),
            "drift_us_per_sqrt_s": round(channel.drift, 2),
            "heldout_one_step_rms_us": round(one, 2),
            f"heldout_{HORIZON}_step_rms_us": round(many, 2),
            "output_std_us": round(spread, 2),
            "threshold": round(channel.threshold, 2),
            "frozen_threshold_sigma": round(channel.frozen_threshold, 2),
        }
        if math.isfinite(channel.floor):  # the frozen test holds it from its first sample there
            channels[channel.name]["floor_us"] = channel.floor
        if math.isfinite(channel.ceiling):  # neither test counts it there
            channels[channel.name]["ceiling_us"] = channel.ceiling
        if channel.frozen_allowance:  # what a sample's squared gap must pass to add
            channels[channel.name]["frozen_allowance_sigma2"] = channel.frozen_allowance
        if spread < EXCITATION_SIGMA * channel.sigma or spread < 5.0:
            warnings.append(
                f"{channel.name}: output barely moves in the data (std {spread:.1f} us): "
                "this mode is not excited and its tests will be weak"
            )
    return {
        "flight_s": round(sum(int(f.use.sum()) for f in flights) * options.dt, 1),
        "heldout_fraction": options.holdout_fraction,
        "channels": channels,
        "response": _response_report(holdout_model, model, held, warnings),
        "warnings": warnings,
    }


def _response_report(
    holdout_model: CommandPathModel,
    model: CommandPathModel,
    held: Sequence[FlightArrays],
    warnings: list[str],
) -> dict[str, dict[str, Any]]:
    """Per response state: noise, held-out 1-step and HORIZON-step errors, the part it names."""
    response, held_response = model.response, holdout_model.response
    if response is None or held_response is None:
        return {}
    errors = prediction_errors(held_response, held, HORIZON)
    states = {}
    for i, state in enumerate(response.states):
        fitted = not np.isinf(response.thresholds[i])
        states[state] = {
            "fitted": fitted,
            "noise_std": round(float(response.noise_std[i]), 5) if fitted else None,
            "process_std": round(float(response.process_std[i]), 5) if fitted else None,
            "heldout_one_step_rms": round(errors[state][1], 5) if fitted else None,
            f"heldout_{HORIZON}_step_rms": round(errors[state][HORIZON], 5) if fitted else None,
        }
        if not fitted:
            warnings.append(
                f"response {state}: too few usable samples in the logs (an airspeed under "
                "5 m/s in flight is taken as no pitot): no response test on it"
            )
    return states


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"fit on {report['flight_s']:.0f} s of flight; errors on the last "
        f"{100 * report['heldout_fraction']:.0f} % of each segment, held out of the fit",
        f"  {'channel':14s} {'samples':>7s} {'noise us':>9s} {'1-step us':>10s} "
        f"{HORIZON}-step us {'threshold':>10s}",
    ]
    for name, c in report["channels"].items():
        lines.append(
            f"  {name:14s} {c['samples']:7d} {c['noise_sigma_us']:9.1f} "
            f"{c['heldout_one_step_rms_us']:10.1f} {c[f'heldout_{HORIZON}_step_rms_us']:11.1f} "
            + (f"{c['threshold']:10.1f}" if c["threshold"] is not None else f"{'off':>10s}")
        )
    for name, c in report["channels"].items():
        if c.get("floor_us") is not None:
            lines.append(
                f"  {name}: floor {c['floor_us']:g} us (it sits there in the data): the frozen "
                "test holds it from its first sample there"
            )
        if c.get("ceiling_us") is not None:
            lines.append(
                f"  {name}: ceiling {c['ceiling_us']:g} us (the highest in the data): no test "
                "counts it there (the loop asking for more is beyond the range fitted)"
            )
        if c.get("frozen_allowance_sigma2"):
            lines.append(
                f"  {name}: the frozen test adds what each sample's squared gap has over "
                f"{c['frozen_allowance_sigma2']:g} (one-sided: a saturating loop's prediction "
                "stands a few sigma off in nominal flight)"
            )
    if report.get("servo_rate_hz") is not None:
        lines.append(
            f"  servo outputs at {report['servo_rate_hz']:.3g} Hz: the tests count samples, so "
            f"the airframe holds at this rate (a replay off it by {SERVO_RATE_TOLERANCE:g} "
            "times says so)"
        )
    for pair in report.get("pairs", []):
        lines.append(
            f"  pair: {pair['second']} = {pair['gain']:g} x {pair['first']} "
            f"{pair['offset_us']:+g} us within {pair['sigma_us']:g} us (driven by one command)"
        )
    lines += _format_response(report.get("response", {}))
    lines += _format_false_alarms(report)
    lines += _format_redundancy(report.get("redundancy"))
    lines += [f"  warning: {w}" for w in report["warnings"]]
    return "\n".join(lines)


def _format_response(states: dict[str, dict[str, Any]]) -> list[str]:
    """The response table: the units are the state's own (rad/s, m/s)."""
    if not states:
        return []
    lines = [
        "  aircraft response (rad/s, airspeed m/s): a departure is named by its GLR",
        f"  {'state':14s} {'noise':>9s} {'1-step':>10s} {HORIZON:>2d}-step   {'threshold':>10s}",
    ]
    for name, s in states.items():
        if not s["fitted"]:
            lines.append(f"  {name:14s} {'-':>9s} {'-':>10s} {'-':>9s}   {'off':>10s}")
            continue
        threshold = s.get("threshold")
        lines.append(
            f"  {name:14s} {s['noise_std']:9.4f} {s['heldout_one_step_rms']:10.4f} "
            f"{s[f'heldout_{HORIZON}_step_rms']:9.4f}   "
            + (f"{threshold:10.1f}" if threshold is not None else f"{'off':>10s}")
        )
    return lines


def _format_redundancy(redundancy: dict[str, Any] | None) -> list[str]:
    """The redundant measurements: each pair's fit, what the logs lacked, what disagreed."""
    if not redundancy:
        return []
    lines = [
        "  redundant measurements: first = scale x second(k - lag) + offset, tested for a "
        "step against its baseline (or a drift: a CUSUM; noise: the change between samples)",
        f"  {'quantity':14s} {'first':15s} {'second':15s} {'scale':>7s} {'offset':>9s} "
        f"{'lag':>3s} {'sigma':>8s} {'flights':>7s} {'test':>5s} {'threshold':>9s} "
        f"{'largest':>8s} {'per hour':>9s} {'shape':>6s} {'fitted':>6s} {'held-out':>8s}",
    ]
    for p in redundancy["pairs"]:
        test, rate, shape = p["test"], p["per_hour"], p["tail_shape"]
        fitted = p.get("tail_shape_fitted")
        approach = p.get("heldout_peak_over_threshold")
        lines.append(
            f"  {p['quantity']:14s} {p['first']:15s} {p['second']:15s} {p['scale']:7.3f} "
            f"{p['offset']:9.4g} {p['lag_steps']:3d} {p['sigma']:8.4g} {p['flights']:7d} "
            f"{test:>5s} {p['threshold']:9.4g} {p['nominal_peak']:8.4g} "
            + (f"{rate:9.2g}" if rate is not None else f"{'floor':>9s}")
            + (f" {shape:6.2f}" if shape is not None else f" {'-':>6s}")
            + (f" {fitted:6.2f}" if fitted is not None else f" {'-':>6s}")
            + (f" {approach:8.3f}" if approach is not None else f" {'-':>8s}")
        )
    lines.append(
        f"  expected false alarms of these tests: {redundancy['expected_false_alarms_per_hour']:g}"
        f" per flight hour (asked: {redundancy['asked_per_hour']:g}; largest: the nominal peak"
        " of the statistic; per hour and shape: the extreme-value fit of its block maxima,"
        f" its shape {shape_rule(redundancy['shape_margin'])};"
        " held-out: the largest statistic of a flight over the threshold set without that"
        " flight, the pair's fit kept: `score --leave-one-out` fits it again too)"
    )
    if redundancy["tests_without_a_tail"]:
        lines.append(
            f"  ({redundancy['tests_without_a_tail']} test(s) had too few nominal blocks with a "
            "statistic to fit a tail: no rate claimed)"
        )
    lines += [
        f"  low-passed: {p['quantity']}: {p['first']} / {p['second']}: the second through a "
        f"first-order low-pass of gain {p['smoothing']:g} a step, as the autopilot filters it"
        for p in redundancy["pairs"] if "smoothing" in p
    ]  # fmt: skip
    lines += [f"  missing: {m}" for m in redundancy["missing"]]
    # a unit of a flight left out of a fit (with its size), or a pair left untested (why)
    lines += [f"  left out: {d}" for d in redundancy["disagreements"]]
    return lines


def _test_rows(report: dict[str, Any]) -> list[tuple[str, str, Any, dict[str, Any], str]]:
    """(test, part, threshold, figures, key of the held-out ratio) of every test reported."""
    rows = []
    for name, c in report["channels"].items():
        rows.append(("residual", name, c.get("threshold"), c, "heldout_peak_over_threshold"))
        rows.append(
            ("frozen", name, c.get("frozen_threshold_sigma"), c,
             "heldout_frozen_peak_over_threshold")
        )  # fmt: skip
        if "held_samples" in c:  # a surface: runs of one value, in samples
            rows.append(("held", name, c["held_samples"], c, "heldout_held_peak_over_threshold"))
    for pair in report.get("pairs", []):
        label = f"{pair['first']}+{pair['second']}"
        rows.append(("pair", label, pair.get("threshold"), pair, "heldout_peak_over_threshold"))
    for name, r in report.get("response", {}).items():
        rows.append(("response", name, r.get("threshold"), r, "heldout_peak_over_threshold"))
    return rows


def shape_rule(margin: float) -> str:
    """How the tails' shapes were taken, in words (``margin``: the standard errors added to
    each fitted shape, [identify] shape_margin)."""
    if margin == 0:
        return "the fitted one"
    errors = "standard error" if margin == 1 else "standard errors"
    return f"the fitted one plus {margin:g} {errors}"


def _format_held_laws(report: dict[str, Any]) -> list[str]:
    """One line for the held tests: per surface, the chance (the one used, with its error) a
    run of one value goes on at its rest value and elsewhere, each kind fitted apart."""
    laws = [
        f"{name} {c['held_rest_us']:g} us {c['held_rest_continuation_used']:.2f}, elsewhere "
        f"{c['held_continuation_used']:.2f}"
        for name, c in report["channels"].items()
        if c.get("held_rest_us") is not None and c.get("held_rest_continuation_used") is not None
    ]
    if not laws:
        return []
    return ["  (held: the chance a run of one value goes on, at the surface's rest value and "
            "elsewhere, fitted apart: " + "; ".join(laws) + ")"]  # fmt: skip


def _format_false_alarms(report: dict[str, Any]) -> list[str]:
    """Per test: its threshold, the expected false alarms per flight hour there (from the
    extreme-value fit of its nominal block maxima) and the closest approach of the data held
    out of the fit to the threshold calibrated without it (1.00 would be a false alarm)."""
    budget = report.get("false_alarms")
    if not budget:
        return []
    lines = [
        f"  false alarms: {budget['asked_per_hour']:g} per flight hour asked for all tests "
        f"together, {budget['expected_per_hour']:.3f} expected (blocks of "
        f"{budget['block_s']:g} s; shape: {shape_rule(budget['shape_margin'])}); held-out: "
        "peak / threshold on the held-out data",
        f"  {'test':9s} {'part':28s} {'threshold':>10s} {'per hour':>10s} {'shape':>6s} "
        f"{'fitted':>6s} {'held-out':>9s}",
    ]
    for test, part, threshold, figures, heldout in _test_rows(report):
        if threshold is None or f"{test}_per_hour" not in figures:
            lines.append(f"  {test:9s} {part:28s} {'off':>10s}")
            continue
        rate, shape = figures[f"{test}_per_hour"], figures.get(f"{test}_tail_shape")
        fitted = figures.get(f"{test}_tail_shape_fitted")
        ratio = figures.get(heldout)
        lines.append(
            f"  {test:9s} {part:28s} {threshold:10.1f} "
            + (f"{rate:10.4f}" if rate is not None else f"{'floor':>10s}")
            + (f" {shape:6.2f}" if shape is not None else f" {'-':>6s}")
            + (f" {fitted:6.2f}" if fitted is not None else f" {'-':>6s}")
            + (f" {ratio:9.2f}" if ratio is not None else f" {'-':>9s}")
        )
    lines += _format_held_laws(report)
    if budget["tests_without_a_tail"]:
        lines.append(
            f"  ({budget['tests_without_a_tail']} test(s) had too few nominal blocks with a "
            "statistic to fit a tail: their threshold is the chi-square floor, no rate claimed)"
        )
    return lines
