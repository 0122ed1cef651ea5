"""Identify the command path (each servo output from the autopilot's demands) from nominal flight.

Least squares with a small ridge term on standardised regressors (scipy.linalg.lstsq), on the
steps where that servo's sample is fresh; the noise split into a white part sigma and a random
walk (the autopilot's integrators) from the variance of the residual's differences at two lags:
var(r(k+L) - r(k)) = 2 sigma^2 + L dt q^2. Thresholds are calibrated by running the online
detector itself (fdi_service.estimation.command_path) over the nominal data: the largest
statistic seen, times a margin, so nominal flight raises no alarm with that margin.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from fdi_service.estimation.command_path import (
    LAG_STEPS,
    ChannelModel,
    CommandPathDetector,
    CommandPathModel,
    PairModel,
    regressors,
)

#: The throttle is tested one-sided: an engine failure gives less thrust, never more.
ONE_SIDED = {"throttle": "low"}
SIGMA_FLOOR_US = 2.0  # below PWM quantisation no output is that repeatable
RIDGE = 1e-3


@dataclass(frozen=True)
class FlightArrays:
    """One log (or segment) on the grid: signals and servo channels by name, NaN = absent."""

    name: str
    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]  # channel -> PWM us
    fresh: dict[str, np.ndarray]  # channel or signal -> bool: its sample arrived in that step
    use: np.ndarray  # bool: steps inside the nominal segments asked for

    def select(self, mask: np.ndarray) -> FlightArrays:
        return replace(self, use=self.use & mask)


def regressor_matrix(flight: FlightArrays, names: Sequence[str]) -> np.ndarray:
    """phi(k) for every step (rows): :func:`regressors` of the online detector on arrays."""
    lagged = {}
    for name in names:
        kind, _, base = name.rpartition(":")
        if kind == "lag":
            values = flight.signals[base]
            lagged[base] = np.full_like(values, math.nan)
            lagged[base][LAG_STEPS:] = values[:-LAG_STEPS]
    return regressors(names, flight.signals, lagged)


ENVELOPE_QUANTILE = 0.001  # each side; the range is widened by ENVELOPE_WIDEN of its width
ENVELOPE_WIDEN = 0.5


def envelope(
    flights: Sequence[FlightArrays], names: Sequence[str]
) -> tuple[tuple[float, float], ...]:
    """Per regressor, the range the nominal data covers (0.1 %..99.9 %), widened by half of it."""
    rows = []
    for flight in flights:
        phi = regressor_matrix(flight, names)
        rows.append(phi[flight.use & np.all(np.isfinite(phi), axis=1)])
    data = np.vstack(rows)
    low, high = np.quantile(data, [ENVELOPE_QUANTILE, 1 - ENVELOPE_QUANTILE], axis=0)
    pad = ENVELOPE_WIDEN * (high - low)
    return tuple((float(a - w), float(b + w)) for a, b, w in zip(low, high, pad, strict=True))


def in_modes(flight: FlightArrays, modes: Sequence[int]) -> np.ndarray:
    mode = flight.signals.get("mode")
    if not modes or mode is None:
        return np.ones(len(flight.time_s), dtype=bool)
    return np.isin(np.nan_to_num(mode, nan=-1).astype(int), list(modes))


def fit_channel(
    flights: Sequence[FlightArrays], name: str, regressors: Sequence[str], dt: float
) -> tuple[ChannelModel, dict[str, float]]:
    xs, ys, residual_runs = [], [], []
    for flight in flights:
        phi = regressor_matrix(flight, regressors)
        y = flight.outputs[name]
        ok = flight.use & flight.fresh[name] & np.isfinite(y) & np.all(np.isfinite(phi), axis=1)
        xs.append(phi[ok])
        ys.append(y[ok])
    x, y = np.vstack(xs), np.concatenate(ys)
    if len(y) < 3 * x.shape[1]:
        raise ValueError(f"{name}: only {len(y)} usable servo samples in the nominal data")
    scale = np.where(x.std(axis=0) > 0, x.std(axis=0), 1.0)
    scale[0] = 1.0  # the bias column
    xs_ = x / scale
    augmented = np.vstack([xs_, math.sqrt(RIDGE * len(y)) * np.eye(x.shape[1])[1:]])
    target = np.concatenate([y, np.zeros(x.shape[1] - 1)])
    solution, *_ = scipy.linalg.lstsq(augmented, target)
    theta = solution / scale
    for flight in flights:  # residual time series per flight, for the noise split
        phi = regressor_matrix(flight, regressors)
        out = flight.outputs[name]
        ok = flight.use & flight.fresh[name] & np.isfinite(out) & np.all(np.isfinite(phi), axis=1)
        residual_runs.append((flight.time_s[ok], out[ok] - phi[ok] @ theta))
    sigma, drift = _noise_split(residual_runs)
    channel = ChannelModel(
        name=name,
        theta=theta,
        sigma=max(sigma, SIGMA_FLOOR_US),
        drift=drift,
        direction=ONE_SIDED.get(name, "both"),
    )
    static = y - x @ theta
    return channel, {"samples": len(y), "static_residual_std_us": float(static.std())}


def _noise_split(runs: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float]:
    """White sigma and random-walk q (per sqrt(s)) from lag-1 and lag-L difference variances."""
    short, long_, gaps = [], [], []
    lag = 10
    for times, residual in runs:
        if len(residual) <= lag:
            continue
        short.append(np.diff(residual))
        long_.append(residual[lag:] - residual[:-lag])
        gaps.append((np.median(np.diff(times)), np.median(times[lag:] - times[:-lag])))
    if not short:
        return SIGMA_FLOOR_US, 1.0
    v1 = float(np.var(np.concatenate(short)))
    v_lag = float(np.var(np.concatenate(long_)))
    t1, t_lag = (float(np.median([g[i] for g in gaps])) for i in (0, 1))
    q2 = max((v_lag - v1) / max(t_lag - t1, 1e-6), 0.0)
    sigma2 = max((v1 - q2 * t1) / 2.0, SIGMA_FLOOR_US**2)
    return math.sqrt(sigma2), max(math.sqrt(q2), 1e-3)


@dataclass(frozen=True)
class DetectorRun:
    """The online detector's statistics at every step of one flight (NaN where untested)."""

    residual: np.ndarray  # steps x channels
    frozen: np.ndarray  # steps x channels
    pair: np.ndarray  # steps x pairs
    response: np.ndarray  # steps x response states


