"""The autopilot's command path as actuator hypotheses: is each servo output doing what the
autopilot's own loop asks of it? (Pure numpy, no I/O.)

ALFA-style failures are injected inside the autopilot, so the logged servo output is the one
*after* the failure, and an aircraft model driven by it sees a consistent aircraft. What gives
the failure away is the command path: an output that stops following the loop (throttle at idle
in cruise, a surface frozen while the roll demand swings). Each servo output y_c is predicted
from the autopilot's demands and the aircraft's state (the regressors phi, see
:func:`regressors`), identified from nominal flight:

    y_c(k) = theta_c' phi(k) + b_c(k) + e_c(k),   b_c random walk (q_c), e_c ~ N(0, sigma_c^2)

b_c follows the autopilot's integrators and trims. A scalar Kalman filter per channel gives the
innovation nu = y - theta' phi - b with variance S = P + sigma^2 (the paper's eq. 18 NQI, one
channel at a time); two tests per channel (three for a surface) run on the steps where a servo
sample is fresh:

- residual: the sum of nu^2/S over the last ``window`` fresh samples exceeds ``threshold``
  (one-sided for the throttle: only less thrust than the loop asks for is an engine failure);
- frozen: the output has not changed for ``frozen_samples`` fresh samples (b held meanwhile) and
  stands more than ``frozen_threshold`` innovation sigmas from the loop's prediction (a surface
  stuck while the loop drives it, a throttle at idle while the loop asks for power); an output
  at its identified floor (idle) counts from its first sample there, and a one-sided output's
  samples count only what their squared gap has over its ``frozen_allowance``;
- held: a surface (a channel tested both ways) repeats one PWM value for ``held_samples`` fresh
  samples in a row, wherever the prediction stands: a surface under a loop moves by a
  microsecond or more between samples, so a long run of one value is itself the evidence (an
  elevator stuck at neutral while the loop asks for about neutral).

A third test runs on pairs of outputs the autopilot drives from one command (on ALFA's Carbon Z
both aileron outputs carry the same PWM in every nominal sample): ``second = gain * first +
offset`` holds to within sigma, so the two disagreeing in ``pair_samples`` fresh samples in a
row is a failure of one of them, before the loop's demand has to move. The one named is the
output that froze while the other moved, else the one further from its own prediction.

Where the airframe has an aircraft-response model (fdi_service.estimation.response), a fourth
test runs beside these every step: does the aircraft do what the outputs ask? It sees what
leaves the outputs following the loop (a failure after the servo, a sensor fault) and names
it, actuator or sensor, by its GLR; it is armed after the same start-up, but not held to the
command path's envelope (a failure takes the loop's demands out of it, not the aircraft out
of its physics).

Thresholds are set by the identification from the nominal data, for a stated false-alarm rate
per flight hour (fdi_service.identification.thresholds). A detection names the part (the
channel with the largest statistic over its threshold) and is held: the output of a failed
actuator looking normal again is not the fault being gone.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from operator import le
from typing import Any

import numpy as np

from fdi_service.estimation.adaptive_pair import PairStep
from fdi_service.estimation.config import SupervisorConfig
from fdi_service.estimation.response import ResponseDetector, ResponseModel

#: The signal grid's flag of a step whose servo message followed a lost one
#: (fdi_service.identification.signals), by name: the estimation does not import the shell.
LOST_SERVO_SAMPLE = "lost_servo_sample"

#: Regressors, built from the named signals; "abs:x" is |x|, "lag:x" is x three steps earlier.
REGRESSORS: tuple[str, ...] = (
    "bias",
    "nav_roll",
    "nav_pitch",
    "roll",
    "pitch",
    "abs:roll",
    "p",
    "q",
    "r",
    "aspd_error",
    "alt_error",
    "climb",
    "lag:nav_roll",
    "lag:nav_pitch",
    "lag:roll",
    "lag:pitch",
    "lag:aspd_error",
    "lag:alt_error",
)
LAG_STEPS = 3


def needed_signals(regressors: Sequence[str]) -> tuple[str, ...]:
    names = []
    for name in regressors:
        base = name.split(":", 1)[-1]
        if base != "bias" and base not in names:
            names.append(base)
    return tuple(names)


def _column(name: str, current: Mapping[str, Any], lagged: Mapping[str, Any]) -> Any:
    kind, _, base = name.rpartition(":")
    if name == "bias":
        return 1.0
    if kind == "abs":
        return np.abs(current.get(base, math.nan))
    if kind == "lag":
        return lagged.get(base, math.nan)
    return current.get(name, math.nan)


def regressors(
    names: Sequence[str], current: Mapping[str, Any], lagged: Mapping[str, Any]
) -> np.ndarray:
    """phi for the regressor ``names`` from this step's and the lagged step's signals.

    Floats give phi(k) of one step (the online detector); arrays give one row per step (the
    identification), so both build exactly the same columns.
    """
    columns = [_column(name, current, lagged) for name in names]
    if all(np.ndim(column) == 0 for column in columns):
        return np.array(columns, dtype=float)
    return np.stack(np.broadcast_arrays(*columns), axis=-1).astype(float)


def step_regressors(
    plan: Sequence[tuple[str, str]], current: Mapping[str, float], lagged: Mapping[str, float]
) -> list[float]:
    """phi(k) of one step from floats, by a plan of (kind, base) per regressor
    (:func:`regressor_plan`): the columns of :func:`regressors` without an array per column
    (the online detector builds this every step)."""
    row = []
    for kind, base in plan:
        if kind == "bias":
            row.append(1.0)
        elif kind == "abs":
            row.append(abs(float(current.get(base, math.nan))))
        elif kind == "lag":
            row.append(float(lagged.get(base, math.nan)))
        else:
            row.append(float(current.get(base, math.nan)))
    return row


def regressor_plan(names: Sequence[str]) -> tuple[tuple[str, str], ...]:
    """(kind, base) of each regressor name, as :func:`_column` reads it: "bias", "abs",
    "lag" or "" (the signal itself)."""
    plan = []
    for name in names:
        kind, _, base = name.rpartition(":")
        if name == "bias":
            plan.append(("bias", ""))
        elif kind in ("abs", "lag"):
            plan.append((kind, base))
        else:
            plan.append(("", name))
    return tuple(plan)


@dataclass(frozen=True)
class ChannelModel:
    """One servo output's identified command path and its tests."""

    name: str  # part: elevator, throttle, rudder, aileron, aileron_left, aileron_right
    theta: np.ndarray  # over the regressors
    sigma: float  # white output noise, us
    drift: float  # random-walk std of b per second, us/sqrt(s)
    direction: str = "both"  # "low": only an output below the prediction counts (throttle)
    threshold: float = math.inf  # residual test: windowed sum of nu^2/S
    frozen_threshold: float = math.inf  # frozen test: prediction range while frozen, in sigma
    floor: float = math.nan  # us: where the output saturates low (idle), NaN: none identified
    ceiling: float = math.nan  # us: a one-sided output's highest nominal value, NaN: not known
    held_samples: float = math.inf  # held test: identical fresh samples in a row (a surface)
    # frozen test: the squared gap (innovation sigmas) a sample must pass before it adds to
    # the run's sum (0: every gap adds, as a file written before the allowance has it)
    frozen_allowance: float = 0.0

    def at_floor(self, y: float) -> bool:
        """Whether ``y`` is at the output's floor, where it can go no lower (see _update)."""
        return y <= self.floor

    def at_ceiling(self, y: float) -> bool:
        """Whether ``y`` is at or over a one-sided output's ceiling, the top of the range it was
        identified over: standing under the loop's prediction there is no shortfall (_update)."""
        return y >= self.ceiling


