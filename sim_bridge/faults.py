"""Fault specifications: parse, validate and apply (pure: no I/O, no clocks).

A fault is written ``KIND:TARGET[:MAGNITUDE]@START-END`` (times in seconds of simulated time),
e.g. ``bias:theta:2@30-60``, ``noise:theta:10@30-60``, ``loe:elevator:0.001@30-60``. ``END`` may be
left out (``@30-``) for a fault that lasts to the end of the run. A fault is active at the step
with time t when ``START <= t <= END``: with dt = 0.1 s, ``@30-60`` covers steps 300..600 inclusive,
the paper's interval 300 <= j <= 600 (section 4, eqs. 23-24).

Magnitudes are in the model's SI units (m/s, rad, rad/s, m, throttle 0..1) so that the paper's
``bias:theta:2`` adds exactly 2 to z_theta as eq. 23 does. A ``deg`` suffix (``2deg``) converts an
angle, angular rate or surface magnitude from degrees.

Sensor faults (targets: the measured channels u, w, q, theta, h, beta, p, r, phi) act on the
transmitted channel value z_i = (H x)_i + v_i, before it is mapped to MAVLink fields. The
channels are the primary units, as on a real aircraft a fault hits one sensor: p, q, r are IMU
1 (HIGHRES_IMU, ATTITUDE's rates, RAW_IMU), theta and phi the autopilot's attitude estimate
(ATTITUDE), h the baro (SCALED_PRESSURE.press_abs and the altitudes of GLOBAL_POSITION_INT and
VFR_HUD, which the autopilot takes from it), u, w and beta the air data (the pitot's VFR_HUD
airspeed and SCALED_PRESSURE.press_diff, AOA_SSA). With ``--redundant-units`` the other units
(IMU 2 in SCALED_IMU2, AHRS2, the GPS altitude of GPS_RAW_INT; :mod:`sim_bridge.units`) keep
reading the true state through their own errors:

========  =========  =====================================================================
kind      magnitude  effect on channel i while active
========  =========  =====================================================================
bias      offset     z_i + b  (eq. 23)
noise     factor k   (H x)_i + k v_i: the measurement noise is multiplied by k (eq. 24)
drift     rate /s    z_i + rate (t - START): a ramp from zero at onset
stuck     (none)     frozen at the value the channel had at the first active step
dropout   (none)     missing (NaN): the fields that carry it are not sent (see telemetry)
spike     amplitude  z_i +- amplitude at randomly chosen steps (``probability`` per step,
                     default 0.05; seeded, independent of the plant's noise stream)
========  =========  =====================================================================

Actuator faults (targets: elevator, throttle, aileron, rudder) change what the plant gets; the
commanded value still goes out in SERVO_OUTPUT_RAW:

========  =========  =====================================================================
kind      magnitude  applied control while active
========  =========  =====================================================================
loe       factor k   trim + k (commanded - trim): the deflection about trim is scaled, which
                     for the linear plant is exactly the paper's scaling of the input's column
                     of B by k (section 4.3); 0 <= k <= 1
stuck     (none)     frozen at the value applied at the step before onset
hardover  position   the absolute position given (rad, within the surface travel; throttle 0..1)
float     flutter    the surface floats free: it relaxes to zero absolute deflection (zero
                     hinge moment) with time constant FLOAT_TIME_CONSTANT, plus seeded random
                     flutter of the given standard deviation (default 0); a floating throttle
                     relaxes to 0 (motor freewheeling)
========  =========  =====================================================================

Dropout and coupled channels: the channel is set to NaN in z and z is mapped to fields, so
every field computed from it is NaN (see :mod:`sim_bridge.telemetry` for which messages stop).
u and w are carried by airspeed, AOA and SSA together and the stability-axis p and r by both
body gyros, so a receiver loses u and w when u, w or beta drops out (and beta too for beta),
and p and r when either drops out; q, theta, h and phi drop alone.

Several faults on one channel compose in this order: noise scale, then additive (bias, drift,
spike), then stuck, then dropout; actuator faults apply in the order given.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.model.linear_model import INPUT_NAMES, STATE_NAMES

SENSOR_TARGETS: tuple[str, ...] = STATE_NAMES
ACTUATOR_TARGETS: tuple[str, ...] = INPUT_NAMES

SENSOR_KINDS: tuple[str, ...] = ("bias", "noise", "drift", "stuck", "dropout", "spike")
ACTUATOR_KINDS: tuple[str, ...] = ("loe", "stuck", "hardover", "float")
KINDS: tuple[str, ...] = tuple(dict.fromkeys(SENSOR_KINDS + ACTUATOR_KINDS))

# Kinds whose magnitude is required; the others take none, except float (optional flutter).
_NEEDS_MAGNITUDE = frozenset({"bias", "noise", "drift", "spike", "loe", "hardover"})
_NO_MAGNITUDE = frozenset({"stuck", "dropout"})
# Targets whose magnitude may be given in degrees (angles, angular rates, surfaces).
_ANGULAR_TARGETS = frozenset(
    {"q", "theta", "beta", "p", "r", "phi", "elevator", "aileron", "rudder"}
)

DEFAULT_SPIKE_PROBABILITY = 0.05
FLOAT_TIME_CONSTANT = 0.3  # s, a free surface settling in the flow
_TIME_TOLERANCE = 1e-9  # s, so that step times k*dt computed in floating point hit the window

SCENARIO_KEYS = ("name", "description", "duration", "seed", "fidelity", "fault")
FAULT_KEYS = ("kind", "target", "magnitude", "start", "end", "probability")
FIDELITIES = ("linear", "nonlinear")


class FaultSpecError(ValueError):
    """A fault spec or scenario that cannot be used; the message names the field."""


@dataclass(frozen=True)
class FaultSpec:
    """One validated fault. ``magnitude`` is in SI units (None when the kind takes none)."""

    kind: str
    target: str
    magnitude: float | None
    start: float
    end: float = math.inf
    probability: float | None = None  # spikes only

    @property
    def domain(self) -> str:
        """ "sensor" or "actuator", from the target."""
        return "sensor" if self.target in SENSOR_TARGETS else "actuator"

    @property
    def channel(self) -> int:
        """Index of the target in z (sensor) or in the input vector (actuator)."""
        names = SENSOR_TARGETS if self.domain == "sensor" else ACTUATOR_TARGETS
        return names.index(self.target)

    def active(self, t: float) -> bool:
        return self.start - _TIME_TOLERANCE <= t <= self.end + _TIME_TOLERANCE

    @property
    def spec(self) -> str:
        """Canonical text form, parseable by :func:`parse_fault`."""
        mag = "" if self.magnitude is None else f":{_num(self.magnitude)}"
        end = "" if math.isinf(self.end) else _num(self.end)
        return f"{self.kind}:{self.target}{mag}@{_num(self.start)}-{end}"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "spec": self.spec,
            "kind": self.kind,
            "target": self.target,
            "domain": self.domain,
            "magnitude": self.magnitude,
            "start": self.start,
            "end": None if math.isinf(self.end) else self.end,
        }
        if self.probability is not None:
            out["probability"] = self.probability
        return out


def _num(value: float) -> str:
    """Short text for a number that parses back to exactly the same float."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def _fail(where: str, message: str) -> FaultSpecError:
    return FaultSpecError(f"{where}: {message}")