PAIR_SIGMA_FLOOR_US = 1.0  # PWM is whole microseconds: a rounding step between the two outputs
PAIR_MAX_RELATIVE_RMS = 0.05  # a pair disagrees by under 5 % of the outputs' own motion
PAIR_MIN_SAMPLES = 100


def fit_pairs(flights: Sequence[FlightArrays], channels: Sequence[str]) -> tuple[PairModel, ...]:
    """Outputs the autopilot drives from one command: ``second = gain * first + offset`` (least
    squares) with a disagreement under PAIR_MAX_RELATIVE_RMS of the second's spread."""
    pairs = []
    for first, second in itertools.combinations(channels, 2):
        xs, ys = [], []
        for flight in flights:
            x, y = flight.outputs[first], flight.outputs[second]
            ok = flight.use & flight.fresh[first] & flight.fresh[second]
            ok &= np.isfinite(x) & np.isfinite(y)
            xs.append(x[ok])
            ys.append(y[ok])
        x, y = np.concatenate(xs), np.concatenate(ys)
        if len(y) < PAIR_MIN_SAMPLES or min(x.std(), y.std()) < SIGMA_FLOOR_US:
            continue
        design = np.column_stack([x, np.ones_like(x)])
        (gain, offset), *_ = scipy.linalg.lstsq(design, y)
        rms = float(np.std(y - design @ (gain, offset)))
        if rms <= PAIR_MAX_RELATIVE_RMS * float(y.std()):
            sigma = max(rms, PAIR_SIGMA_FLOOR_US)
            pairs.append(PairModel(first, second, float(gain), float(offset), sigma))
    return tuple(pairs)


def run_detector(model: CommandPathModel, flight: FlightArrays) -> DetectorRun:
    """Run the online detector over a flight, as the monitor would."""
    detector = CommandPathDetector(model)
    names = tuple(flight.signals)
    n, m = len(flight.time_s), len(model.channels)
    untested = lambda columns: np.full((n, columns), math.nan)  # noqa: E731
    states = 0 if model.response is None else len(model.response.states)
    run = DetectorRun(untested(m), untested(m), untested(len(model.pairs)), untested(states))
    for k in range(n):
        if not flight.use[k]:
            if k and flight.use[k - 1]:
                detector.reset()  # a segment boundary: the tests start again
            continue
        signals = {name: float(flight.signals[name][k]) for name in names}
        outputs = {c: float(flight.outputs[c][k]) for c in flight.outputs}
        fresh = {c: bool(flight.fresh[c][k]) for c in flight.fresh}
        step = detector.step(signals, outputs, fresh)
        if step.observable:
            run.residual[k], run.frozen[k] = step.residual_stat, step.frozen_stat
        if states:  # tested from the start-up on, inside the envelope or not (see detector)
            run.response[k] = step.response_stat
        if step.pair_stat.size:
            run.pair[k] = step.pair_stat
    return run


RESIDUAL_TEST_MAX_RATIO = 2.0


def residual_test_holds(channel: ChannelModel, multi_step_rms: float) -> bool:
    """The residual test needs a model that predicts the output over the test's delay to within
    a small multiple of its white noise (sqrt 2 sigma for a perfect model). Where the held-out
    multi-step error is larger (ArduPlane's TECS throttle: 52 us against 12.6 us of noise on
    ALFA) the loop's own fast transients exceed any threshold that a failure would cross, so
    only the frozen test runs on that channel."""
    return not multi_step_rms > RESIDUAL_TEST_MAX_RATIO * math.sqrt(2.0) * channel.sigma