@dataclass(frozen=True)
class PairModel:
    """Two outputs driven from one command: ``second = gain * first + offset`` within sigma."""

    first: str
    second: str
    gain: float
    offset: float
    sigma: float  # us, of the disagreement in nominal flight (PWM quantisation at least)
    threshold: float = math.inf  # disagreement^2 / sigma^2, in every sample of the window


@dataclass(frozen=True)
class CommandPathModel:
    dt: float
    regressors: tuple[str, ...]
    channels: tuple[ChannelModel, ...]
    modes: tuple[int, ...] = ()  # autopilot modes the model holds in (empty: any)
    window: int = 3  # fresh samples in the residual test's window
    frozen_samples: int = 4  # identical fresh samples before the frozen test applies
    startup_s: float = 5.0  # seconds of complete regressors before the tests are armed
    delay_s: float = 1.0  # the tests compare with b as it was this long ago (see module doc)
    envelope: tuple[tuple[float, float], ...] = ()  # per regressor: the range identified over
    pairs: tuple[PairModel, ...] = ()
    pair_samples: int = 2  # fresh samples in a row the pair must disagree in
    response: ResponseModel | None = None  # the aircraft's response to the outputs, if fitted
    # fresh servo samples a second in the flights identified from (NaN: not recorded): the
    # tests count samples, so they hold at this rate (servo_rate_problem)
    servo_rate_hz: float = math.nan

    def tests_in(self, mode: float) -> bool:
        """Whether the tests run in autopilot ``mode`` (:func:`tested_in` its modes)."""
        return tested_in(self.modes, mode)

    @cached_property
    def residual_thresholds(self) -> np.ndarray:
        return np.array([c.threshold for c in self.channels])

    @cached_property
    def frozen_thresholds(self) -> np.ndarray:
        return np.array([c.frozen_threshold for c in self.channels])

    @cached_property
    def held_thresholds(self) -> np.ndarray:
        return np.array([c.held_samples for c in self.channels])

    @cached_property
    def pair_thresholds(self) -> np.ndarray:
        return np.array([p.threshold for p in self.pairs])

    @cached_property
    def response_thresholds(self) -> np.ndarray:
        return np.zeros(0) if self.response is None else self.response.thresholds


