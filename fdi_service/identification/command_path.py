"""Identify the command path (each servo output from the autopilot's demands) from nominal flight.

Least squares with a small ridge term on standardised regressors (scipy.linalg.lstsq), on the
steps where that servo's sample is fresh; the noise split into a white part sigma and a random
walk (the autopilot's integrators) from the variance of the residual's differences at two lags:
var(r(k+L) - r(k)) = 2 sigma^2 + L dt q^2. Thresholds are calibrated by running the online
detector itself (fdi_service.estimation.command_path) over the nominal data, each test for a
share of a stated false-alarm rate per flight hour by an extreme-value fit of its statistic's
block maxima (fdi_service.identification.thresholds).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.linalg

from fdi_service.estimation.command_path import (
    LAG_STEPS,
    ChannelModel,
    CommandPathDetector,
    CommandPathModel,
    PairModel,
    PreparedStep,
    regressors,
    tested_in,
)
from fdi_service.estimation.response import prepared_steps
from fdi_service.identification.thresholds import (
    BLOCK_S,
    SHAPE_SE_MARGIN,
    block_maxima,
    fit_tail,
)

#: The throttle is tested one-sided: an engine failure gives less thrust, never more.
ONE_SIDED = {"throttle": "low"}
# A one-sided output's frozen test counts only the part of each squared gap over (3 sigma)^2:
# the loop's prediction of a TECS throttle is a linear model of a loop that saturates and
# trades energy, and it stands within about 3 sigma of the output at idle in nominal descents.
FROZEN_ALLOWANCE_ONE_SIDED = 9.0
#: The throttle is predicted from the loop's own demands only (the energy errors, the pitch
#: demand, the bank): the aircraft's states respond to the throttle itself, so a fit on them
#: learns the closed loop backwards (the aircraft slowing "predicts" less throttle) and, after
#: an engine failure, pulls the prediction towards the idle the failure put out.
CHANNEL_REGRESSORS: dict[str, tuple[str, ...]] = {
    "throttle": (
        "bias",
        "nav_roll",
        "nav_pitch",
        "abs:roll",
        "aspd_error",
        "alt_error",
        "lag:nav_pitch",
        "lag:aspd_error",
        "lag:alt_error",
    ),
}
#: A one-sided output's floor (idle) is the lowest value of the nominal data where the output
#: sat in at least this many samples: a saturation leaves a mass point at the bottom. (Its
#: ceiling is the highest nominal value, wherever it sat: the top of the range identified.)
FLOOR_MIN_SAMPLES = 5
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
    start_s: float = math.nan  # the log's first message on its own clock (a .tlog's: UNIX time)

    def select(self, mask: np.ndarray) -> FlightArrays:
        return replace(self, use=self.use & mask)

    def whole(self) -> FlightArrays:
        """Every step of the log read, whatever was selected (a log's arrays are always the
        whole log's: segments and selections only narrow ``use``)."""
        return replace(self, use=np.ones(len(self.time_s), dtype=bool))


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
    """The steps of ``flight`` whose autopilot mode the tests of ``modes`` run in
    (:func:`fdi_service.estimation.command_path.tested_in`); every step without a mode signal."""
    mode = flight.signals.get("mode")
    if mode is None:
        return np.ones(len(flight.time_s), dtype=bool)
    return np.fromiter((tested_in(modes, m) for m in mode.tolist()), bool, len(mode))


def fit_channel(
    flights: Sequence[FlightArrays], name: str, regressors: Sequence[str], dt: float
) -> tuple[ChannelModel, dict[str, float]]:
    """The output ``name`` over ``regressors`` (theta over all of them; a channel of
    CHANNEL_REGRESSORS is fitted on its own subset, the others' entries 0), its noise split, its
    direction and, one-sided, its floor (FLOOR_MIN_SAMPLES)."""
    allowed = CHANNEL_REGRESSORS.get(name)
    used = [i for i, r in enumerate(regressors) if allowed is None or r in allowed]
    xs, ys, residual_runs = [], [], []
    for flight in flights:
        phi = regressor_matrix(flight, regressors)
        y = flight.outputs[name]
        ok = flight.use & flight.fresh[name] & np.isfinite(y) & np.all(np.isfinite(phi), axis=1)
        xs.append(phi[ok][:, used])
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
    theta = np.zeros(len(regressors))
    theta[used] = solution / scale
    for flight in flights:  # residual time series per flight, for the noise split
        phi = regressor_matrix(flight, regressors)
        out = flight.outputs[name]
        ok = flight.use & flight.fresh[name] & np.isfinite(out) & np.all(np.isfinite(phi), axis=1)
        residual_runs.append((flight.time_s[ok], out[ok] - phi[ok] @ theta))
    sigma, drift = _noise_split(residual_runs)
    direction = ONE_SIDED.get(name, "both")
    channel = ChannelModel(
        name=name,
        theta=theta,
        sigma=max(sigma, SIGMA_FLOOR_US),
        drift=drift,
        direction=direction,
        floor=_floor(y) if direction == "low" else math.nan,
        ceiling=float(y.max()) if direction == "low" else math.nan,
        frozen_allowance=FROZEN_ALLOWANCE_ONE_SIDED if direction == "low" else 0.0,
    )
    static = y - x @ theta[used]
    return channel, {"samples": len(y), "static_residual_std_us": float(static.std())}


def _floor(outputs: np.ndarray) -> float:
    """The lowest nominal output if the output sat there in FLOOR_MIN_SAMPLES samples (a
    saturation), else NaN: an output that merely passed its lowest value has no known floor."""
    lowest = float(outputs.min())
    return lowest if int((outputs == lowest).sum()) >= FLOOR_MIN_SAMPLES else math.nan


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
    held: np.ndarray  # steps x channels: a surface's run of one value, at its fresh samples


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


def servo_rate(flights: Sequence[FlightArrays], channels: Sequence[str], dt: float) -> float:
    """Fresh servo samples a second over the flights' used steps of ``dt`` (one
    SERVO_OUTPUT_RAW carries every channel: the first channel's flags count them); NaN
    without any."""
    first = channels[0] if channels else ""
    samples = sum(int(np.sum(f.fresh[first] & f.use)) for f in flights if first in f.fresh)
    seconds = sum(int(np.sum(f.use)) for f in flights) * dt
    return samples / seconds if samples and seconds > 0 else math.nan


def run_detector(model: CommandPathModel, flight: FlightArrays) -> DetectorRun:
    """Run the online detector over a flight, as the monitor would: each used step's signals,
    outputs and fresh flags as the floats and flags of one step (those it reads beside the
    prepared rows), the tests started again at each segment boundary."""
    detector = CommandPathDetector(model)
    n, m = len(flight.time_s), len(model.channels)
    untested = lambda columns: np.full((n, columns), math.nan)  # noqa: E731
    states = 0 if model.response is None else len(model.response.states)
    run = DetectorRun(
        untested(m), untested(m), untested(len(model.pairs)), untested(states), untested(m)
    )
    used = np.flatnonzero(flight.use)
    signal_names, fresh_names = detector.prepared_reads
    rows = zip(
        used.tolist(),
        step_rows({k: flight.signals[k] for k in signal_names if k in flight.signals}, used, float),
        step_rows(flight.outputs, used, float),
        step_rows({k: flight.fresh[k] for k in fresh_names if k in flight.fresh}, used, bool),
        _prepared(model, flight),
        strict=True,
    )
    last = None
    observed: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []  # and held
    responses: list[tuple[int, np.ndarray]] = []
    paired: list[tuple[int, np.ndarray]] = []
    for k, signals, outputs, fresh, prepared in rows:
        if last is not None and k != last + 1:
            detector.reset()  # a segment boundary: the tests start again
        last = k
        step = detector.step(signals, outputs, fresh, prepared)
        if step.observable:
            observed.append((k, step.residual_stat, step.frozen_stat, step.held_stat))
        if states:  # tested from the start-up on, inside the envelope or not (see detector)
            responses.append((k, step.response_stat))
        if step.pair_stat.size and step.started:  # as the pair test judges (from start-up on)
            paired.append((k, step.pair_stat))
    _fill(observed, run.residual, run.frozen, run.held)
    _fill(responses, run.response)
    _fill(paired, run.pair)
    return run


def _fill(rows: list[tuple[Any, ...]], *arrays: np.ndarray) -> None:
    """Each row (step, then one value per array) written into ``arrays`` at its step, all at
    once rather than an indexed assignment per step."""
    if not rows:
        return
    steps, *values = zip(*rows, strict=True)
    for array, of_array in zip(arrays, values, strict=True):
        array[list(steps)] = np.array(of_array)


def _prepared(model: CommandPathModel, flight: FlightArrays) -> Iterator[PreparedStep]:
    """Each used step's phi(k) and response inputs, built per segment of used steps with numpy:
    the lagged regressors look back within the segment only, as the detector's own history
    does after the reset at the segment's start."""
    edges = np.flatnonzero(np.diff(np.r_[0, flight.use.astype(int), 0]))
    for start, end in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        signals = {name: values[start:end] for name, values in flight.signals.items()}
        outputs = {name: values[start:end] for name, values in flight.outputs.items()}
        lagged = {}
        for name in model.regressors:
            kind, _, base = name.rpartition(":")
            if kind == "lag" and base in signals:
                lagged[base] = np.full(end - start, math.nan)
                lagged[base][LAG_STEPS:] = signals[base][:-LAG_STEPS]
        phi = np.broadcast_to(
            regressors(model.regressors, signals, lagged), (end - start, len(model.regressors))
        )
        complete = np.isfinite(phi).all(axis=1).tolist()
        if model.response is None:
            response: Iterator[Any] = itertools.repeat(None)
        else:
            z, u, dynamic = prepared_steps(model.response, signals, outputs, end - start)
            response = zip(z, u, dynamic, strict=True)
        yield from zip(phi, complete, response, strict=False)


def step_rows(
    columns: dict[str, np.ndarray], steps: np.ndarray, kind: type
) -> Iterator[dict[str, Any]]:
    """One dict per step of ``steps``: each column's value there as a Python ``kind`` (what one
    step of the monitor's grid holds), built from lists taken once for the whole flight."""
    names = tuple(columns)
    if not names:  # no columns: an empty dict per step
        return map(dict, itertools.repeat((), len(steps)))
    values = [np.asarray(columns[name])[steps].astype(kind).tolist() for name in names]
    return map(dict, map(zip, itertools.repeat(names), zip(*values, strict=True)))


RESIDUAL_TEST_MAX_RATIO = 2.0


def residual_test_holds(channel: ChannelModel, multi_step_rms: float) -> bool:
    """The residual test needs a model that predicts the output over the test's delay to within
    a small multiple of its white noise (sqrt 2 sigma for a perfect model). Where the held-out
    multi-step error is larger (ArduPlane's TECS throttle: 52 us against 12.6 us of noise on
    ALFA) the loop's own fast transients exceed any threshold that a failure would cross, so
    only the frozen test runs on that channel."""
    return not multi_step_rms > RESIDUAL_TEST_MAX_RATIO * math.sqrt(2.0) * channel.sigma


@dataclass(frozen=True)
class _Test:
    """One test of the model: its kind, column, name in the report and chi-square floor."""

    kind: str  # "residual", "frozen", "held", "pair" or "response" (a DetectorRun field)
    column: int
    label: str  # the report's key: a channel, a pair label or "response:<state>"
    floor: float


def _tests(model: CommandPathModel, multi_step_rms: dict[str, float]) -> list[_Test]:
    """The tests that run: a residual test where its model holds (residual_test_holds), every
    frozen test, every pair's, and the response test of every state with a row."""
    from scipy.special import chdtri

    floors = {
        "residual": float(chdtri(model.window, 1e-6)),
        "frozen": float(chdtri(model.frozen_samples - 1, 1e-6)),
        "pair": float(chdtri(1, 1e-6)),  # each sample of the pair's window on its own
        "response": float(chdtri(1, 1e-6)),
    }
    tests = []
    for i, channel in enumerate(model.channels):
        if residual_test_holds(channel, multi_step_rms.get(channel.name, math.nan)):
            tests.append(_Test("residual", i, channel.name, floors["residual"]))
        tests.append(_Test("frozen", i, channel.name, floors["frozen"]))
        if channel.direction == "both":  # a surface (see estimation.command_path: held)
            tests.append(_Test("held", i, channel.name, HELD_MIN_SAMPLES))
    for j, pair in enumerate(model.pairs):
        tests.append(_Test("pair", j, pair_label(pair), floors["pair"]))
    if model.response is not None:
        for i, state in enumerate(model.response.states):
            if not np.isinf(model.response.thresholds[i]):  # a state without a row: no test
                tests.append(_Test("response", i, f"response:{state}", floors["response"]))
    return tests


def _shares(tests: Sequence[_Test], false_alarms_per_hour: float) -> dict[_Test, float]:
    """Each test's share of the rate: even among the tests, but a surface's frozen and held
    tests share one, as two tests of one hypothesis (its output stopped following the loop),
    so the held test leaves every other hypothesis its share."""
    held = {t.column for t in tests if t.kind == "held"}
    paired = lambda t: t.kind == "held" or (t.kind == "frozen" and t.column in held)  # noqa: E731
    share = false_alarms_per_hour / max(1, sum(t.kind != "held" for t in tests))
    return {t: share / 2.0 if paired(t) else share for t in tests}


def calibrate(
    model: CommandPathModel,
    flights: Sequence[FlightArrays],
    false_alarms_per_hour: float,
    multi_step_rms: dict[str, float] | None = None,
    block_s: float = BLOCK_S,
    shape_margin: float = SHAPE_SE_MARGIN,
) -> tuple[CommandPathModel, dict[str, dict[str, float | None]]]:
    """Thresholds for ``false_alarms_per_hour`` expected false alarms per flight hour in all.

    The rate is shared evenly among the tests that run (each gets the total over their
    number; a surface's frozen and held tests one share between them, :func:`_shares`), and
    each test's threshold is the quantile of the extreme-value law fitted to the maxima of its
    nominal statistic over blocks of ``block_s`` seconds, its shape raised by ``shape_margin``
    standard errors (fdi_service.identification.thresholds), never below its chi-square floor
    (the value white residuals would cross with probability 1e-6 per sample); the held test's
    is the run length of its geometric tail for its share (:func:`held_tail`).
    The detector itself is run over the nominal data, so the statistics are the ones the
    monitor computes online. A residual test whose model does not predict over the test's
    delay (residual_test_holds) does not run.

    Returns the model and, per test (by channel, pair label or "response:<state>"), the largest
    nominal statistic, the expected false alarms per hour at the threshold (None where too few
    nominal blocks had a statistic to fit a tail: no rate is claimed) and the tail's shape.
    """
    multi_step_rms = multi_step_rms or {}
    tests = _tests(model, multi_step_rms)
    runs = [run_detector(model, flight) for flight in flights]
    block_steps = max(1, round(block_s / model.dt))
    rates = _shares(tests, false_alarms_per_hour)
    thresholds = {
        "residual": np.full(len(model.channels), math.inf),
        "frozen": np.full(len(model.channels), math.inf),
        "held": np.full(len(model.channels), math.inf),
        "pair": np.full(len(model.pairs), math.inf),
        "response": np.array(model.response_thresholds, dtype=float),
    }
    figures: dict[str, dict[str, float | None]] = {}
    hours = sum(int(f.use.sum()) for f in flights) * model.dt / 3600.0
    for test in tests:
        if test.kind == "held":
            lengths = np.concatenate([run.held[:, test.column] for run in runs])
            outputs = np.concatenate([f.outputs[model.channels[test.column].name] for f in flights])
            held = held_tail(lengths, hours, rates[test], shape_margin, outputs)
            thresholds["held"][test.column] = held.samples
            figures.setdefault(test.label, {}).update(held.figures())
            continue
        maxima = np.concatenate(
            [
                block_maxima(getattr(run, test.kind)[:, test.column], flight.use, block_steps)
                for run, flight in zip(runs, flights, strict=True)
            ]
        )
        tail = fit_tail(maxima, block_steps * model.dt, shape_margin)
        threshold = tail.threshold(rates[test], test.floor)
        thresholds[test.kind][test.column] = threshold
        name = "frozen_sigma" if test.kind == "frozen" else test.kind
        figures.setdefault(test.label, {}).update(
            {
                f"nominal_peak_{name}": tail.largest,
                f"{test.kind}_per_hour": _finite(tail.rate_per_hour(threshold)),
                f"{test.kind}_tail_shape": _finite(tail.shape),
                f"{test.kind}_tail_shape_fitted": _finite(tail.fitted_shape),
                f"{test.kind}_blocks": tail.blocks,
            }
        )
    channels = [
        replace(
            c,
            threshold=thresholds["residual"][i],
            frozen_threshold=thresholds["frozen"][i],
            held_samples=thresholds["held"][i],
        )
        for i, c in enumerate(model.channels)
    ]
    pairs = [replace(p, threshold=thresholds["pair"][j]) for j, p in enumerate(model.pairs)]
    response = model.response
    if response is not None:
        response = response.with_thresholds(thresholds["response"])
    calibrated = replace(model, channels=tuple(channels), pairs=tuple(pairs), response=response)
    return calibrated, figures


def _finite(value: float) -> float | None:
    """None for a figure that is not a number (the reports are JSON)."""
    return float(value) if math.isfinite(value) else None


def expected_false_alarms(figures: dict[str, dict[str, float | None]]) -> tuple[float, int]:
    """(the sum of the tests' expected false alarms per hour, how many tests claim none: too
    few nominal blocks had a statistic to fit a tail) from :func:`calibrate`'s figures."""
    rates = [v for f in figures.values() for k, v in f.items() if k.endswith("_per_hour")]
    finite = [r for r in rates if r is not None]
    return float(sum(finite)), len(rates) - len(finite)


HELD_FROM = 2  # runs of one value are fitted from this length on (most samples differ: 1)
HELD_MIN_SAMPLES = 5.0  # the least run the held test takes for a stuck surface
HELD_MAX_SAMPLES = 100.0  # a surface that rests longer in nominal flight is not held-tested


@dataclass(frozen=True)
class RunLaw:
    """One kind of run's geometric tail (see :func:`held_tail`): the runs reaching HELD_FROM,
    the fitted chance a run goes on by one more sample, and the one used (raised by the
    margin)."""

    runs: int
    continuation: float
    cautious: float

    def per_hour(self, samples: float, hours: float) -> float:
        """Runs of this kind reaching ``samples`` per flight hour."""
        return (self.runs + 1) / hours * self.cautious ** (samples - HELD_FROM)


@dataclass(frozen=True)
class HeldTail:
    """The held test's fit (see :func:`held_tail`): the run length it fires at, the law of the
    runs away from the surface's rest value and that of the runs at it (None: no rest value
    seen), the rest value, and the expected false alarms per hour at the threshold."""

    samples: float  # inf: not tested
    elsewhere: RunLaw
    at_rest: RunLaw | None
    rest_us: float | None
    per_hour: float | None

    def figures(self) -> dict[str, float | None]:
        rest = self.at_rest
        return {
            "held_per_hour": self.per_hour,
            "held_runs": float(self.elsewhere.runs),
            "held_continuation": round(self.elsewhere.continuation, 4),
            "held_continuation_used": round(self.elsewhere.cautious, 4),
            "held_rest_us": self.rest_us,
            "held_rest_runs": None if rest is None else float(rest.runs),
            "held_rest_continuation": None if rest is None else round(rest.continuation, 4),
            "held_rest_continuation_used": None if rest is None else round(rest.cautious, 4),
        }


def held_tail(
    lengths: np.ndarray,
    hours: float,
    rate: float,
    margin: float,
    values: np.ndarray | None = None,
) -> HeldTail:
    """The held test's threshold for ``rate`` false alarms per flight hour, from a surface's
    nominal runs of one value (``lengths``: the run's length at each fresh sample, NaN where
    untested; ``values``: the output there).

    A run reaching k + 1 samples is one reaching k that went on, so past HELD_FROM the lengths
    of one kind of run are geometric: each sample continues the run with a chance rho (its
    maximum-likelihood estimate: the samples beyond HELD_FROM over those from it, with one of
    each added so that no data is no evidence), raised by ``margin`` standard errors as the
    tails' shapes are (identification.thresholds). There are two kinds: the runs at the
    surface's rest value (the output it takes most often, its trim: where the loop's output
    rounds to when there is nothing to correct, wings level in calm air) go on far more often
    than the others, and a single law fitted to both would take the rest runs' tail for the
    others' (on ALFA's ailerons rho 0.38 at 1500 us against 0.06 elsewhere; one law gave 8
    samples, where the rest runs alone reach it 0.4 times an hour). The threshold is the least
    run K >= HELD_MIN_SAMPLES whose rate, the two kinds' runs reaching HELD_FROM per hour each
    times its rho^(K - HELD_FROM), is under ``rate``; none (inf) over HELD_MAX_SAMPLES."""
    finite = np.isfinite(lengths)
    rest = _rest_value(values[finite]) if values is not None else None
    at_rest = finite & (values == rest) if rest is not None else np.zeros_like(finite)
    elsewhere = _run_law(lengths[finite & ~at_rest], margin)
    resting = _run_law(lengths[at_rest], margin) if rest is not None else None
    laws = [law for law in (elsewhere, resting) if law is not None]
    if not hours > 0 or any(law.cautious >= 1.0 for law in laws):
        return HeldTail(math.inf, elsewhere, resting, rest, None)
    per_hour = lambda k: sum(law.per_hour(k, hours) for law in laws)  # noqa: E731
    samples = HELD_MIN_SAMPLES
    while per_hour(samples) > rate:
        samples += 1.0
        if samples > HELD_MAX_SAMPLES:
            return HeldTail(math.inf, elsewhere, resting, rest, None)
    return HeldTail(samples, elsewhere, resting, rest, per_hour(samples))


def _run_law(lengths: np.ndarray, margin: float) -> RunLaw:
    """The geometric law of runs past HELD_FROM from the run lengths at each sample."""
    reached = lengths >= HELD_FROM
    trials = int(np.sum(reached))
    rho = (int(np.sum(lengths > HELD_FROM)) + 1) / (trials + 2)
    cautious = min(1.0, rho + margin * math.sqrt(rho * (1.0 - rho) / (trials + 2)))
    return RunLaw(int(np.sum(lengths == HELD_FROM)), rho, cautious)


def _rest_value(values: np.ndarray) -> float | None:
    """The output value taken most often (None without any; the least of equals)."""
    if not len(values):
        return None
    unique, counts = np.unique(values, return_counts=True)
    return float(unique[int(np.argmax(counts))])


RESPONSE_HELD_OUT_MAX_RATIO = 0.5  # held-out peak / threshold a response test may reach


def heldout_approach(
    model: CommandPathModel,
    train: Sequence[FlightArrays],
    held: Sequence[FlightArrays],
    false_alarms_per_hour: float,
    multi_step_rms: dict[str, float] | None = None,
    block_s: float = BLOCK_S,
    shape_margin: float = SHAPE_SE_MARGIN,
) -> dict[str, np.ndarray]:
    """Per test kind ("residual", "frozen", "held", "pair", "response"), per column: the largest
    statistic on ``held`` over the threshold calibrated on ``train`` with ``model`` (identified
    on it); 1.0 would have been a false alarm on data the calibration did not see (NaN: the test
    does not run or saw nothing)."""
    calibrated, _ = calibrate(
        model, train, false_alarms_per_hour, multi_step_rms, block_s, shape_margin
    )
    peaks: dict[str, np.ndarray] = {}
    for flight in held:
        run = run_detector(calibrated, flight)
        for kind in ("residual", "frozen", "held", "pair", "response"):
            peak = _peak(getattr(run, kind))
            peaks[kind] = np.fmax(peaks.get(kind, peak), peak)
    limits = {
        "residual": calibrated.residual_thresholds,
        "frozen": calibrated.frozen_thresholds,
        "held": calibrated.held_thresholds,
        "pair": calibrated.pair_thresholds,
        "response": calibrated.response_thresholds,
    }
    out = {}
    for kind, limit in limits.items():
        peak = peaks.get(kind, np.zeros(len(limit)))
        with np.errstate(invalid="ignore", divide="ignore"):
            out[kind] = np.where(np.isfinite(limit), peak / limit, math.nan)
    return out


def pair_label(pair: PairModel) -> str:
    return f"{pair.first}+{pair.second}"


def _peak(statistics: np.ndarray) -> np.ndarray:
    """Per column, the largest statistic (0 where none was tested)."""
    if statistics.shape[0] == 0:
        return np.zeros(statistics.shape[1])
    return np.nanmax(np.nan_to_num(statistics, nan=0.0), axis=0)
