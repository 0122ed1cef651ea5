"""The aircraft's response to its servo outputs: does the aircraft do what the outputs ask?
(Pure numpy, no I/O.)

The command path (fdi_service.estimation.command_path) sees a failure that shows in the servo
outputs. A failure after the servo output (a broken linkage, a propeller lost while the ESC
follows the throttle, a surface that lost effect) leaves the outputs following the loop; what
gives it away is the aircraft's response, the state of a discrete linear model identified
from nominal flight (paper eq. A-3):

    x(k+1) = A(k) x(k) + B u(k) + w(k),   z(k) = H(k) x(k) + v(k),   w ~ N(0, Q), v ~ N(0, R)

- x = (p, q, r, airspeed, roll, pitch). The rows of the rates and the airspeed are identified;
  the attitude's are the Euler kinematics (phi' = p + tan theta (q sin phi + r cos phi),
  theta' = q cos phi - r sin phi) at the filter's own attitude each step, exact, so a gyro
  that drifts from the attitude it should integrate to is seen.
- u = the servo outputs ((PWM - 1500) / 100), the same times (V / V_ref)^2 (control power
  scales with dynamic pressure: one model from 13 to 22 m/s), the gravity terms of the
  measured attitude (so one model holds over the banks and climbs flown) and a bias.
- H(k) picks the measurements that arrived in step k (on ALFA the gyros at 8 Hz, attitude
  and airspeed at 2.5 Hz).

A Kalman filter (eqs. 1-5, one measurement at a time: R is diagonal) gives the normalised
innovation z_i = nu_i / sqrt(S_i) of each measurement (eq. 18 per channel). A failure after a
servo is a persistent departure, so the test is on the innovation's mean over the samples of
the last ``window`` steps (chi-square with one degree of freedom for a white innovation):

    beta_i = (sum of z_i over the window)^2 / n_i   >  threshold_i

The window is in steps, not samples, so a 2.5 Hz airspeed and 8 Hz gyros look back as far.

Thresholds are set by the identification from nominal flight, for a stated false-alarm rate
per flight hour (fdi_service.identification.thresholds).

From a detection on, the paper's adaptive pair runs beside this filter on the same model
(fdi_service.estimation.adaptive_pair): the RKF (eqs. 6-11) and the AKF (eqs. 12-17), started
from this filter's posterior before the detection, compared by eq. 22, and kept running after a
fault is named: the RKF's estimate, with the faulty measurement's R inflated by its scale
factor, is the monitor's estimate after a sensor fault; the AKF's after an actuator fault.

Isolation is a generalised likelihood ratio over the window that raised the alarm (the GLR of
Willsky and Jones for a fault of known signature and unknown size in a Kalman filter; the
paper's eq. 19 detects, this names). Each hypothesis h has a signature of unknown size f:

- actuator j (one per servo part): x(k+1) = A x + B u + F_j(k) f with F_j(k) = [b_j(k),
  b_j(k) u_j(k)], b_j(k) the columns of B that carry u_j at this speed: a surface stuck at any
  position (f = (c, -1)), lost effect (f = (0, -k)), a thrust loss (f = (-c, 0));
- sensor i (one per measured state): z_i(k) = x_i(k) + f, a bias.

The filter's own gains carry each signature into the innovations it would cause, g_h(k)
(eqs. 1-5 applied to the fault alone); GLR_h = rho' J^-1 rho with rho = sum g' S^-1 nu and J =
sum g' S^-1 g, chi-square with 2 (actuator) or 1 (sensor) degrees of freedom; the hypothesis
least likely under no fault (the smallest tail probability) is the fault named, its class
actuator or sensor. The window is the last ``isolation_steps`` steps, longer than the test's,
so that it holds the fault's onset. Two signatures the data cannot tell apart (two aileron
servos always driven alike) give the same GLR, and the first in the model's order is named.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from scipy.special import log_ndtr

from fdi_service.estimation.adaptive_pair import AdaptivePair, PairStep
from fdi_service.estimation.config import SupervisorConfig
from fdi_service.estimation.kalman import forget_states

#: The measured response modelled: body rates (rad/s), airspeed (m/s), attitude (rad).
STATES: tuple[str, ...] = ("p", "q", "r", "airspeed", "roll", "pitch")
#: States whose rows are the attitude kinematics, not identified (see :func:`transition`).
KINEMATIC: tuple[str, ...] = ("roll", "pitch")
#: Attitude terms of the inputs (gravity in the body axes, and the bank's magnitude).
ATTITUDE_INPUTS: tuple[str, ...] = (
    "sin_roll_cos_pitch",
    "sin_pitch",
    "cos_roll_cos_pitch",
    "abs:roll",
)
MIN_AIRSPEED = 5.0  # m/s: below this in flight an airspeed reading is absent (no pitot: 0)
PWM_CENTRE, PWM_SCALE = 1500.0, 100.0
MIN_WINDOW_SAMPLES = 3
FORGOTTEN_VARIANCE = 1e6  # of a state the filter knows nothing of (no prior: absent, forgotten)
ONSET_STRIDE = 5  # steps between the onsets the GLR tries
MIN_ONSET_TAIL = 10  # steps after the latest onset tried


def input_names(channels: Sequence[str]) -> tuple[str, ...]:
    """u for these servo channels: each output, each output x (V / V_ref)^2, attitude, bias."""
    servo = tuple(f"servo:{c}" for c in channels)
    scheduled = tuple(f"servo_q:{c}" for c in channels)
    return (*servo, *scheduled, *ATTITUDE_INPUTS, "bias")


def measured(signals: Mapping[str, Any], name: str) -> Any:
    """A state's measurement from the grid's signals (an airspeed under MIN_AIRSPEED: NaN)."""
    value = signals.get(name, math.nan)
    if np.ndim(value) == 0:  # one step (the online detector): no arrays for a float
        value = float(value)
        return math.nan if name == "airspeed" and not value >= MIN_AIRSPEED else value
    if name == "airspeed":
        return np.where(np.asarray(value) >= MIN_AIRSPEED, value, math.nan)
    return np.asarray(value, dtype=float)


def speed(signals: Mapping[str, Any]) -> Any:
    """The speed the control power is scheduled on: airspeed, else groundspeed (no pitot)."""
    air = measured(signals, "airspeed")
    ground = signals.get("groundspeed", math.nan)
    if np.ndim(air) == 0:
        return air if math.isfinite(air) else float(ground)
    return np.where(np.isfinite(air), air, ground)


def _column(
    name: str,
    signals: Mapping[str, Any],
    outputs: Mapping[str, Any],
    dynamic: Any,
) -> Any:
    kind, _, base = name.partition(":")
    if kind == "servo":
        return (np.asarray(outputs.get(base, math.nan)) - PWM_CENTRE) / PWM_SCALE
    if kind == "servo_q":
        return (np.asarray(outputs.get(base, math.nan)) - PWM_CENTRE) / PWM_SCALE * dynamic
    roll, pitch = signals.get("roll", math.nan), signals.get("pitch", math.nan)
    if kind == "sin_roll_cos_pitch":
        return np.sin(roll) * np.cos(pitch)
    if kind == "sin_pitch":
        return np.sin(pitch)
    if kind == "cos_roll_cos_pitch":
        return np.cos(roll) * np.cos(pitch)
    if kind == "abs":
        return np.abs(signals.get(base, math.nan))
    if kind == "bias":
        return 1.0
    raise ValueError(f"response input {name!r}: not one of {ATTITUDE_INPUTS}, servo:, bias")


def inputs(
    names: Sequence[str],
    signals: Mapping[str, Any],
    outputs: Mapping[str, Any],
    speed_ref: float,
) -> np.ndarray:
    """u(k) for the input ``names``: floats give one step (the online detector), arrays one row
    per step (the identification), so both build exactly the same columns."""
    dynamic = (speed(signals) / speed_ref) ** 2
    columns = [_column(name, signals, outputs, dynamic) for name in names]
    if all(np.ndim(column) == 0 for column in columns):
        return np.array([float(c) for c in columns])
    return np.stack(np.broadcast_arrays(*columns), axis=-1).astype(float)


def step_measurements(states: Sequence[str], signals: Mapping[str, float]) -> np.ndarray:
    """z(k) of one step: :func:`measured` of each state from floats (the online detector)."""
    z = []
    for name in states:
        value = float(signals.get(name, math.nan))
        z.append(math.nan if name == "airspeed" and not value >= MIN_AIRSPEED else value)
    return np.array(z)


def step_speed(signals: Mapping[str, float]) -> float:
    """:func:`speed` of one step's floats."""
    air = float(signals.get("airspeed", math.nan))
    if not air >= MIN_AIRSPEED:
        air = math.nan
    return air if math.isfinite(air) else float(signals.get("groundspeed", math.nan))