SERVO_RATE_TOLERANCE = 1.5  # a servo stream this many times faster or slower does not fit
SERVO_RATE_MIN_S = 30.0  # the stream's rate is judged over at least this long


def tested_in(modes: Sequence[int], mode: float) -> bool:
    """Whether tests identified in autopilot ``modes`` run in ``mode`` (NaN: not known): one of
    them, or any where none are recorded. The one rule for the monitor's pause, its count of
    unmonitored flight and the steps identify fits and calibrates on."""
    return not modes or (mode == mode and int(mode) in modes)


def servo_rate_problem(identified_hz: float, samples: int, seconds: float) -> str | None:
    """Why a log's servo stream does not fit the airframe: its fresh samples a second are more
    than SERVO_RATE_TOLERANCE times off the rate identified. The held, frozen and residual
    tests count samples: streamed three times faster, a surface repeats one value for three
    times as many samples between changes, and the held test fires on nominal flight. None
    where it fits, where the airframe has no rate (a file from before it was recorded) or
    over less than SERVO_RATE_MIN_S of log."""
    if not identified_hz > 0 or seconds < SERVO_RATE_MIN_S:
        return None
    if samples == 0:  # a link that does not stream them (a ground station never asked for them)
        return f"no servo outputs (SERVO_OUTPUT_RAW) in {seconds:.0f} s: the tests cannot run"
    rate = samples / seconds
    if 1.0 / SERVO_RATE_TOLERANCE <= rate / identified_hz <= SERVO_RATE_TOLERANCE:
        return None
    return (
        f"servo outputs arrive at {rate:.2g} Hz, the airframe was identified at "
        f"{identified_hz:.2g} Hz: its tests count samples, so identify it again at this rate"
    )


@dataclass(frozen=True)
class Finding:
    channel: str
    test: str  # "residual", "frozen", "held", "pair" or "response"
    statistic: float
    threshold: float
    measurement: str = ""  # the response test: the measured state that departed (p, airspeed)
    fault_class: str = "actuator"  # the response test may name a sensor (its GLR, see there)
    confidence: float | None = None  # the response test: how clearly its GLR chose (0..1)
    partner: str = ""  # the pair test: the other output of the pair that disagreed

    @property
    def ratio(self) -> float:
        return self.statistic / self.threshold


@dataclass
class _ChannelState:
    bias: float = math.nan
    variance: float = 0.0
    window: deque[float] = field(default_factory=deque)  # the residual test's last terms
    past_bias: deque[tuple[float, float]] = field(default_factory=deque)  # (time, b) fresh steps
    last_output: float = math.nan
    run: int = 0
    run_bias: float = math.nan  # b as it was delay_s before the run of repeated outputs began
    run_start_s: float = 0.0  # when that run began
    run_sum: float = 0.0  # sum of squared gaps over the run's repeats, less the allowance
    learned_s: float = math.inf  # when b first followed the loop (a sample off the floor, moving)


#: One step's inputs built ahead by an offline run: phi(k), whether it is complete (finite),
#: and the response model's (z, u, (V / V_ref)^2) of the step (None without a response model).
PreparedStep = tuple[np.ndarray, bool, "tuple[np.ndarray, np.ndarray, float] | None"]


@dataclass(frozen=True)
class _ChannelConstants:
    """A channel's variances that stay the same over the flight, computed once: sigma^2, the
    random walk of b over one step and per second, and the delayed innovation's variance (b as
    it was ``delay_s`` ago: 2 sigma^2 + q^2 delay_s) and standard deviation."""

    noise: float
    walk_step: float
    walk_rate: float
    delayed: float
    delayed_std: float

    @classmethod
    def of(cls, channel: ChannelModel, model: CommandPathModel) -> _ChannelConstants:
        delayed = 2.0 * channel.sigma**2 + channel.drift**2 * model.delay_s
        return cls(
            channel.sigma**2,
            channel.drift**2 * model.dt,
            channel.drift**2,
            delayed,
            math.sqrt(delayed),
        )


def _ratio(statistic: float, threshold: float) -> float:
    """statistic / threshold as numpy divides (a zero threshold: +-inf, or NaN for 0 or NaN)."""
    if threshold:
        return statistic / threshold
    if statistic == 0 or statistic != statistic:
        return math.nan
    return math.copysign(math.inf, statistic)


