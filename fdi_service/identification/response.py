"""Identify the aircraft's response (fdi_service.estimation.response) from nominal flight.

Each state's row of x(k+1) = A x(k) + B u(k) is a least-squares fit (scipy.linalg.lstsq, a
small ridge on standardised columns) on the measurements and the inputs smoothed alike without
phase lag (scipy.signal.filtfilt, a 2nd-order Butterworth at SMOOTHING_CUTOFF of the grid's
Nyquist rate; a linear relation holds between signals filtered alike). Smoothing takes most of
the gyro noise out of the regressors, not all: on the test's made-up aircraft the control power
comes out about 13 % short and a rate pole 0.86 for 0.80. Two-stage least squares with lagged
instruments was tried, and recovers the made-up aircraft to 3 %, but a reduced model of a real
aircraft (no angle of attack among its states) leaves an equation error correlated over
seconds, which the lagged instruments share: on the 6-DOF simulator it put the airspeed's pole
at 0.50 per step and named every engine loss an elevator fault. The fit kept is the one that
predicts best one step ahead, which is what the filter does.

What the smoothing took out is the sensor noise R; what the model leaves of the one-step
change, the process noise Q. The ridge keeps two outputs always driven alike (ALFA's two aileron
servos) from huge opposite powers, which would make their first few us of disagreement a huge
predicted response.

The rates' rows leave the airspeed out (many aircraft fly without a pitot: ALFA's September
and October logs send an airspeed of 0), so an absent airspeed costs only its own test. A state
with too few usable samples (no pitot at all) gets no row and no test.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from fdi_service.estimation.response import (
    KINEMATIC,
    STATES,
    ResponseModel,
    input_names,
    inputs,
    measured,
    propagate,
    speed,
)
from fdi_service.identification.command_path import FlightArrays

SMOOTHING_CUTOFF = 0.3  # of the Nyquist rate: 1.5 Hz at the 0.1 s grid
MIN_ROWS = 300  # usable steps a state's row needs (30 s at 0.1 s)
MIN_FLIGHT_ROWS = 100  # usable steps of one flight that count it among a row's flights (10 s)
MAX_GAP_STEPS = 10  # samples further apart than this are not interpolated between
MIN_SAMPLE_FRACTION = 0.1  # a state sampled in under this fraction of steps: cutoff as if 10 %
RIDGE = 1e-4  # of the standardised columns' sum of squares (see the module doc)


def smoothed(values: np.ndarray, cutoff: float = SMOOTHING_CUTOFF) -> np.ndarray:
    """Zero-phase low-pass through the finite samples, defined between them too (a 2.5 Hz
    attitude on a 10 Hz grid), but not across a gap of over MAX_GAP_STEPS (NaN there)."""
    finite = np.isfinite(values)
    out = np.full(len(values), math.nan)
    if finite.sum() < 20:
        return out
    index = np.flatnonzero(finite)
    out = _zero_phase(cutoff, np.interp(np.arange(len(values)), index, values[finite]))
    gap_after = np.diff(index) > MAX_GAP_STEPS
    for start, end in zip(index[:-1][gap_after], index[1:][gap_after], strict=True):
        out[start + 1 : end] = math.nan
    out[: index[0]] = out[index[-1] + 1 :] = math.nan
    return out


@functools.lru_cache(maxsize=64)
def _low_pass(cutoff: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The second-order Butterworth filter of :func:`smoothed` (b, a) and its steady state per
    unit input (scipy.signal.lfilter_zi), designed once per cutoff: an identification smooths
    every column of every flight with the same few."""
    import scipy.signal  # here: the signal package takes a second to import (it loads stats)

    b, a = scipy.signal.butter(2, cutoff)
    zi = scipy.signal.lfilter_zi(b, a)
    for array in (b, a, zi):
        array.flags.writeable = False  # shared between calls
    return b, a, zi


def _zero_phase(cutoff: float, x: np.ndarray) -> np.ndarray:
    """``x`` filtered forward and back by :func:`_low_pass` (no phase lag), as
    scipy.signal.filtfilt does by default, with the filter's steady state designed once
    instead of on every call: each end extended by its point reflection over 3 x the filter's
    order + 1 samples, and each pass started in the steady state of its first sample."""
    import scipy.signal

    b, a, zi = _low_pass(cutoff)
    edge = 3 * max(len(a), len(b))
    if len(x) <= edge:
        raise ValueError(f"a zero-phase filter needs over {edge} samples, got {len(x)}")
    before = 2 * x[0] - x[edge:0:-1]
    after = 2 * x[-1] - x[-2 : -(edge + 2) : -1]
    extended = np.concatenate((before, x, after))
    forward, _ = scipy.signal.lfilter(b, a, extended, zi=zi * extended[0])
    backward, _ = scipy.signal.lfilter(b, a, forward[::-1], zi=zi * forward[-1])
    return backward[::-1][edge:-edge]