#: The kinds of input :func:`step_inputs` builds from the attitude's sine and cosine.
_GRAVITY_KINDS = ("sin_roll_cos_pitch", "sin_pitch", "cos_roll_cos_pitch")


@lru_cache(maxsize=64)
def _input_plan(names: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    """(kind, base) of each input name (``servo:elevator`` is ("servo", "elevator")), split
    once for a model's inputs rather than every step; a name that is no input is refused
    here, by :func:`_column`'s error."""
    plan = []
    for name in names:
        kind, _, base = name.partition(":")
        if kind not in ("servo", "servo_q", "bias", "abs", *_GRAVITY_KINDS):
            _column(name, {}, {}, math.nan)  # raises: not an input name
        plan.append((kind, base))
    return tuple(plan)


def step_inputs(
    names: Sequence[str],
    signals: Mapping[str, float],
    outputs: Mapping[str, float],
    speed_ref: float,
) -> tuple[np.ndarray, float]:
    """(u(k), (V / V_ref)^2) of one step from floats: the columns of :func:`inputs`, the same
    sums, without an array per column (the online detector runs this every step)."""
    dynamic = (step_speed(signals) / speed_ref) ** 2
    roll, pitch = signals.get("roll", math.nan), signals.get("pitch", math.nan)
    trig: tuple[float, ...] = ()
    row = []
    for kind, base in _input_plan(tuple(names)):
        if kind == "servo":
            row.append((float(outputs.get(base, math.nan)) - PWM_CENTRE) / PWM_SCALE)
        elif kind == "servo_q":
            row.append((float(outputs.get(base, math.nan)) - PWM_CENTRE) / PWM_SCALE * dynamic)
        elif kind == "bias":
            row.append(1.0)
        elif kind == "abs":
            row.append(abs(float(signals.get(base, math.nan))))
        else:  # one of _GRAVITY_KINDS
            if not trig:  # numpy's sin and cos, as the columns of the arrays use
                trig = (
                    float(np.sin(roll)),
                    float(np.cos(roll)),
                    float(np.sin(pitch)),
                    float(np.cos(pitch)),
                )
            sin_roll, cos_roll, sin_pitch, cos_pitch = trig
            if kind == "sin_pitch":
                row.append(sin_pitch)
            else:
                row.append((sin_roll if kind == "sin_roll_cos_pitch" else cos_roll) * cos_pitch)
    return np.array(row), dynamic


def prepared_steps(
    model: ResponseModel,
    signals: Mapping[str, np.ndarray],
    outputs: Mapping[str, np.ndarray],
    steps: int,
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """(z, u, (V / V_ref)^2) of every step of a flight's arrays at once: row k is what
    :func:`step_measurements` and :func:`step_inputs` give from step k's floats, the same sums
    in the same order (the square by the C library's pow, as Python's ``**`` on a float), so
    an offline run fed these rows steps exactly as the online detector does. A signal or an
    output the flight lacks reads NaN, as in one step's dicts."""
    column = lambda values: np.broadcast_to(np.asarray(values, dtype=float), (steps,))  # noqa: E731
    get = lambda name: column(signals.get(name, math.nan))  # noqa: E731
    z = np.stack([get(name) for name in model.states], axis=-1)
    if "airspeed" in model.states:
        i = model.states.index("airspeed")
        z[:, i] = np.where(z[:, i] >= MIN_AIRSPEED, z[:, i], math.nan)
    with np.errstate(invalid="ignore"):
        air = get("airspeed")
        air = np.where(air >= MIN_AIRSPEED, air, math.nan)
        ground = get("groundspeed")
        dynamic = np.float_power(np.where(np.isfinite(air), air, ground) / model.speed_ref, 2.0)
    roll, pitch = get("roll"), get("pitch")
    columns = []
    for name in model.inputs:
        kind, _, base = name.partition(":")
        if kind in ("servo", "servo_q"):
            servo = (column(outputs.get(base, math.nan)) - PWM_CENTRE) / PWM_SCALE
            columns.append(servo if kind == "servo" else servo * dynamic)
        elif kind == "bias":
            columns.append(np.ones(steps))
        elif kind == "abs":
            columns.append(np.abs(get(base)))
        elif kind == "sin_roll_cos_pitch":
            columns.append(np.sin(roll) * np.cos(pitch))
        elif kind == "sin_pitch":
            columns.append(np.sin(pitch))
        elif kind == "cos_roll_cos_pitch":
            columns.append(np.cos(roll) * np.cos(pitch))
        else:
            _column(name, signals, outputs, dynamic)  # raises: not an input name
    u = np.stack(columns, axis=-1) if columns else np.zeros((steps, 0))
    return z, u, dynamic.tolist()


@dataclass(frozen=True)
class ResponseModel:
    """The identified response x(k+1) = A x(k) + B u(k) and its tests (one per state)."""

    dt: float
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    a: np.ndarray  # states x states (the kinematic rows: identity; see transition)
    b: np.ndarray  # states x inputs
    process_std: np.ndarray  # sqrt of diag Q, per state
    noise_std: np.ndarray  # sqrt of diag R, per state
    speed_ref: float  # m/s, the speed the scheduled inputs are scaled to
    window: int = 20  # steps the innovation-mean test looks back over
    isolation_steps: int = 50  # steps the GLR looks back over
    thresholds: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per state; inf: off

    @cached_property
    def q(self) -> np.ndarray:
        return np.diag(self.process_std**2)

    @cached_property
    def noise_variance(self) -> np.ndarray:
        return self.noise_std**2

    def with_thresholds(self, thresholds: Sequence[float]) -> ResponseModel:
        return replace(self, thresholds=np.asarray(thresholds, dtype=float))

    @cached_property
    def parts(self) -> tuple[str, ...]:
        """The servo parts of the inputs, in order: the actuator hypotheses."""
        return tuple(name.split(":", 1)[1] for name in self.inputs if name.startswith("servo:"))

    def part_columns(self, part: str) -> tuple[int, int]:
        """Columns of u (and B) of a part: its output and its output x (V / V_ref)^2."""
        return self.inputs.index(f"servo:{part}"), self.inputs.index(f"servo_q:{part}")

    @cached_property
    def angles(self) -> np.ndarray:
        """Which states are angles (their innovation is wrapped to +-pi)."""
        return np.array([name in KINEMATIC for name in self.states])

    @cached_property
    def kinematic_index(self) -> tuple[list[int], int, int] | None:
        """(p, q, r), roll and pitch rows, if the model has the attitude kinematics."""
        names = self.states
        if not all(name in names for name in (*KINEMATIC, "p", "q", "r")):
            return None
        return [names.index(n) for n in ("p", "q", "r")], names.index("roll"), names.index("pitch")


def kinematic_rows(dt: float, roll: Any, pitch: Any) -> tuple[np.ndarray, np.ndarray]:
    """The Euler kinematics over one step: the coefficients of (p, q, r) in the roll and the
    pitch increments, at this attitude (floats for one step, arrays for one row per step)."""
    if np.ndim(roll) == 0:  # one step: floats, no broadcasting
        tan_pitch, sin_roll, cos_roll = math.tan(pitch), math.sin(roll), math.cos(roll)
        return (
            np.array([dt, dt * tan_pitch * sin_roll, dt * tan_pitch * cos_roll]),
            np.array([0.0, dt * cos_roll, -dt * sin_roll]),
        )
    tan_pitch, sin_roll, cos_roll = np.tan(pitch), np.sin(roll), np.cos(roll)
    roll_row = np.stack(
        np.broadcast_arrays(dt, dt * tan_pitch * sin_roll, dt * tan_pitch * cos_roll), -1
    )
    pitch_row = np.stack(np.broadcast_arrays(0.0, dt * cos_roll, -dt * sin_roll), -1)
    return roll_row, pitch_row


def _kinematic_index(model: ResponseModel) -> tuple[list[int], int, int] | None:
    return model.kinematic_index


def transition(model: ResponseModel, x: np.ndarray) -> np.ndarray:
    """A(k): the identified rows, and the Euler kinematics at the attitude x holds.

    Element by element, as :func:`kinematic_rows` of one step adds its rows (the filter calls
    this every step, on six states: array building would cost more than the sums)."""
    index = model.kinematic_index
    if index is None:
        return model.a
    (p, q, r), roll, pitch = index
    dt = model.dt
    roll_x, pitch_x = float(x[roll]), float(x[pitch])
    tan_pitch, sin_roll, cos_roll = math.tan(pitch_x), math.sin(roll_x), math.cos(roll_x)
    a = model.a.copy()
    a[roll, p] += dt
    a[roll, q] += dt * tan_pitch * sin_roll
    a[roll, r] += dt * tan_pitch * cos_roll
    a[pitch, p] += 0.0
    a[pitch, q] += dt * cos_roll
    a[pitch, r] += -dt * sin_roll
    return a


def jacobian(model: ResponseModel, x: np.ndarray, a: np.ndarray | None = None) -> np.ndarray:
    """d x(k+1) / d x(k): A(k) (``a``, if already built) and the kinematics' own dependence on
    the attitude (the extended Kalman filter's F; a roll error tilts where the pitch rate goes)."""
    a = (transition(model, x) if a is None else a).copy()
    index = model.kinematic_index
    if index is None:
        return a
    (_, q, r), roll, pitch = index
    roll_x, pitch_x, q_x, r_x = float(x[roll]), float(x[pitch]), float(x[q]), float(x[r])
    sin_roll, cos_roll = math.sin(roll_x), math.cos(roll_x)
    cos_pitch, tan_pitch = math.cos(pitch_x), math.tan(pitch_x)
    across = q_x * sin_roll + r_x * cos_roll  # the body rates across the roll axis
    along = q_x * cos_roll - r_x * sin_roll
    a[roll, roll] += model.dt * tan_pitch * along
    a[roll, pitch] += model.dt * across / cos_pitch**2
    a[pitch, roll] -= model.dt * across
    return a


def propagate(model: ResponseModel, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x(k+1) for rows of x(k) and u(k) at once (eq. 1 with A(k) of each row)."""
    following = x @ model.a.T + u @ model.b.T
    index = _kinematic_index(model)
    if index is not None:
        rates, roll, pitch = index
        roll_row, pitch_row = kinematic_rows(model.dt, x[:, roll], x[:, pitch])
        following[:, roll] += np.sum(roll_row * x[:, rates], axis=1)
        following[:, pitch] += np.sum(pitch_row * x[:, rates], axis=1)
    return following


@dataclass(frozen=True)
class Hypothesis:
    """What the GLR names: an actuator (a servo part) or a sensor (a measured state)."""

    fault_class: str  # "actuator" or "sensor"
    name: str  # the part (elevator, throttle, ...) or the state (p, q, r, airspeed, ...)
    glr: float  # rho' J^-1 rho over the window
    log_tail: float  # its chi-square log tail probability (the ranking)
    runner_up_log_tail: float  # the next best hypothesis's (how clear the choice is)


@dataclass
class _Record:
    """One step of the window, what the GLR replays: the transition and the input that drove
    the prediction into the step, and each scalar update made in it."""

    a: np.ndarray  # the Jacobian of the step (a fault's small effect propagates by it)
    u: np.ndarray
    dynamic: float  # (V / V_ref)^2 of that input
    updates: list[tuple[int, float, float, np.ndarray]]  # (state, nu / sqrt(S), S, gain)


@dataclass(frozen=True)
class ResponseStep:
    """The response test at one step (NaN where a state was not tested)."""

    predicted: np.ndarray  # the filter's prediction of each measurement, before the update
    statistic: np.ndarray  # beta_i, per state
    adaptive: PairStep | None = None  # the RKF and AKF, while they run
    estimate: np.ndarray | None = None  # this filter's (the OKF's) x(k/k)
    estimate_std: np.ndarray | None = None  # sqrt diag P(k/k)


def gravity_sensitivity(names: Sequence[str], u: np.ndarray, angle: str) -> np.ndarray:
    """d u / d roll or d u / d pitch at the attitude u was built from (its gravity terms)."""
    index = {name: i for i, name in enumerate(names)}
    sin_roll_cos_pitch = u[index["sin_roll_cos_pitch"]]
    cos_roll_cos_pitch = u[index["cos_roll_cos_pitch"]]
    sin_pitch = u[index["sin_pitch"]]
    cos_pitch = math.sqrt(max(0.0, 1.0 - sin_pitch * sin_pitch)) or 1e-9
    out = np.zeros(len(names))
    if angle == "roll":
        out[index["sin_roll_cos_pitch"]] = cos_roll_cos_pitch
        out[index["cos_roll_cos_pitch"]] = -sin_roll_cos_pitch
        out[index["abs:roll"]] = math.copysign(1.0, sin_roll_cos_pitch)
    else:
        tan_pitch = sin_pitch / cos_pitch
        out[index["sin_roll_cos_pitch"]] = -sin_roll_cos_pitch * tan_pitch
        out[index["cos_roll_cos_pitch"]] = -cos_roll_cos_pitch * tan_pitch
        out[index["sin_pitch"]] = cos_pitch
    return out


def log_tail(statistic: float, dof: int) -> float:
    """log P(chi-square(dof) > statistic) for 1 or 2 degrees of freedom, exact and finite far
    into the tail (where the probability itself underflows to 0 and every GLR would tie)."""
    if dof == 1:
        return math.log(2.0) + float(log_ndtr(-math.sqrt(max(statistic, 0.0))))
    if dof == 2:
        return -max(statistic, 0.0) / 2.0
    raise ValueError(f"log_tail: {dof} degrees of freedom (1 or 2 here)")


def stated_variance(variance: np.ndarray, added_noise: np.ndarray | None) -> np.ndarray:
    """The variance a filter states for its estimate: a state read from a substitute is stated
    no surer than the substitute's own spread (``added_noise``, per state; None without one).
    That error is the pair's slow disagreement (the wind estimate's error as the heading turns),
    which the filter, taking each sample's error as independent, would average down: on ALFA
    a triangle 3 m/s under the pitot for 10 s, its spread 1.8 m/s, the filter saying 0.8."""
    return variance if added_noise is None else np.maximum(variance, added_noise)


class ResponseDetector:
    """The Kalman filter on the response model, its innovation-mean tests and the GLR."""

    def __init__(
        self,
        model: ResponseModel,
        adaptation_window: int = SupervisorConfig.adaptation_window,
    ) -> None:
        """``adaptation_window`` is M of eqs. 6-8 and 12-14 ([supervisor], as on the ZAGI)."""
        self.model = model
        self._adaptation_window = adaptation_window
        self.pair = AdaptivePair(
            model.b,
            model.q,
            np.diag(model.noise_variance),
            adaptation_window,
            angles=model.angles,
        )
        n = len(model.states)
        self._angles = model.angles.tolist()
        self._noise_variance = model.noise_variance.tolist()
        self._x = np.full(n, math.nan)
        self._p = np.zeros((n, n))
        # per state, the steps and the z_i of its samples in the test's window
        self._window_steps = [deque[int]() for _ in range(n)]
        self._window_values = [deque[float]() for _ in range(n)]
        self._u = np.full(len(model.inputs), math.nan)  # u(k-1), drives the step to k
        self._dynamic = math.nan  # (V / V_ref)^2 of u(k-1)
        self._steps = 0  # steps since the filter started
        self._records: deque[_Record] = deque(maxlen=model.isolation_steps)
        self._named: tuple[int, Hypothesis | None] = (-(1 << 30), None)  # (step, last GLR)
        # what the pair needs of this step, should it start at it (start_adaptive), and what
        # its nominal innovation is made of (z, present, x(k/k-1)), handed to the pair at the
        # next step (so a start at this step is seeded with the steps before it only, as on
        # the ZAGI)
        self._this_step: tuple[Any, ...] | None = None
        # per state, whether its last measurement was a substitute (None: not measured yet)
        self._sources: list[bool | None] = [None] * n
        self._nominal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self.__init__(self.model, self._adaptation_window)

    def start_adaptive(self) -> PairStep | None:
        """A detection at this step: the RKF and AKF start from this filter's posterior of the
        step before and run this step (the paper's tau); None if the filter has no step yet."""
        if self._this_step is None:
            return None
        x_before, p_before, z, present, u, switched, added = self._this_step
        self.pair.start(x_before, p_before)
        if switched:
            self.pair.forget(switched, FORGOTTEN_VARIANCE)
        return self._pair_step(z, present, u, added)

    def stop_adaptive(self) -> None:
        self.pair.stop()

    def step(
        self,
        signals: Mapping[str, float],
        outputs: Mapping[str, float],
        fresh: Mapping[str, bool],
        prepared: tuple[np.ndarray, np.ndarray, float] | None = None,
        substitutes: Mapping[str, float] | None = None,
    ) -> ResponseStep:
        """One step. ``prepared``: this step's (z, u, (V / V_ref)^2) already built from these
        signals and outputs (a row of :func:`prepared_steps`, for an offline run).
        ``substitutes``: the states whose measurement is read this step from another unit (a
        named unit's healthy partner), each with the variance that source adds to R. A state
        whose source has just changed is forgotten first (:meth:`_switch_sources`)."""
        model = self.model
        if prepared is None:
            z = step_measurements(model.states, signals)
            u_now, dynamic_now = step_inputs(model.inputs, signals, outputs, model.speed_ref)
        else:
            z, u_now, dynamic_now = prepared
        u_last, self._u = self._u, u_now
        dynamic_last, self._dynamic = self._dynamic, dynamic_now
        x = self._x
        if not all(map(math.isfinite, [*u_last.tolist(), *x.tolist()])):
            self._start(z)  # a gap in the inputs (lost frames): the filter starts again
            n = len(model.states)
            return ResponseStep(np.full(n, math.nan), np.full(n, math.nan))
        if self._nominal is not None:
            self.pair.note_nominal(*self._nominal)
        x_before, p_before = x, self._p  # never changed in place: each step makes new ones
        a = transition(model, x)
        slope = jacobian(model, x, a)
        # ndarray.dot: the BLAS products of ``@``, without the matmul ufunc's dispatch
        predicted = self._x = a.dot(x) + model.b.dot(u_last)  # eq. 1
        self._p = slope.dot(self._p).dot(slope.T) + model.q  # eq. 2, the kinematics' Jacobian
        self._steps += 1
        values = z.tolist()
        flags = [
            math.isfinite(value) and fresh.get(name, False)
            for name, value in zip(model.states, values, strict=True)
        ]
        substitutes = substitutes or {}
        switched = self._switch_sources(substitutes, flags)
        added = [substitutes.get(name, 0.0) for name in model.states] if substitutes else None
        updates: list[tuple[int, float, float, np.ndarray]] = []
        self._records.append(_Record(slope, u_last, dynamic_last, updates))
        statistic = [math.nan] * len(z)
        for i, value in enumerate(values):
            if flags[i]:
                statistic[i] = self._update(i, value, updates, added[i] if added else 0.0)
        present = np.array(flags)
        added_noise = None if added is None else np.array(added)
        self._this_step = (x_before, p_before, z, present, u_last, switched, added_noise)
        self._nominal = (z, present, predicted)  # x(k/k-1): each update makes a new x
        adaptive = None
        if self.pair.running:
            adaptive = self._pair_step(z, present, u_last, added_noise)
        std = np.sqrt(np.maximum(stated_variance(self._p.diagonal(), added_noise), 0.0))
        return ResponseStep(predicted, np.array(statistic), adaptive, self._x, std)

    def _switch_sources(self, substitutes: Mapping[str, float], measured: list[bool]) -> list[int]:
        """The states measured this step from another source than at their last measurement
        (a substitute begins, or the unit is back), forgotten by this filter and the pair
        before their update: what the faulty unit told before it was named must not bias what
        follows (on ALFA a pitot reading 0 pulled the airspeed 2.4 m/s down in the 1.9 s
        before it was named), nor the substitute's offset linger once the unit is back."""
        switched = []
        for i, name in enumerate(self.model.states):
            if not measured[i]:
                continue
            source = name in substitutes
            if self._sources[i] is not None and self._sources[i] != source:
                switched.append(i)
            self._sources[i] = source
        if switched:
            self._p = forget_states(self._p, switched, FORGOTTEN_VARIANCE)
            if self.pair.running:
                self.pair.forget(switched, FORGOTTEN_VARIANCE)
        return switched

    def _pair_step(
        self,
        z: np.ndarray,
        present: np.ndarray,
        u: np.ndarray,
        added_noise: np.ndarray | None = None,
    ) -> PairStep:
        """The pair's step, each filter's A(k) and Jacobian at its own attitude."""
        model = self.model
        estimates = self.pair.estimates
        a = np.stack([transition(model, x) for x in estimates])
        slope = np.stack([jacobian(model, x, a_f) for x, a_f in zip(estimates, a, strict=True)])
        step = self.pair.step(a, slope, z, present, u, added_noise)
        return replace(step, variance=stated_variance(step.variance, added_noise))

    def _start(self, z: np.ndarray) -> None:
        """x from the measurements (an absent one at 0 with a covariance that says so)."""
        self._x = np.nan_to_num(z, nan=0.0)
        variance = np.where(np.isfinite(z), self.model.noise_variance, FORGOTTEN_VARIANCE)
        self._p = np.diag(variance)
        self._window_steps = [deque[int]() for _ in self.model.states]
        self._window_values = [deque[float]() for _ in self.model.states]
        self._steps = 0
        self._records.clear()
        self._named = (-(1 << 30), None)
        self.pair.stop()  # and the pair with it: its state is of the flight before the gap
        self.pair.forget_nominal()
        self._this_step, self._nominal = None, None

    def _update(
        self,
        i: int,
        z: float,
        updates: list[tuple[int, float, float, np.ndarray]],
        added_noise: float = 0.0,
    ) -> float:
        """One measurement's update (eqs. 3-5 with H the i-th unit row) and its test; the
        update's (state, nu / sqrt(S), S, gain) is added to ``updates`` (the step's record).
        ``added_noise``: what a substitute source adds to the state's R."""
        x, p = self._x, self._p
        innovation = z - float(x[i])
        if self._angles[i]:  # an attitude across +-180 deg is not a jump of 360
            innovation = (innovation + math.pi) % (2 * math.pi) - math.pi
        variance = float(p[i, i]) + self._noise_variance[i] + added_noise
        gain = p[:, i] / variance
        self._x = x + gain * innovation
        self._p = p - gain[:, None] * p[i, :]  # the outer product gain x P[i, :]
        normalised = innovation / math.sqrt(variance)
        updates.append((i, normalised, variance, gain))
        steps, window = self._steps, self.model.window
        at, values = self._window_steps[i], self._window_values[i]
        at.append(steps)
        values.append(normalised)
        while at[0] <= steps - window:
            at.popleft()
            values.popleft()
        if steps < window or len(values) < MIN_WINDOW_SAMPLES:
            return math.nan
        total = math.fsum(values)
        return total * total / len(values)

    @property
    def last_record(self) -> _Record | None:
        """The latest step's Jacobian, input and scalar updates (None before the filter's first
        step after a start): what a signature run beside the filter needs (EffectInformation)."""
        return self._records[-1] if self._steps and self._records else None

    def isolate(self) -> Hypothesis | None:
        """Every hypothesis's GLR over the window's records, ranked (see the module doc).

        Computed again at most once a test window while a state stays over its threshold:
        the GLR replays the whole isolation window, and the answer changes slowly."""
        named_at, named = self._named
        if self._steps - named_at < self.model.window:
            return named
        named = self._rank()
        self._named = (self._steps, named)
        return named

    def _rank(self) -> Hypothesis | None:
        """Each hypothesis's GLR maximised over its onset too (:meth:`_best_glr`), ranked by
        its tail probability under no fault."""
        if not self._records:
            return None
        hypotheses = self._hypotheses()
        best = self._best_glr(hypotheses, list(self._records))
        scores = [
            (fault_class, name, best[name], log_tail(best[name], len(columns)))
            for fault_class, name, columns in hypotheses
        ]
        scores.sort(key=lambda item: item[3])
        runner_up = scores[1][3] if len(scores) > 1 else 0.0
        fault_class, name, glr, tail = scores[0]
        return Hypothesis(fault_class, name, glr, tail, runner_up)

    def still_explains(self, name: str, probability: float) -> bool:
        """Whether the sensor hypothesis ``name`` still explains the last test window (``window``
        steps): its GLR there has a tail probability under no fault below ``probability``. A
        lasting bias does; one that went away no longer does once the window has left it
        behind. (The innovation test alone cannot tell: the filter follows a lasting bias, and
        the test falls quiet while it is still there.)"""
        hypotheses = self._hypotheses()  # all of them: the signature columns are laid out so
        if not self._records or not any(h[0] == "sensor" and h[1] == name for h in hypotheses):
            return True  # nothing to judge by: the fault stays named
        recent = list(self._records)[-self.model.window :]
        return log_tail(self._best_glr(hypotheses, recent)[name], 1) < math.log(probability)

    def _best_glr(
        self, hypotheses: list[tuple[str, str, list[int]]], records: list[_Record]
    ) -> dict[str, float]:
        """Each hypothesis's GLR over ``records`` maximised over its onset (every ONSET_STRIDE
        steps): a fault assumed from the records' start fits the steps before it badly, and
        less badly for a drifting signature (a gyro bias) than a step (an attitude bias)."""
        best = {name: 0.0 for _, name, _ in hypotheses}
        for onset in range(0, max(1, len(records) - MIN_ONSET_TAIL), ONSET_STRIDE):
            rho, info = self._signatures(records[onset:], hypotheses)
            for _, name, columns in hypotheses:
                block = np.ix_(columns, columns)
                try:
                    solved = np.linalg.solve(
                        info[block] + 1e-9 * np.eye(len(columns)), rho[columns]
                    )
                except np.linalg.LinAlgError:
                    continue
                best[name] = max(best[name], float(rho[columns] @ solved))
        return best

    def _hypotheses(self) -> list[tuple[str, str, list[int]]]:
        """(class, name, signature columns): 2 per actuator part, then 1 per modelled sensor."""
        model = self.model
        out = [("actuator", part, [2 * j, 2 * j + 1]) for j, part in enumerate(model.parts)]
        column = 2 * len(model.parts)
        for i, state in enumerate(model.states):
            if len(model.thresholds) and np.isinf(model.thresholds[i]):
                continue  # a state without a model has no sensor hypothesis either
            out.append(("sensor", state, [column]))
            column += 1
        return out

    def _signatures(
        self, records: list[_Record], hypotheses: list[tuple[str, str, list[int]]]
    ) -> tuple[np.ndarray, np.ndarray]:
        """rho and J of every signature column at once: the signatures run through the
        recorded predictions and updates (eqs. 1-5 on the fault alone)."""
        model = self.model
        width = sum(len(columns) for _, _, columns in hypotheses)
        plain = [model.part_columns(part)[0] for part in model.parts]
        scheduled = [model.part_columns(part)[1] for part in model.parts]
        bias = np.zeros((len(model.states), width))  # a sensor's bias enters its innovation
        for fault_class, name, columns in hypotheses:
            if fault_class == "sensor":
                bias[model.states.index(name), columns[0]] = 1.0
        attitude = [  # an attitude sensor's bias also moves the gravity inputs u is built from
            (columns[0], name)
            for fault_class, name, columns in hypotheses
            if fault_class == "sensor" and name in KINEMATIC
        ]
        error = np.zeros((len(model.states), width))  # the fault's share of the prediction
        rho, info = np.zeros(width), np.zeros((width, width))
        actuators = 2 * len(plain)
        for record in records:
            entering = np.zeros_like(error)
            power = control_power(model, record, plain, scheduled)
            entering[:, 0:actuators:2] = power
            entering[:, 1:actuators:2] = power * record.u[plain]
            for column, name in attitude:
                entering[:, column] = model.b @ gravity_sensitivity(model.inputs, record.u, name)
            error = signature_step(record, error, entering, rho, info, bias)
        return rho, info


def control_power(model: ResponseModel, record: _Record, plain: Any, scheduled: Any) -> Any:
    """b_j(k): the B columns of the parts, the scheduled one by the step's (V / V_ref)^2."""
    return model.b[:, plain] + model.b[:, scheduled] * record.dynamic


def signature_step(
    record: _Record,
    error: np.ndarray,
    entering: np.ndarray,
    rho: np.ndarray,
    info: np.ndarray,
    bias: np.ndarray | None = None,
) -> np.ndarray:
    """One recorded step of fault signatures through the filter (eqs. 1-5 on the fault alone):
    ``error`` (states, signatures), the faults' share of the prediction before the step, is
    propagated and takes what each fault adds to x(k+1) (``entering``); each scalar update then
    sees it (with a sensor's own ``bias``) in its innovation and takes its share. Adds the
    step's terms to ``rho`` (sum g' S^-1 nu) and ``info`` (J = sum g' S^-1 g) in place, in the
    order of the updates; returns the new error."""
    error = record.a @ error + entering
    for i, normalised, variance, gain in record.updates:
        # what the innovation gets (eq. 3): a copy, as the update below writes the row
        effect = error[i].copy() if bias is None else error[i] + bias[i]
        scaled = effect / math.sqrt(variance)
        rho += scaled * normalised
        info += np.outer(scaled, scaled)
        error -= np.outer(gain, effect)  # the update takes its share of it (eq. 4)
    return error


class EffectInformation:
    """What a flight tells of one part's effect: the part's signature [b_j(k), b_j(k) u_j(k)]
    (its actuator hypothesis in the GLR) run through the filter's own predictions and updates
    (eqs. 1-5 on the fault alone), summed as rho = sum g' S^-1 nu and J = sum g' S^-1 g.

    A loss of a fraction l of the part's effect about a deflection u_0 (0: the whole deflection;
    the simulator's loss of effect: about its trim) adds b_j (u_0 + (1 - l)(u_j - u_0)) - b_j
    u_j to x(k+1), the fault f = (l u_0, -l) of the signature. Its noncentrality f' J f
    (:func:`loss_noncentrality`) is twice the expected log-likelihood ratio of that loss
    against none (the innovations' Kullback-Leibler divergence), so a sequential test with a
    threshold of h nats needs about the time f' J f takes to reach 2 h. Not knowing u_0
    leaves the Schur complement of J (:func:`trim_free_noncentrality`): the information in
    the deflection's spread only."""

    def __init__(self, model: ResponseModel, part: str) -> None:
        if part not in model.parts:
            raise ValueError(f"part {part!r}: the response model's parts are {model.parts}")
        self.model = model
        self.part = part
        self._columns = model.part_columns(part)
        self._error = np.zeros((len(model.states), 2))

    def reset(self) -> None:
        """The filter started again: the signature's share of its prediction is gone too."""
        self._error = np.zeros((len(self.model.states), 2))

    def add(self, record: _Record | None) -> tuple[np.ndarray, np.ndarray]:
        """This step's (rho, J) terms from the filter's record of it (zeros for none)."""
        if record is None:
            self.reset()
            return np.zeros(2), np.zeros((2, 2))
        plain, scheduled = self._columns
        power = control_power(self.model, record, plain, scheduled)
        entering = np.column_stack([power, power * record.u[plain]])
        rho, info = np.zeros(2), np.zeros((2, 2))
        self._error = signature_step(record, self._error, entering, rho, info)
        return rho, info


def loss_noncentrality(info: np.ndarray, loss: float, about: float) -> float:
    """f' J f for a loss of ``loss`` (a fraction) of the effect about the deflection ``about``
    (in the model's input units, (PWM - 1500) / 100): see :class:`EffectInformation`."""
    fault = np.array([loss * about, -loss])
    return float(fault @ info @ fault)


def trim_free_noncentrality(info: np.ndarray, loss: float) -> float:
    """The noncentrality of a loss of ``loss`` about a deflection not known: J's Schur
    complement J_11 - J_01^2 / J_00 times loss^2 (0 where J_00 is 0: nothing seen)."""
    if not info[0, 0] > 0:
        return 0.0
    return float(loss**2 * (info[1, 1] - info[0, 1] ** 2 / info[0, 0]))


__all__ = [
    "KINEMATIC",
    "STATES",
    "EffectInformation",
    "Hypothesis",
    "ResponseDetector",
    "ResponseModel",
    "ResponseStep",
    "gravity_sensitivity",
    "input_names",
    "inputs",
    "jacobian",
    "kinematic_rows",
    "log_tail",
    "loss_noncentrality",
    "measured",
    "prepared_steps",
    "propagate",
    "transition",
    "trim_free_noncentrality",
]