def _peak_ratio(statistics: Sequence[float], thresholds: Sequence[float]) -> float:
    """The largest statistic / its threshold, NaN ones left out; NaN if none is finite."""
    peak, finite = -math.inf, False
    for statistic, threshold in zip(statistics, thresholds, strict=True):
        if statistic != statistic:  # untested (a NaN ratio)
            continue
        ratio = statistic / threshold if threshold else _ratio(statistic, threshold)
        if ratio == ratio:
            peak = ratio if ratio > peak else peak
            finite = finite or math.isfinite(ratio)
    return peak if finite else math.nan


@dataclass(frozen=True)
class CommandStep:
    """What the command path said at one step (statistics are NaN where not tested)."""

    observable: bool  # regressors complete, known mode, past start-up, inside the envelope
    predicted: np.ndarray  # theta' phi + b per channel (us)
    residual_stat: np.ndarray  # windowed sum of nu^2/S
    frozen_stat: np.ndarray  # gap of a frozen output from the prediction, innovation sigmas
    findings: tuple[Finding, ...]
    thresholds: np.ndarray = field(default_factory=lambda: np.zeros(0))  # residual, per channel
    peak_ratio: float = math.nan  # largest statistic / its threshold over all tests
    pair_stat: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per pair, see PairModel
    response_stat: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per response state
    alarm: Finding | None = None  # the response test's departure, detected but not yet named
    adaptive: PairStep | None = None  # the RKF and AKF on the response model, while they run
    nominal: tuple[np.ndarray, np.ndarray] | None = None  # the response OKF's x(k/k), its std
    started: bool = False  # past start-up in a known mode: the pair test judges (see step)
    held_stat: np.ndarray = field(default_factory=lambda: np.zeros(0))  # a surface's run length


@dataclass
class _ChannelTests:
    """One step's per-channel statistics (NaN where not tested) and findings."""

    predicted: list[float]
    residual: list[float]
    frozen: list[float]
    held: list[float]
    departure: list[float]  # fresh samples: (y - prediction) in innovation sigmas
    findings: list[Finding]
    sampled: list[bool]  # a fresh, finite sample this step

    @classmethod
    def untested(cls, n: int) -> _ChannelTests:
        def nan() -> list[float]:
            return [math.nan] * n

        return cls(nan(), nan(), nan(), nan(), nan(), [], [False] * n)