def state_columns(i: int) -> list[int]:
    """The states in row i of A: the rates' rows leave the airspeed out (see module doc) and
    the attitude (it enters u as gravity); the airspeed's row takes the rates and itself."""
    rates = [STATES.index(n) for n in ("p", "q", "r")]
    return [*rates, i] if STATES[i] == "airspeed" else rates


def _samples(flight: FlightArrays, name: str) -> np.ndarray:
    """A state's measurements in the steps they arrived (NaN between): the grid holds a 2.5 Hz
    attitude over four steps, and smoothing the held steps would blur it into false noise."""
    values = measured(flight.signals, name)
    fresh = flight.fresh.get(name)
    return values if fresh is None else np.where(fresh, values, math.nan)


@dataclass
class _Flight:
    """One flight's measurements (fresh samples only), inputs, and their smoothed versions.

    The rows are fitted on states and inputs smoothed alike, at SMOOTHING_CUTOFF of the grid's
    Nyquist rate (a linear relation holds between signals filtered by the same filter, not
    between a filtered state and a raw input, which would shrink B by what the filter takes
    out). The noise R of a state is measured at SMOOTHING_CUTOFF of its own samples' Nyquist
    rate instead: a 2.5 Hz airspeed smoothed at 1.5 Hz keeps all its noise.
    """

    flight: FlightArrays
    raw: np.ndarray  # steps x states, NaN where no sample arrived
    u: np.ndarray  # steps x inputs, as the monitor builds them
    states: np.ndarray  # smoothed at SMOOTHING_CUTOFF
    u_smooth: np.ndarray  # the same

    @classmethod
    def of(cls, flight: FlightArrays, names: Sequence[str], speed_ref: float) -> _Flight:
        raw = np.column_stack([_samples(flight, name) for name in STATES])
        u = inputs(names, flight.signals, flight.outputs, speed_ref)
        states = np.column_stack([smoothed(raw[:, i]) for i in range(len(STATES))])
        u_smooth = np.column_stack([smoothed(u[:, j]) for j in range(u.shape[1])])
        return cls(flight, raw, u, states, u_smooth)

    def noise_samples(self, i: int) -> np.ndarray:
        """What smoothing at its own samples' cutoff takes out of state i's fresh samples."""
        finite = np.isfinite(self.raw[:, i])
        rate = finite[self.flight.use].mean() if self.flight.use.any() else 1.0
        cutoff = SMOOTHING_CUTOFF * float(np.clip(rate, MIN_SAMPLE_FRACTION, 1.0))
        error = (self.raw[:, i] - smoothed(self.raw[:, i], cutoff))[self.flight.use]
        return error[np.isfinite(error)]

    def second_differences(self, i: int) -> np.ndarray:
        """Second differences of state i's consecutive fresh samples (in the used steps)."""
        values = self.raw[:, i][self.flight.use]
        values = values[np.isfinite(values)]
        return values[2:] - 2.0 * values[1:-1] + values[:-2]


def _rows(flight: FlightArrays, smooth: np.ndarray, u: np.ndarray, i: int) -> np.ndarray:
    """Steps k whose (x(k), u(k)) -> x_i(k+1) is usable for row i."""
    use = flight.use[:-1] & flight.use[1:]
    regressors = np.hstack([smooth[:, state_columns(i)], u])[:-1]
    return use & np.all(np.isfinite(regressors), axis=1) & np.isfinite(smooth[1:, i])