def _parse_number(text: str, what: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _fail(where, f"{what} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise _fail(where, f"{what} must be finite, got {text!r}")
    return value


def _parse_magnitude(raw: Any, target: str, where: str) -> float:
    """A number, or a string with an optional ``deg`` suffix for angular targets."""
    if isinstance(raw, bool):
        raise _fail(where, f"magnitude must be a number, got {raw!r}")
    if isinstance(raw, int | float):
        value = float(raw)
        if not math.isfinite(value):
            raise _fail(where, f"magnitude must be finite, got {raw!r}")
        return value
    if not isinstance(raw, str):
        raise _fail(where, f"magnitude must be a number, got {raw!r}")
    text = raw.strip().lower()
    if text.endswith("deg"):
        if target not in _ANGULAR_TARGETS:
            raise _fail(
                where,
                f"magnitude {raw!r}: 'deg' is allowed only for angular targets "
                f"({', '.join(sorted(_ANGULAR_TARGETS))})",
            )
        return math.radians(_parse_number(text[:-3], "magnitude", where))
    return _parse_number(text, "magnitude", where)


def make_fault(
    kind: Any,
    target: Any,
    magnitude: Any = None,
    start: Any = None,
    end: Any = None,
    probability: Any = None,
    where: str = "fault",
) -> FaultSpec:
    """Validate the fields of one fault and build it; raise FaultSpecError naming the field."""
    if not isinstance(kind, str) or kind.strip().lower() not in KINDS:
        raise _fail(where, f"kind {kind!r} is not known; allowed: {', '.join(KINDS)}")
    kind = kind.strip().lower()
    allowed_targets = SENSOR_TARGETS + ACTUATOR_TARGETS
    if not isinstance(target, str) or target.strip().lower() not in allowed_targets:
        raise _fail(
            where,
            f"target {target!r} is not known; allowed: sensor channels "
            f"{', '.join(SENSOR_TARGETS)}; actuators {', '.join(ACTUATOR_TARGETS)}",
        )
    target = target.strip().lower()
    domain = "sensor" if target in SENSOR_TARGETS else "actuator"
    kinds = SENSOR_KINDS if domain == "sensor" else ACTUATOR_KINDS
    if kind not in kinds:
        raise _fail(
            where,
            f"kind {kind!r} does not apply to {domain} target {target!r}; "
            f"allowed {domain} kinds: {', '.join(kinds)}",
        )
    mag = _check_magnitude(kind, target, magnitude, where)
    t0, t1 = _check_window(start, end, where)
    prob = _check_probability(kind, probability, where)
    return FaultSpec(kind, target, mag, t0, t1, prob)


def _check_magnitude(kind: str, target: str, raw: Any, where: str) -> float | None:
    if raw is None or (isinstance(raw, str) and not raw.strip()):
        if kind in _NEEDS_MAGNITUDE:
            raise _fail(where, f"kind {kind!r} needs a magnitude (KIND:TARGET:MAGNITUDE@...)")
        return None
    if kind in _NO_MAGNITUDE:
        raise _fail(where, f"kind {kind!r} takes no magnitude, got {raw!r}")
    value = _parse_magnitude(raw, target, where)
    if kind == "noise" and value < 0:
        raise _fail(where, f"noise factor must be >= 0, got {value:g}")
    if kind == "loe" and not 0.0 <= value <= 1.0:
        raise _fail(where, f"loss-of-effectiveness factor must be in [0, 1], got {value:g}")
    if kind == "spike" and value <= 0:
        raise _fail(where, f"spike amplitude must be > 0, got {value:g}")
    if kind == "float" and value < 0:
        raise _fail(where, f"float flutter (std) must be >= 0, got {value:g}")
    if kind == "hardover" and target == "throttle" and not 0.0 <= value <= 1.0:
        raise _fail(where, f"throttle hard-over position must be in [0, 1], got {value:g}")
    return value


def _check_window(start: Any, end: Any, where: str) -> tuple[float, float]:
    def as_time(raw: Any, name: str) -> float:
        if isinstance(raw, bool) or not isinstance(raw, int | float | str):
            raise _fail(where, f"{name} must be a time in seconds, got {raw!r}")
        value = _parse_number(str(raw), name, where) if isinstance(raw, str) else float(raw)
        if not math.isfinite(value) or value < 0:
            raise _fail(where, f"{name} must be a finite time >= 0 s, got {raw!r}")
        return value

    if start is None:
        raise _fail(where, "start time is missing (KIND:TARGET:MAGNITUDE@START-END)")
    t0 = as_time(start, "start")
    t1 = math.inf if end is None or (isinstance(end, str) and not end.strip()) else None
    if t1 is None:
        t1 = as_time(end, "end")
        if t1 < t0:
            raise _fail(where, f"end {t1:g} s is before start {t0:g} s")
    return t0, t1


def _check_probability(kind: str, raw: Any, where: str) -> float | None:
    if raw is None:
        return DEFAULT_SPIKE_PROBABILITY if kind == "spike" else None
    if kind != "spike":
        raise _fail(where, f"probability applies only to spike faults, not {kind!r}")
    if isinstance(raw, bool) or not isinstance(raw, int | float) or not 0 < raw <= 1:
        raise _fail(where, f"probability must be a number in (0, 1], got {raw!r}")
    return float(raw)


# START may carry its own sign ("@-1-2" is start -1, end 2), so it is refused by name, not
# misread as an empty start.
_SPEC_RE = re.compile(r"^(?P<head>[^@]*)@(?P<start>\s*-?[^-]*)(?:-(?P<end>.*))?$")


def parse_fault(text: str) -> FaultSpec:
    """Parse ``KIND:TARGET[:MAGNITUDE]@START-END``; raise FaultSpecError naming the part."""
    where = f"fault spec {text!r}"
    if not isinstance(text, str):
        raise _fail("fault spec", f"must be a string, got {text!r}")
    match = _SPEC_RE.match(text.strip())
    if not match:
        raise _fail(where, "expected KIND:TARGET:MAGNITUDE@START-END, e.g. bias:theta:2@30-60")
    parts = match["head"].split(":")
    if len(parts) not in (2, 3):
        raise _fail(where, "expected KIND:TARGET or KIND:TARGET:MAGNITUDE before '@'")
    magnitude = parts[2] if len(parts) == 3 else None
    return make_fault(parts[0], parts[1], magnitude, match["start"], match["end"], where=where)


@dataclass(frozen=True)
class Scenario:
    """A named set of faults plus optional run settings (None = use the command line's)."""

    name: str
    faults: tuple[FaultSpec, ...] = ()
    description: str = ""
    duration: float | None = None
    seed: int | None = None
    fidelity: str | None = None


def parse_scenario(data: Mapping[str, Any], source: str = "scenario") -> Scenario:
    """Validate a scenario table (as read from TOML); raise FaultSpecError naming the field."""
    unknown = sorted(set(data) - set(SCENARIO_KEYS))
    if unknown:
        raise _fail(
            source, f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(SCENARIO_KEYS)}"
        )
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise _fail(source, f"name must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise _fail(source, "description must be a string")
    duration = data.get("duration")
    if duration is not None and (
        isinstance(duration, bool) or not isinstance(duration, int | float) or not duration > 0
    ):
        raise _fail(source, f"duration must be a number of seconds > 0, got {duration!r}")
    seed = data.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise _fail(source, f"seed must be an integer >= 0, got {seed!r}")
    fidelity = data.get("fidelity")
    if fidelity is not None and fidelity not in FIDELITIES:
        raise _fail(source, f"fidelity {fidelity!r} is not known; allowed: {', '.join(FIDELITIES)}")
    tables = data.get("fault", [])
    if not isinstance(tables, list):
        raise _fail(source, "fault must be an array of tables ([[fault]])")
    faults = tuple(_fault_from_table(t, f"{source}: fault[{i}]") for i, t in enumerate(tables))
    return Scenario(
        name=name,
        faults=faults,
        description=description,
        duration=None if duration is None else float(duration),
        seed=seed,
        fidelity=fidelity,
    )


def _fault_from_table(table: Any, where: str) -> FaultSpec:
    if not isinstance(table, Mapping):
        raise _fail(where, "must be a table with keys " + ", ".join(FAULT_KEYS))
    unknown = sorted(set(table) - set(FAULT_KEYS))
    if unknown:
        raise _fail(where, f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(FAULT_KEYS)}")
    for key in ("kind", "target", "start"):
        if key not in table:
            raise _fail(where, f"{key} is missing")
    return make_fault(
        table["kind"],
        table["target"],
        table.get("magnitude"),
        table["start"],
        table.get("end"),
        table.get("probability"),
        where=where,
    )


BUNDLED_DIR = Path(__file__).resolve().parent / "scenarios"


def bundled_scenarios() -> list[str]:
    return sorted(p.stem for p in BUNDLED_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read a bundled scenario by name or a TOML file by path (the only I/O in this module)."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        path = BUNDLED_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise FaultSpecError(
                f"scenario {name_or_path!r}: no such file or bundled scenario; bundled: "
                + ", ".join(bundled_scenarios())
            )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FaultSpecError(f"scenario {str(path)!r}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise FaultSpecError(f"scenario {str(path)!r}: not valid TOML: {exc}") from None
    return parse_scenario(data, source=str(path))


# ---- applying faults --------------------------------------------------------------------


def active_faults(faults: Iterable[FaultSpec], t: float) -> list[FaultSpec]:
    return [f for f in faults if f.active(t)]


@dataclass
class SensorFaults:
    """Applies sensor faults to z step by step. Deterministic for a given seed."""

    faults: Sequence[FaultSpec]
    seed: int = 0
    _frozen: dict[int, float] = field(default_factory=dict)
    _rngs: dict[int, np.random.Generator] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.faults = [f for f in self.faults if f.domain == "sensor"]
        for i, f in enumerate(self.faults):
            if f.kind == "spike":  # its own stream: adding a spike leaves the plant noise alone
                self._rngs[i] = np.random.default_rng([self.seed, 7001, i])

    def apply(self, t: float, z_true: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """Transmitted channel values for this step from H x and the noise sample v."""
        scale = np.ones_like(noise)
        offset = np.zeros_like(noise)
        live = [(i, f) for i, f in enumerate(self.faults) if f.active(t)]
        for i, f in live:
            if f.kind == "noise":
                scale[f.channel] *= f.magnitude
            elif f.kind == "bias":
                offset[f.channel] += f.magnitude
            elif f.kind == "drift":
                offset[f.channel] += f.magnitude * (t - f.start)
            elif f.kind == "spike":
                rng = self._rngs[i]
                hit, sign = rng.random() < f.probability, rng.choice((-1.0, 1.0))
                offset[f.channel] += sign * f.magnitude if hit else 0.0
        z = z_true + scale * noise + offset
        for i, f in live:
            if f.kind == "stuck":
                z[f.channel] = self._frozen.setdefault(i, float(z[f.channel]))
        for _, f in live:
            if f.kind == "dropout":
                z[f.channel] = np.nan
        return z


@dataclass
class ActuatorFaults:
    """Turns commanded controls (absolute) into applied controls. Deterministic for a seed."""

    faults: Sequence[FaultSpec]
    trim_controls: np.ndarray
    dt: float
    seed: int = 0
    _previous: np.ndarray | None = None
    _frozen: dict[int, float] = field(default_factory=dict)
    _rngs: dict[int, np.random.Generator] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.faults = [f for f in self.faults if f.domain == "actuator"]
        for i, f in enumerate(self.faults):
            if f.kind == "float":
                self._rngs[i] = np.random.default_rng([self.seed, 7002, i])

    def apply(self, t: float, commanded: np.ndarray) -> np.ndarray:
        applied = np.array(commanded, dtype=float)
        previous = applied.copy() if self._previous is None else self._previous
        for i, f in enumerate(self.faults):
            if not f.active(t):
                continue
            k = f.channel
            if f.kind == "loe":
                applied[k] = self.trim_controls[k] + f.magnitude * (
                    applied[k] - self.trim_controls[k]
                )
            elif f.kind == "stuck":
                applied[k] = self._frozen.setdefault(i, float(previous[k]))
            elif f.kind == "hardover":
                applied[k] = f.magnitude
            elif f.kind == "float":
                decay = math.exp(-self.dt / FLOAT_TIME_CONSTANT)
                flutter = (f.magnitude or 0.0) * self._rngs[i].standard_normal()
                applied[k] = previous[k] * decay + flutter
        self._previous = applied.copy()
        return applied