class CommandPathDetector:
    """Feed one grid step at a time: signals by name, servo outputs by channel, fresh flags."""

    def __init__(
        self,
        model: CommandPathModel,
        adaptation_window: int = SupervisorConfig.adaptation_window,
    ) -> None:
        """``adaptation_window``: M of the response model's RKF and AKF ([supervisor])."""
        self.model = model
        self._adaptation_window = adaptation_window
        self.names = tuple(c.name for c in model.channels)
        self._threshold_list = [  # of every test, in the order of the statistics
            *model.residual_thresholds.tolist(),
            *model.frozen_thresholds.tolist(),
            *model.held_thresholds.tolist(),
            *model.pair_thresholds.tolist(),
            *model.response_thresholds.tolist(),
        ]
        self._response_thresholds = model.response_thresholds.tolist()
        self._plan = regressor_plan(model.regressors)
        self._lagged_names = tuple(dict.fromkeys(b for k, b in self._plan if k == "lag"))
        self._history: deque[dict[str, float]] = deque(maxlen=LAG_STEPS + 1)  # lagged signals
        self._envelope = [(float(low), float(high)) for low, high in model.envelope]
        self._lows = [low for low, _ in self._envelope]
        self._highs = [high for _, high in self._envelope]
        self._constants = [_ChannelConstants.of(c, model) for c in model.channels]
        self._states = [_ChannelState(window=deque(maxlen=model.window)) for _ in model.channels]
        self._pair_windows: list[list[float]] = [[] for _ in model.pairs]
        self._index = {name: i for i, name in enumerate(self.names)}
        self._ready_s = 0.0
        self._time_s = 0.0
        self._mode = math.nan
        self._mode_changed = False  # a change from one known mode to another since the start
        self._response = (
            None if model.response is None else ResponseDetector(model.response, adaptation_window)
        )
        self._adaptive: PairStep | None = None
        self._nominal: tuple[np.ndarray, np.ndarray] | None = None
        self._alarm: tuple[int, Finding] | None = None  # (step raised, departure) not yet named
        self._armed = False  # the last step with the loop's prediction was armed
        self._steps = 0

    def reset(self) -> None:
        self.__init__(self.model, self._adaptation_window)

    @property
    def prepared_reads(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The signals and the fresh flags :meth:`step` reads when it is given ``prepared``
        rows: the mode and the lost-sample flag; the outputs' flags and the response states'
        (an offline run hands it only these)."""
        states = () if self.model.response is None else self.model.response.states
        return ("mode", LOST_SERVO_SAMPLE), (*self.names, *states)

    def start_adaptive(self) -> PairStep | None:
        """A fault detected at this step: the response model's RKF and AKF start (None on an
        airframe without a response model, or before its filter has run)."""
        return None if self._response is None else self._response.start_adaptive()

    def still_explains(self, sensor: str, probability: float) -> bool:
        """Whether the response model's GLR still finds a bias on ``sensor`` (see there)."""
        return self._response is None or self._response.still_explains(sensor, probability)

    def stop_adaptive(self) -> None:
        if self._response is not None:
            self._response.stop_adaptive()

    def step(
        self,
        signals: Mapping[str, float],
        outputs: Mapping[str, float],
        fresh: Mapping[str, bool],
        prepared: PreparedStep | None = None,
        *,
        substitutes: Mapping[str, float] | None = None,
    ) -> CommandStep:
        """One grid step. ``prepared``: what this step's phi(k) and response inputs are, built
        for a whole flight at once by an offline run (given for every step since the detector
        started or was reset, or for none: the lagged regressors come from one or the other).
        ``substitutes``: the signals read from a named unit's healthy partner, each with the
        variance it adds to the response filter's R (ResponseDetector.step)."""
        model = self.model
        self._steps += 1
        if prepared is None:
            self._history.append({name: signals.get(name, math.nan) for name in self._lagged_names})
            lagged = self._history[0] if len(self._history) > LAG_STEPS else {}
            row = step_regressors(self._plan, signals, lagged)
            complete = all(map(math.isfinite, row))
            phi = np.array(row)
            prepared_response = None
        else:
            phi, complete, prepared_response = prepared
            row = None
        response = self._response_step(signals, outputs, fresh, prepared_response, substitutes)
        known_mode = self._follow_mode(signals.get("mode", math.nan))
        self._time_s += model.dt
        if not known_mode:
            return self._paused(len(response))
        after_lost = signals.get(LOST_SERVO_SAMPLE, 0.0) == 1.0  # see _update
        if not complete:
            # A gap in the regressors (lost frames, the demands' message stopped) pauses the
            # tests of the loop's prediction; a run of repeated outputs goes on across it, so a
            # throttle at idle is not forgotten for a lost message.
            started = self._ready_s >= model.startup_s and self._armed
            tests = self._held_tests(outputs, fresh, started, after_lost)
            return self._judged(False, started, tests, outputs, response)
        self._ready_s += model.dt
        started = self._ready_s >= model.startup_s
        armed = started and self._inside(phi.tolist() if row is None else row)
        self._armed = armed
        tests = self._channel_tests(phi, outputs, fresh, armed, after_lost, started)
        return self._judged(armed, started, tests, outputs, response)

    def _judged(
        self, armed: bool, started: bool, tests: _ChannelTests, outputs: Mapping[str, float],
        response: np.ndarray,
    ) -> CommandStep:  # fmt: skip
        """The step's result: the channel tests', and the pair and response tests' once
        started. The pair's relation is the mixer's, valid outside the fitted envelope too; the
        response test holds wherever the aircraft flies: a failure takes the loop's demands out
        of the command path's envelope, not the aircraft out of its physics."""
        if not started:
            response = np.full(len(response), math.nan)
        findings = tests.findings
        pair_stat = self._pair_tests(outputs, tests.sampled)
        if started:
            findings.extend(self._pair_findings(pair_stat, tests.departure))
        response_list = response.tolist()
        alarm, named = self._response_findings(response_list)
        findings.extend(named)
        statistics = [*tests.residual, *tests.frozen, *tests.held, *pair_stat, *response_list]
        return CommandStep(
            armed,
            np.array(tests.predicted),
            np.array(tests.residual),
            np.array(tests.frozen),
            tuple(findings),
            self.model.residual_thresholds,
            _peak_ratio(statistics, self._threshold_list),
            np.array(pair_stat, dtype=float),
            response,
            alarm,
            self._adaptive,
            self._nominal,
            started,
            np.array(tests.held),
        )

    def _follow_mode(self, mode: float) -> bool:
        """Whether ``mode`` is one the model was identified in (any, without modes). A mode
        change starts the tests' windows again: the loop settles anew."""
        if mode == mode and mode != self._mode:
            self._mode_changed = self._mode_changed or self._mode == self._mode
            self._mode, self._ready_s = mode, 0.0
            for state in self._states:
                state.run = 0
                state.window.clear()
            self._pair_windows = [[] for _ in self.model.pairs]
        return self.model.tests_in(mode)

    def _held_tests(
        self, outputs: Mapping[str, float], fresh: Mapping[str, bool], started: bool,
        after_lost: bool,
    ) -> _ChannelTests:  # fmt: skip
        """A step without the loop's prediction (its regressors incomplete): of the channel
        tests only the held test judges (a surface at one value), beside the pair and response
        tests, which read the outputs and the aircraft, not the loop. The start-up counts only
        steps with the prediction (the loop settling), and the envelope cannot be checked
        without it: ``started`` where the last step with it was armed (in flight within the
        envelope, not on the ground before the demands first came)."""
        tests = _ChannelTests.untested(len(self.model.channels))
        for i, (channel, state) in enumerate(zip(self.model.channels, self._states, strict=True)):
            y = outputs.get(channel.name, math.nan)
            if not (fresh.get(channel.name, False) and math.isfinite(y)):
                continue
            tests.sampled[i] = True
            self._count_run(state, y, after_lost, channel.direction == "low")
            if channel.direction != "both":
                continue
            tests.held[i] = held = float(state.run)
            if started and held >= channel.held_samples:
                tests.findings.append(Finding(channel.name, "held", held, channel.held_samples))
        return tests

    def _paused(self, states: int) -> CommandStep:
        """A step the tests do not judge (a mode the model was not identified in)."""
        untested = np.full(len(self.model.channels), math.nan)
        return CommandStep(
            False,
            untested,
            untested.copy(),
            untested.copy(),
            (),
            response_stat=np.full(states, math.nan),
            adaptive=self._adaptive,
            nominal=self._nominal,
            held_stat=untested.copy(),
        )

    def _channel_tests(
        self,
        phi: np.ndarray,
        outputs: Mapping[str, float],
        fresh: Mapping[str, bool],
        armed: bool,
        after_lost: bool,
        started: bool,
    ) -> _ChannelTests:
        """Each channel's prediction theta' phi + b, and on a fresh sample its residual, frozen
        and held statistics and its departure (in innovation sigmas); the findings where armed.
        Before ``started`` (the start-up, after the log's start or a mode change) the frozen sums
        gather nothing (_update)."""
        tests = _ChannelTests.untested(len(self.model.channels))
        channels = zip(self.model.channels, self._states, self._constants, strict=True)
        for i, (channel, state, constants) in enumerate(channels):
            y = outputs.get(channel.name, math.nan)
            base = float(channel.theta.dot(phi))  # BLAS's dot, as ``@`` (less dispatch)
            if math.isnan(state.bias):  # start b where the output is
                if math.isnan(y):
                    continue
                state.bias, state.variance = y - base, constants.noise
            state.variance += constants.walk_step
            tests.predicted[i] = predicted = base + state.bias
            if not (fresh.get(channel.name, False) and math.isfinite(y)):
                continue
            tests.sampled[i] = True
            residual, frozen, tests.departure[i] = self._update(
                channel, state, constants, y, predicted, base, after_lost, started
            )
            tests.residual[i], tests.frozen[i] = residual, frozen
            held = math.nan
            if channel.direction == "both":  # a surface; the throttle rests at idle or full
                tests.held[i] = held = float(state.run)
            if not armed:
                continue
            if residual > channel.threshold:
                tests.findings.append(
                    Finding(channel.name, "residual", residual, channel.threshold)
                )
            if frozen > channel.frozen_threshold:
                tests.findings.append(
                    Finding(channel.name, "frozen", frozen, channel.frozen_threshold)
                )
            if held >= channel.held_samples:
                tests.findings.append(Finding(channel.name, "held", held, channel.held_samples))
        return tests

    def _response_step(
        self,
        signals: Mapping[str, float],
        outputs: Mapping[str, float],
        fresh: Mapping[str, bool],
        prepared: tuple[np.ndarray, np.ndarray, float] | None = None,
        substitutes: Mapping[str, float] | None = None,
    ) -> np.ndarray:
        """The response filter runs every step (its state must not go stale in a pause)."""
        if self._response is None:
            return np.zeros(0)
        step = self._response.step(signals, outputs, fresh, prepared, substitutes)
        self._adaptive = step.adaptive
        ok = step.estimate is not None and step.estimate_std is not None
        self._nominal = (step.estimate, step.estimate_std) if ok else None
        return step.statistic

    def _response_findings(self, statistic: list[float]) -> tuple[Finding | None, list[Finding]]:
        """(alarm, findings) of the response test. A state over its threshold raises the alarm
        (a departure, not yet named); ``window`` steps later the GLR over the isolation window,
        which holds the onset by then, names the fault: the paper's isolating interval (Fig.
        B-1), detect, then decide. The alarm ends when no state is over its threshold."""
        response = self.model.response
        if response is None:
            return None, []
        thresholds = self._response_thresholds
        over = [i for i, (s, t) in enumerate(zip(statistic, thresholds, strict=True)) if s > t]
        if over:  # the first of the largest ratios, as numpy's argmax
            i = max(over, key=lambda j: _ratio(statistic[j], thresholds[j]))
            departure = Finding("", "response", statistic[i], thresholds[i], response.states[i])
            if self._alarm is None:
                self._alarm = (self._steps, departure)
        if self._alarm is None:
            return None, []
        raised, departure = self._alarm
        if self._steps - raised < response.window:
            return departure, []
        if not over:
            self._alarm = None
        named = self._response.isolate()
        if named is None:
            return None, []
        # the next hypothesis is exp(tail gap) times as likely as the one named
        clarity = 1.0 - math.exp(min(0.0, named.log_tail - named.runner_up_log_tail))
        finding = replace(
            departure, channel=named.name, fault_class=named.fault_class, confidence=clarity
        )
        return None, [finding]

    def _pair_tests(self, outputs: Mapping[str, float], sampled: list[bool]) -> list[float]:
        """Per pair with both samples fresh: the smallest disagreement^2/sigma^2 of the window."""
        stats = [math.nan] * len(self.model.pairs)
        for j, pair in enumerate(self.model.pairs):
            first, second = self._index[pair.first], self._index[pair.second]
            if not (sampled[first] and sampled[second]):
                continue
            gap = outputs[pair.second] - (pair.gain * outputs[pair.first] + pair.offset)
            window = self._pair_windows[j]
            window.append((gap / pair.sigma) ** 2)
            if len(window) > self.model.pair_samples:
                window.pop(0)
            if len(window) == self.model.pair_samples:
                stats[j] = min(window)
        return stats

    def _pair_findings(self, pair_stat: list[float], departure: list[float]) -> list[Finding]:
        findings = []
        for pair, stat in zip(self.model.pairs, pair_stat, strict=True):
            if not stat > pair.threshold:
                continue
            first, second = self._index[pair.first], self._index[pair.second]
            frozen = [self._states[i].run >= 2 for i in (first, second)]
            if frozen[0] != frozen[1]:  # one output froze while the other still moves
                failed = pair.first if frozen[0] else pair.second
            elif departure[first] == departure[first] and departure[second] == departure[second]:
                further = abs(departure[first]) > abs(departure[second])  # from its prediction
                failed = pair.first if further else pair.second
            else:  # without the loop's prediction nothing tells which of the two failed
                continue
            partner = pair.second if failed == pair.first else pair.first
            findings.append(Finding(failed, "pair", float(stat), pair.threshold, partner=partner))
        return findings

    def _inside(self, phi: Sequence[float]) -> bool:
        """Within the envelope the model was identified over (outside it, no test judges)."""
        if not self._envelope:
            return True
        if len(phi) != len(self._envelope):
            raise ValueError(f"{len(phi)} regressors for an envelope of {len(self._envelope)}")
        return all(map(le, self._lows, phi)) and all(map(le, phi, self._highs))

    def _delayed_bias(self, state: _ChannelState) -> float:
        """b as it was ``delay_s`` ago (the oldest kept value until there is one that old)."""
        horizon = self._time_s - self.model.delay_s
        while len(state.past_bias) > 1 and state.past_bias[1][0] <= horizon:
            state.past_bias.popleft()
        return state.past_bias[0][1] if state.past_bias else state.bias

    def _count_run(
        self, state: _ChannelState, y: float, after_lost: bool, low: bool
    ) -> tuple[bool, bool, float]:
        """A fresh sample's place in its run of one value: (repeated, counted in the run, b as
        it was ``delay_s`` ago). A run starts from that b and this time (see _update); a
        one-sided (``low``) output's from b now where b is the higher."""
        repeated = y == state.last_output
        counted = repeated and not after_lost
        state.last_output = y
        state.run = state.run + 1 if counted else (state.run if repeated else 1)
        past = self._delayed_bias(state)
        if state.run == 1:
            # a slew down to a low output's run takes b down, never up: b risen since is the
            # loop's (asking for more just before the cut), and stays in the reference
            reference = max(past, state.bias) if low else past
            state.run_bias, state.run_start_s = reference, self._time_s
        return repeated, counted, past

    def _update(
        self,
        channel: ChannelModel,
        state: _ChannelState,
        constants: _ChannelConstants,
        y: float,
        predicted: float,
        base: float,
        after_lost: bool,
        gathering: bool,
    ) -> tuple[float, float, float]:
        """One fresh sample: the scalar Kalman update of b, both test statistics and how far the
        output stands from the loop's prediction (in innovation sigmas, for naming a pair's part).

        While the output repeats itself, b is held: a frozen output says nothing new about the
        loop's integrators, and letting b follow it would explain a stuck actuator away. The
        frozen statistic sums the squared gap between the repeated output and the loop's
        prediction (a surface stuck while the demand moves, a throttle at idle while the loop
        wants power), each in the standard deviation the prediction has by then: the delayed
        innovation's, widened by the random walk of b over the time since the run began (the
        integrators the held b no longer follows), so a long nominal run near the prediction
        does not add up as if b were known. Each sample adds only what its squared gap has
        over the channel's ``frozen_allowance`` (the sum kept at 0 or more, as a CUSUM's): a
        loop the linear model follows only within a few sigmas (the TECS throttle idling
        through a descent) then adds nothing, where an engine cut's gap of 8-13 sigmas adds
        nearly all of itself.

        An output at its floor (the throttle at idle) is held from its first sample there: it
        can go no lower, so its value says nothing of the loop, and the run need not repeat
        ``frozen_samples`` times before it counts (an engine failure slews the throttle to idle
        in one or two samples; the loop's prediction standing above idle is the evidence).
        The run is compared with b as it was ``delay_s`` before it began, so that the sample on
        the way down does not take the reference down with it; for a one-sided output, with b
        at the run's start where that is the higher: a slew takes b down, never up, so b risen
        since is the loop's own (on ALFA 07-18-16-37 the throttle rose 100 us in the second
        before a cut written in at 15.2 s, and b 176 us: judged from b a second before, idle
        stood 3.5 spreads under the loop's wish and was never named; from b at the cut, 56.6
        over a threshold of 27.6 at once, with the bundled airframe).

        The frozen sum gathers only once the start-up is over (``gathering``): before, b has
        just been started where the output was, and the loop is settling, so a run already
        under way when the tests arm (a log that begins in an idle descent) brings none of what
        it summed meanwhile, and must show its gap again over the threshold. The exception is
        a run whose reference b had already followed the loop (b as it was ``delay_s`` before
        the run, after a sample off the floor that moved it) in the stream's first start-up: an
        engine cut 8 s into a log was otherwise judged only from the arming, 2.5 s into its run
        at idle, when b's random walk had widened the reference's spread so far that its gap
        stood 4 spreads out, not 7, and was never found. After a mode change the loop settles
        anew, and no run gathers before the start-up's end.

        A one-sided output at its ceiling (the highest value the nominal data reached: full
        throttle on ALFA) is no evidence of a shortfall: the loop asking for more than that is
        a prediction beyond the range the model was fitted on, and neither test counts it (on
        ALFA the throttle sat at 1700 us through the climb after an elevator failure while the
        linear prediction asked for 1720-1740).

        A sample that repeats the last one across a lost sample (``after_lost``, from the
        autopilot's time stamps) neither counts in the run nor ends it: the lost one may have
        moved (a lost 1428 us between two 1412 us throttle samples made a false frozen alarm).
        """
        at_floor = channel.at_floor(y)  # saturated: held as a repeat from its first sample
        at_ceiling = channel.at_ceiling(y)  # the top of the range identified: no evidence
        repeated, counted, past = self._count_run(state, y, after_lost, channel.direction == "low")
        # b as it was delay_s before the run began had already followed the loop
        learned = state.learned_s <= state.run_start_s - self.model.delay_s
        gathering = gathering or (learned and not self._mode_changed)
        delayed = y - (base + past)
        delayed_variance = constants.delayed
        counts = channel.direction == "both" or (delayed < 0.0 and not at_ceiling)
        state.window.append(delayed * delayed / delayed_variance if counts else 0.0)  # the last
        if not (repeated or at_floor):
            innovation = y - predicted
            variance = state.variance + constants.noise
            gain = state.variance / variance
            state.bias += gain * innovation
            state.variance *= 1.0 - gain
            state.learned_s = min(state.learned_s, self._time_s)
        state.past_bias.append((self._time_s, state.bias))
        # b is held at its value from before the run while the loop's integrators go on: the
        # gap's variance grows by the random walk's q_c^2 per second of the run
        run_variance = delayed_variance + constants.walk_rate * (self._time_s - state.run_start_s)
        gap = (y - base - state.run_bias) / math.sqrt(run_variance)
        if channel.direction == "low":
            gap = 0.0 if at_ceiling else min(gap, 0.0)
        if not (repeated and gathering):
            state.run_sum = 0.0
        if gathering and (counted or (at_floor and not repeated)):
            state.run_sum = max(0.0, state.run_sum + gap * gap - channel.frozen_allowance)
        held = at_floor or state.run >= self.model.frozen_samples
        frozen = state.run_sum if held else 0.0
        return float(sum(state.window)), frozen, delayed / constants.delayed_std