def _ridge(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares with a small ridge on the standardised columns (the bias not shrunk)."""
    spread = x.std(axis=0)
    scale = np.where(spread > 0, spread, 1.0)
    penalty = math.sqrt(RIDGE * len(y)) * np.eye(x.shape[1])[spread > 0]
    augmented = np.vstack([x / scale, penalty])
    solution, *_ = scipy.linalg.lstsq(augmented, np.concatenate([y, np.zeros(len(penalty))]))
    return solution / scale


def fit_response(
    flights: Sequence[FlightArrays],
    channels: Sequence[str],
    dt: float,
    window: int,
    isolation_steps: int,
) -> tuple[ResponseModel, dict[str, dict[str, float]]]:
    """The response model (thresholds still to be calibrated) and per-state fit figures."""
    names = input_names(channels)
    speeds = np.concatenate([speed(f.signals)[f.use] for f in flights])
    speeds = speeds[np.isfinite(speeds)]
    if not len(speeds):
        raise ValueError("no airspeed or groundspeed in flight: the response cannot be fitted")
    speed_ref = float(np.median(speeds))
    data = [_Flight.of(flight, names, speed_ref) for flight in flights]
    n, m = len(STATES), len(names)
    a, b = np.zeros((n, n)), np.zeros((n, m))
    fitted = np.zeros(n, dtype=bool)
    flights_of = np.zeros(n, dtype=int)  # flights with MIN_FLIGHT_ROWS usable steps a row
    for i, state in enumerate(STATES):
        if state in KINEMATIC:
            a[i, i], fitted[i] = 1.0, True  # plus the kinematics, each step (transition)
            continue
        columns = state_columns(i)
        xs, ys = [], []
        for record in data:
            smooth, u = record.states, record.u_smooth
            ok = _rows(record.flight, smooth, u, i)
            flights_of[i] += int(ok.sum()) >= MIN_FLIGHT_ROWS
            xs.append(np.hstack([smooth[:, columns], u])[:-1][ok])
            ys.append(smooth[1:, i][ok])
        x, y = np.vstack(xs), np.concatenate(ys)
        if len(y) >= MIN_ROWS:
            theta = _ridge(x, y)
            a[i, columns], b[i], fitted[i] = theta[: len(columns)], theta[len(columns) :], True
    model = ResponseModel(
        dt=dt,
        states=STATES,
        inputs=names,
        a=a,
        b=b,
        process_std=np.ones(n),
        noise_std=np.ones(n),
        speed_ref=speed_ref,
        window=window,
        isolation_steps=isolation_steps,
        thresholds=np.where(fitted, math.nan, math.inf),  # inf: no row, no test
    )
    model, figures = _noise(model, data)
    for i, state in enumerate(STATES):
        if state not in KINEMATIC:
            figures[state]["flights"] = int(flights_of[i])
    return model, figures


def _noise(
    model: ResponseModel, data: Sequence[_Flight]
) -> tuple[ResponseModel, dict[str, dict[str, float]]]:
    """Q and R per state (a white sequence's power is spread evenly over the band). R: what
    smoothing at SMOOTHING_CUTOFF of a state's own band takes out of its fresh samples, over
    1 - SMOOTHING_CUTOFF, or the second-difference estimate where that is smaller (both count
    signal as noise where the signal is fast: the smoothing where it is fast for the cutoff, a
    2.5 Hz attitude in a turn; the differences where it is fast between samples); Q: what the
    model leaves of the smoothed one-step change, the process noise below the cutoff, so over
    SMOOTHING_CUTOFF."""
    steps, samples = [], []
    for record in data:
        smooth, u = record.states, record.u_smooth
        use = record.flight.use[:-1] & record.flight.use[1:]
        use &= np.all(np.isfinite(u[:-1]), axis=1) & np.all(np.isfinite(smooth[:-1, :3]), axis=1)
        steps.append((smooth[1:] - propagate(model, np.nan_to_num(smooth[:-1]), u[:-1]))[use])
        samples.append([record.noise_samples(i) for i in range(len(STATES))])
    step_errors = np.vstack(steps)
    process, noise, figures = np.ones(len(STATES)), np.ones(len(STATES)), {}
    for i, state in enumerate(STATES):
        process_samples = step_errors[:, i][np.isfinite(step_errors[:, i])]
        noise_samples = np.concatenate([per_state[i] for per_state in samples])
        figures[state] = {"samples": len(noise_samples)}
        if np.isinf(model.thresholds[i]) or len(process_samples) < MIN_ROWS:
            continue
        process[i] = float(np.std(process_samples)) / math.sqrt(SMOOTHING_CUTOFF)
        noise[i] = min(
            float(np.std(noise_samples)) / math.sqrt(1.0 - SMOOTHING_CUTOFF),
            _difference_noise(np.concatenate([r.second_differences(i) for r in data])),
        )
        figures[state].update({"process_std": process[i], "noise_std": noise[i]})
    return replace(model, process_std=process, noise_std=noise), figures


def _difference_noise(second_differences: np.ndarray) -> float:
    """White noise sigma from second differences of the samples (var = 6 sigma^2 where the
    signal itself is smooth between samples), by the median, so the manoeuvres, where it is
    not, do not count: 1.4826 median |d2| / sqrt(6)."""
    if not len(second_differences):
        return math.inf
    return float(1.4826 * np.median(np.abs(second_differences)) / math.sqrt(6.0))


def prediction_errors(
    model: ResponseModel, flights: Sequence[FlightArrays], horizon: int
) -> dict[str, dict[int, float]]:
    """Per state: RMS error of the 1-step and ``horizon``-step predictions from the smoothed
    state (the measured inputs applied), against the measurement, on the flights given."""
    errors: dict[str, dict[int, list[np.ndarray]]] = {s: {1: [], horizon: []} for s in model.states}
    for flight in flights:
        record = _Flight.of(flight, model.inputs, model.speed_ref)
        raw, u, smooth = record.raw, record.u, record.states
        prediction = np.where(np.isfinite(smooth), smooth, 0.0)  # an absent airspeed: its
        for step in range(1, horizon + 1):  # own row only, and no target to score it on
            prediction = propagate(model, prediction[:-1], u[step - 1 : len(u) - 1])
            if step not in (1, horizon):
                continue
            target = raw[step:]
            span = flight.use[: len(target)] & flight.use[step:]
            for i, name in enumerate(model.states):
                good = span & np.isfinite(target[:, i]) & np.isfinite(prediction[:, i])
                errors[name][step].append(target[good, i] - prediction[good, i])
    out = {}
    for name, by_step in errors.items():
        out[name] = {}
        for step, parts in by_step.items():
            values = np.concatenate(parts) if parts else np.zeros(0)
            out[name][step] = float(np.sqrt(np.mean(values**2))) if len(values) else math.nan
    return out