def calibrate(
    model: CommandPathModel,
    flights: Sequence[FlightArrays],
    margin: float,
    residual_margin: float,
    multi_step_rms: dict[str, float] | None = None,
    response_margin: float = 5.0,
) -> tuple[CommandPathModel, dict[str, dict[str, float]]]:
    """Thresholds = a margin x the largest nominal statistic (with chi-square / 6-sigma floors).

    The residual test gets the wider margin: its nominal peaks come from the loop's own fast
    transients (a TECS throttle cut, a gust), which a flight not seen in the fit may exceed;
    the frozen test's statistic is small in nominal flight by construction. The response
    test's (fdi_service.estimation.response) peaks are gusts and manoeuvres beyond the linear
    model: ``response_margin``.
    """
    from scipy.special import chdtri

    multi_step_rms = multi_step_rms or {}
    floor_residual = float(chdtri(model.window, 1e-6))
    floor_frozen = float(chdtri(model.frozen_samples - 1, 1e-6))
    floor_pair = float(chdtri(1, 1e-6))  # each sample of the pair's window on its own
    peaks = np.zeros((2, len(model.channels)))
    pair_peaks = np.zeros(len(model.pairs))
    response_peaks = np.zeros(len(model.response_thresholds))
    for flight in flights:
        run = run_detector(model, flight)
        peaks[0] = np.fmax(peaks[0], _peak(run.residual))
        peaks[1] = np.fmax(peaks[1], _peak(run.frozen))
        pair_peaks = np.fmax(pair_peaks, _peak(run.pair))
        response_peaks = np.fmax(response_peaks, _peak(run.response))
    channels, figures = [], {}
    for i, channel in enumerate(model.channels):
        threshold = max(residual_margin * peaks[0, i], floor_residual)
        if not residual_test_holds(channel, multi_step_rms.get(channel.name, math.nan)):
            threshold = math.inf  # the loop moves faster than the model follows (see below)
        frozen_threshold = max(margin * peaks[1, i], floor_frozen)
        channels.append(replace(channel, threshold=threshold, frozen_threshold=frozen_threshold))
        figures[channel.name] = {
            "nominal_peak_residual": float(peaks[0, i]),
            "nominal_peak_frozen_sigma": float(peaks[1, i]),
        }
    pairs = []
    for pair, peak in zip(model.pairs, pair_peaks, strict=True):
        pairs.append(replace(pair, threshold=max(margin * float(peak), floor_pair)))
        figures[pair_label(pair)] = {"nominal_peak_pair": float(peak)}
    response = model.response
    if response is not None:
        floor_response = float(chdtri(1, 1e-6))
        fitted = ~np.isinf(response.thresholds)  # a state without a row has no test
        thresholds = np.where(
            fitted, np.fmax(response_margin * response_peaks, floor_response), math.inf
        )
        response = response.with_thresholds(thresholds)
        for state, peak in zip(response.states, response_peaks, strict=True):
            figures[f"response:{state}"] = {"nominal_peak_response": float(peak)}
    calibrated = replace(model, channels=tuple(channels), pairs=tuple(pairs), response=response)
    return calibrated, figures


RESPONSE_HELD_OUT_MAX_RATIO = 0.5  # held-out peak / threshold a response test may reach


def response_generalises(
    model: CommandPathModel,
    train: Sequence[FlightArrays],
    held: Sequence[FlightArrays],
    margin: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(holds, ratio) per response state: thresholds calibrated on ``train`` with ``model``
    (identified on it), then the largest statistic on ``held`` over them. A state whose
    held-out data comes within RESPONSE_HELD_OUT_MAX_RATIO of its threshold (2.5 times the
    training peak, at the margin of 5) does not generalise from this much data: its test is
    left off rather than raise false alarms on the next flight."""
    from scipy.special import chdtri

    bare = replace(model, channels=(), pairs=())  # the response test alone, armed as online
    peaks = [np.zeros(len(model.response_thresholds)) for _ in range(2)]
    for side, flights in enumerate((train, held)):
        for flight in flights:
            peaks[side] = np.fmax(peaks[side], _peak(run_detector(bare, flight).response))
    thresholds = np.fmax(margin * peaks[0], float(chdtri(1, 1e-6)))
    ratio = peaks[1] / thresholds
    return ratio <= RESPONSE_HELD_OUT_MAX_RATIO, ratio


def pair_label(pair: PairModel) -> str:
    return f"{pair.first}+{pair.second}"


def _peak(statistics: np.ndarray) -> np.ndarray:
    """Per column, the largest statistic (0 where none was tested)."""
    if statistics.shape[0] == 0:
        return np.zeros(statistics.shape[1])
    return np.nanmax(np.nan_to_num(statistics, nan=0.0), axis=0)
