"""Airframe files: load, validate strictly, and turn into the paper's discrete linear model.

Two formats (the top-level ``format`` key):

- ``"physical"`` (fdi_service/airframes/zagi.toml): mass, inertia, geometry, propeller and
  aerodynamic coefficients; the model is trimmed (:mod:`trim`), linearised into the template of
  eqs. A-1/A-2 (:mod:`stability`, :mod:`linearise`) and discretised with a zero-order hold.
- ``"linear"`` (fdi_service/airframes/example_direct.toml): A, B, G, H, Q, R and dt given
  directly (eq. A-3), optional names and trim, so other aircraft can be used; H may be any
  full-rank matrix (the example's is 5 x 4).

``load_model_airframe("zagi")`` reads the bundled fdi_service/airframes/zagi.toml; an argument
that is a Path, ends in ".toml" or contains "/" is read as a file path instead. The third format,
``"identified"``, belongs to :mod:`fdi_service.identification`; :func:`fdi_service.airframes.
load_airframe` reads all three.

Both carry a [mavlink] table (:class:`MavlinkMapping`). Every key is checked: a missing,
unknown or bad value raises :class:`ConfigError` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import math
import tomllib
import types
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.config import ConfigError, names_a_file
from fdi_service.model import linearise
from fdi_service.model.file_checks import FileChecker
from fdi_service.model.linear_model import INPUT_NAMES, STATE_NAMES, LinearModel, Trim
from fdi_service.model.mavlink_mapping import MavlinkMapping
from fdi_service.model.parameters import AircraftParameters
from fdi_service.model.stability import StabilityDerivatives, stability_derivatives
from fdi_service.model.trim import TrimError, solve_trim

__all__ = [
    "Airframe",
    "ConfigError",
    "MavlinkMapping",
    "ModelOptions",
    "airframe_from_document",
    "bundled_airframe_path",
    "load_model_airframe",
    "read_airframe_document",
]

# Beside the package's modules, both in a checkout and in an installed wheel (package data).
# (Not importlib.resources: this checkout's editable install maps fdi_service as a namespace.)
_BUNDLED = Path(__file__).resolve().parent.parent / "airframes"


def _words(text: str) -> tuple[str, ...]:
    return tuple(text.split())


_OPTIONS = {
    "drag_model": ("polar", "linear"),
    "elevator_drag": ("zero", "table"),
    "rudder": ("none", "aerosonde_standin"),
    "dw_dq": ("u0", "u0+Zq"),
}
_POSITIVE = {"mass", "Jx", "Jy", "Jz", "S", "b", "c", "rho", "g", "S_prop", "C_prop", "k_motor"}
# Magnitude bounds far outside any aircraft, so that absurd numbers (a typo of 1e30, a
# coefficient of 1500) are refused by key instead of overflowing trim or the matrix exponential.
_MAGNITUDE = {"mass": 1e5, "Jx": 1e7, "Jy": 1e7, "Jz": 1e7, "Jxz": 1e7, "S": 1e4, "b": 1e3}
_MAGNITUDE |= {"c": 1e3, "rho": 10.0, "g": 100.0, "S_prop": 100.0, "k_motor": 1e3, "M": 1e3}
_COEFFICIENT_MAX = 100.0  # |C_*| per rad and other dimensionless entries
_STD_MAX = 1e3  # noise standard deviations, state units
_PHYSICAL_SECTIONS: dict[str, tuple[str, ...]] = {
    "mass_properties": ("mass", "Jx", "Jy", "Jz", "Jxz"),
    "geometry": ("S", "b", "c"),
    "environment": ("rho", "g"),
    "propeller": ("S_prop", "C_prop", "k_motor", "k_Tp", "k_Omega"),
    "drag_polar": ("C_Dp", "e"),
    "stall": ("M", "alpha0", "epsilon"),
    "longitudinal": _words("C_L0 C_La C_Lq C_Lde C_D0 C_Da C_Dq C_Dde C_m0 C_ma C_mq C_mde"),
    "lateral": _words(
        "C_Y0 C_Yb C_Yp C_Yr C_Yda C_Ydr C_l0 C_lb C_lp C_lr C_lda C_ldr "
        "C_n0 C_nb C_np C_nr C_nda C_ndr"
    ),
    "rudder_standin": ("C_Ydr", "C_ldr", "C_ndr"),
}
_MAVLINK_KEYS = _words(
    "elevon_left_servo elevon_right_servo throttle_servo rudder_servo pwm_center_us "
    "elevon_throw_us elevon_throw_deg pwm_min_us pwm_max_us throttle_pwm_min_us "
    "throttle_pwm_max_us"
)


@dataclass(frozen=True)
class ModelOptions:
    """The documented modelling choices of a physical airframe file ([options])."""

    drag_model: str = "polar"
    elevator_drag: str = "zero"
    rudder: str = "none"
    dw_dq: str = "u0"


@dataclass(frozen=True)
class TrimRequest:
    airspeed: float
    altitude: float
    dt: float


@dataclass(frozen=True)
class ControlLimits:
    elevon_max: float  # rad
    throttle_min: float
    throttle_max: float


@dataclass(frozen=True, eq=False)
class Airframe:
    """A loaded airframe file. ``parameters`` is None for a ``"linear"`` file."""

    name: str
    description: str
    source: str
    format: str
    mavlink: MavlinkMapping
    sensor_noise_std: Mapping[str, float]
    process_noise_std: Mapping[str, float]
    measurement_names: tuple[str, ...]
    G: np.ndarray
    H: np.ndarray
    parameters: AircraftParameters | None = None
    options: ModelOptions | None = None
    trim_request: TrimRequest | None = None
    limits: ControlLimits | None = None
    direct_model: LinearModel | None = None

    def trim(self) -> Trim:
        """The operating point: solved (physical) or as given in the file (linear)."""
        if self.direct_model is not None:
            return self.direct_model.trim
        req, lim = self.trim_request, self.limits
        try:
            return solve_trim(
                self.parameters,
                req.airspeed,
                altitude=req.altitude,
                elevator_limit=lim.elevon_max,
                throttle_range=(lim.throttle_min, lim.throttle_max),
            )
        except TrimError as exc:
            raise ConfigError("trim.airspeed", req.airspeed, f"{exc} ({self.source})") from exc

    def stability_derivatives(self, trim: Trim | None = None) -> StabilityDerivatives:
        self._require_physical("stability derivatives")
        return stability_derivatives(self.parameters, trim or self.trim())

    def continuous_matrices(self, trim: Trim | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (A, B) of eq. A-3 (template of eqs. A-1/A-2) at the trim."""
        derivs = self.stability_derivatives(trim)
        return linearise.continuous_matrices(derivs, dw_dq=self.options.dw_dq)

    def linear_model(self) -> LinearModel:
        """The discrete model x(j+1) = A x + B u + G w, z = H x + V (eq. A-3)."""
        if self.direct_model is not None:
            return self.direct_model
        trim = self.trim()
        a, b = self.continuous_matrices(trim)
        ad, bd = linearise.discretise(a, b, self.trim_request.dt)
        if not (np.all(np.isfinite(ad)) and np.all(np.isfinite(bd))):
            raise ConfigError(
                "airframe",
                self.source,
                f"the coefficients give a model that diverges beyond float range within "
                f"dt = {self.trim_request.dt} s (continuous A eigenvalues "
                f"{np.linalg.eigvals(a).real.max():.3g} 1/s)",
            )
        return LinearModel(
            A=ad,
            B=bd,
            G=self.G,
            H=self.H,
            Q=np.diag(np.square(list(self.process_noise_std.values()))),
            R=np.diag(np.square(list(self.sensor_noise_std.values()))),
            dt=self.trim_request.dt,
            measurement_names=self.measurement_names,
            trim=trim,
            name=self.name,
        )

    def _require_physical(self, what: str) -> None:
        if self.parameters is None:
            raise ValueError(f"airframe {self.name!r} gives a linear model directly: no {what}")


def bundled_airframe_path(name: str) -> Path:
    """Path of the bundled airframe file ``name`` (it may not exist)."""
    return _BUNDLED / f"{name}.toml"


def read_airframe_document(name_or_path: str | Path) -> tuple[str, dict[str, Any]]:
    """(source label, parsed TOML) of a bundled airframe name or an airframe .toml file."""
    source, text = _read(name_or_path)
    try:
        return source, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("airframe", source, f"is not valid TOML ({exc})") from exc


def airframe_from_document(doc: Mapping[str, Any], source: str) -> Airframe:
    """The :class:`Airframe` of a ``"physical"`` or ``"linear"`` airframe document.

    An ``"identified"`` document has no linear model of eq. A-3; it is refused here with a
    ConfigError (fdi_service.airframes.load_airframe reads it).
    """
    ctx = FileChecker(source)
    fmt = ctx.choice(doc, "format", ("physical", "linear", "identified"), "")
    if fmt == "identified":
        raise ConfigError(
            "airframe", source, "is an identified airframe: it has no linear model (eq. A-3)"
        )
    if fmt == "physical":
        return _load_physical(doc, ctx)
    return _load_linear(doc, ctx)


def load_model_airframe(name_or_path: str | Path = "zagi") -> Airframe:
    """A bundled or given ``"physical"`` or ``"linear"`` airframe file as an :class:`Airframe`."""
    source, doc = read_airframe_document(name_or_path)
    return airframe_from_document(doc, source)


def _read(name_or_path: str | Path) -> tuple[str, str]:
    text_name = str(name_or_path)
    is_path = isinstance(name_or_path, Path) or names_a_file(text_name)
    if not is_path:
        bundled = bundled_airframe_path(text_name)
        if not bundled.is_file():
            known = sorted(
                p.name.removesuffix(".toml") for p in _BUNDLED.iterdir() if p.name.endswith(".toml")
            )
            why = f"unknown bundled airframe; known: {', '.join(known)}"
            if Path(text_name).is_file():  # a file whose name has no .toml: said how to give it
                why += f"; to read the file of that name give it as ./{text_name}"
            raise ConfigError("airframe", text_name, why)
        return f"bundled:{text_name}.toml", bundled.read_text()
    path = Path(name_or_path)
    try:
        return str(path), path.read_text()
    except OSError as exc:
        raise ConfigError("airframe", str(path), f"cannot be read ({exc.strerror})") from exc


def _load_physical(doc: Mapping[str, Any], ctx: FileChecker) -> Airframe:
    top = ("format", "name", "description", *_PHYSICAL_SECTIONS)
    top += ("options", "trim", "limits", "sensor_noise_std", "process_noise_std")
    top += ("matrices", "mavlink")
    ctx.keys(doc, "", top)
    values: dict[str, float] = {}
    standin: dict[str, float] = {}
    for section, keys in _PHYSICAL_SECTIONS.items():
        table = ctx.table(doc, section)
        ctx.keys(table, f"{section}.", keys)
        into = standin if section == "rudder_standin" else values
        for key in keys:
            big = _MAGNITUDE.get(key, _COEFFICIENT_MAX)
            lo = 0.0 if key in _POSITIVE else -big
            into[key] = ctx.number(
                table, key, f"{section}.", lo=lo, hi=big, open_lo=key in _POSITIVE
            )
    _check_physics(doc, values, ctx)

    opt_table = ctx.table(doc, "options")
    ctx.keys(opt_table, "options.", tuple(_OPTIONS))
    options = ModelOptions(
        **{k: ctx.choice(opt_table, k, v, "options.") for k, v in _OPTIONS.items()}
    )
    if options.elevator_drag == "zero":
        values["C_Dde"] = 0.0
    if options.rudder == "aerosonde_standin":
        values.update(standin)
    params = AircraftParameters(drag_model=options.drag_model, **values)

    trim_t = ctx.table(doc, "trim")
    ctx.keys(trim_t, "trim.", ("airspeed", "altitude", "dt"))
    trim_request = TrimRequest(
        airspeed=ctx.number(trim_t, "airspeed", "trim.", lo=0.0, hi=1e3, open_lo=True),
        altitude=ctx.number(trim_t, "altitude", "trim.", lo=-1e5, hi=1e5),
        dt=ctx.number(trim_t, "dt", "trim.", lo=0.0, hi=10.0, open_lo=True),
    )
    lim_t = ctx.table(doc, "limits")
    ctx.keys(lim_t, "limits.", ("elevon_max_deg", "throttle_min", "throttle_max"))
    t_min = ctx.number(lim_t, "throttle_min", "limits.", lo=0.0, hi=1.0)
    t_max = ctx.number(lim_t, "throttle_max", "limits.", lo=0.0, hi=1.0)
    if t_max <= t_min:
        raise ctx.error("limits.throttle_min, throttle_max", (t_min, t_max), "need min < max")
    limits = ControlLimits(
        elevon_max=math.radians(
            ctx.number(lim_t, "elevon_max_deg", "limits.", lo=0.0, hi=90.0, open_lo=True)
        ),
        throttle_min=t_min,
        throttle_max=t_max,
    )

    mat = ctx.table(doc, "matrices")
    ctx.keys(mat, "matrices.", ("G", "H", "measurement_names"))
    g_mat = _identity_or_matrix(ctx, mat["G"], "matrices.G", (9, 9))
    h_mat = _identity_or_matrix(ctx, mat["H"], "matrices.H", (None, 9))
    meas = ctx.names(mat["measurement_names"], "matrices.measurement_names", h_mat.shape[0])
    _check_full_rank(ctx, h_mat, "matrices.H")
    return Airframe(
        name=ctx.text(doc, "name", ""),
        description=ctx.text(doc, "description", ""),
        source=ctx.source,
        format="physical",
        mavlink=_mavlink(doc, ctx),
        sensor_noise_std=_stds(ctx, doc, "sensor_noise_std", meas),
        process_noise_std=_stds(ctx, doc, "process_noise_std", STATE_NAMES),
        measurement_names=meas,
        G=g_mat,
        H=h_mat,
        parameters=params,
        options=options,
        trim_request=trim_request,
        limits=limits,
    )


def _check_physics(doc: Mapping, values: dict[str, float], ctx: FileChecker) -> None:
    """Ranges that are not a plain sign: inertia positive definite, stall and polar sensible."""
    jx, jz, jxz = values["Jx"], values["Jz"], values["Jxz"]
    if jx * jz - jxz * jxz <= 0.0:
        raise ctx.error(
            "mass_properties.Jx, Jz, Jxz",
            (jx, jz, jxz),
            "must satisfy Jxz^2 < Jx Jz (positive definite inertia)",
        )
    if not 0.0 < values["e"] <= 1.0:
        raise ctx.error("drag_polar.e", values["e"], "must be in (0, 1]")
    if values["M"] <= 0.0:
        raise ctx.error("stall.M", values["M"], "must be > 0")
    if not 0.0 < values["alpha0"] < math.pi / 2:
        raise ctx.error("stall.alpha0", values["alpha0"], "must be in (0, pi/2) rad")
    if values["C_La"] <= 0.0:
        raise ctx.error("longitudinal.C_La", values["C_La"], "must be > 0 (lift must grow)")


def _identity_or_matrix(ctx: FileChecker, value: object, key: str, shape) -> np.ndarray:
    if value == "identity":
        return np.eye(9)
    if isinstance(value, str):
        raise ctx.error(key, value, "must be 'identity' or a list of rows")
    return ctx.matrix(value, key, shape)


def _check_full_rank(ctx: FileChecker, h: np.ndarray, key: str) -> None:
    rank = int(np.linalg.matrix_rank(h))
    if rank != min(h.shape):
        raise ctx.error(key, f"rank {rank}", f"must have full rank {min(h.shape)}")


def _stds(
    ctx: FileChecker, doc: Mapping, section: str, names: tuple[str, ...]
) -> Mapping[str, float]:
    table = ctx.table(doc, section)
    ctx.keys(table, f"{section}.", names)
    stds = {
        k: ctx.number(table, k, f"{section}.", lo=0.0, hi=_STD_MAX, open_lo=True) for k in names
    }
    return types.MappingProxyType(stds)


def _mavlink(doc: Mapping, ctx: FileChecker) -> MavlinkMapping:
    t = ctx.table(doc, "mavlink")
    pre = "mavlink."
    ctx.keys(t, pre, _MAVLINK_KEYS)
    servos = {k: ctx.integer(t, k, pre, 1, 16) for k in _MAVLINK_KEYS[:3]}
    rudder = t["rudder_servo"]
    rudder = None if rudder == "none" else ctx.integer(t, "rudder_servo", pre, 1, 16)
    used = [*servos.values(), *([rudder] if rudder else [])]
    if len(set(used)) != len(used):
        raise ctx.error(
            "mavlink.elevon_left_servo, elevon_right_servo, throttle_servo, rudder_servo",
            tuple(used),
            "servo numbers must be distinct",
        )
    pwm = {k: ctx.number(t, k, pre, lo=0.0, hi=3000.0) for k in _MAVLINK_KEYS[4:]}
    if not pwm["pwm_min_us"] < pwm["pwm_center_us"] < pwm["pwm_max_us"]:
        raise ctx.error(
            "mavlink.pwm_min_us, pwm_center_us, pwm_max_us",
            (pwm["pwm_min_us"], pwm["pwm_center_us"], pwm["pwm_max_us"]),
            "need pwm_min_us < pwm_center_us < pwm_max_us",
        )
    if pwm["throttle_pwm_max_us"] <= pwm["throttle_pwm_min_us"]:
        raise ctx.error(
            "mavlink.throttle_pwm_min_us, throttle_pwm_max_us",
            (pwm["throttle_pwm_min_us"], pwm["throttle_pwm_max_us"]),
            "need throttle_pwm_min_us < throttle_pwm_max_us",
        )
    for key in ("elevon_throw_us", "elevon_throw_deg"):
        if pwm[key] <= 0.0:
            raise ctx.error(pre + key, pwm[key], "must be > 0")
    return MavlinkMapping(
        **servos,
        rudder_servo=rudder,
        pwm_center_us=pwm["pwm_center_us"],
        pwm_per_rad=pwm["elevon_throw_us"] / math.radians(pwm["elevon_throw_deg"]),
        pwm_min_us=pwm["pwm_min_us"],
        pwm_max_us=pwm["pwm_max_us"],
        throttle_pwm_min_us=pwm["throttle_pwm_min_us"],
        throttle_pwm_max_us=pwm["throttle_pwm_max_us"],
    )


def _load_linear(doc: Mapping[str, Any], ctx: FileChecker) -> Airframe:
    ctx.keys(doc, "", ("format", "name", "model", "mavlink"), ("description", "trim"))
    m = ctx.table(doc, "model")
    names = ("state_names", "input_names", "measurement_names")
    ctx.keys(m, "model.", ("dt", "A", "B", "G", "H", "Q", "R"), names)
    a = ctx.matrix(m["A"], "model.A", (None, None))
    n = a.shape[0]
    if a.shape != (n, n):
        raise ctx.error("model.A", f"{a.shape[0]} x {a.shape[1]}", "must be square")
    states = f"A is {n} x {n}"
    b = ctx.matrix(m["B"], "model.B", (n, None), states)
    g = ctx.matrix(m["G"], "model.G", (n, None), states)
    h = ctx.matrix(m["H"], "model.H", (None, n), states)
    _check_full_rank(ctx, h, "model.H")
    q = _covariance(ctx, m["Q"], "model.Q", g.shape[1], f"G has {g.shape[1]} columns")
    r = _covariance(ctx, m["R"], "model.R", h.shape[0], f"H has {h.shape[0]} rows")
    dt = ctx.number(m, "dt", "model.", lo=0.0, open_lo=True)
    states = _names(ctx, m, "state_names", n, STATE_NAMES, "x")
    inputs = _names(ctx, m, "input_names", b.shape[1], INPUT_NAMES, "u")
    default_meas = states if np.array_equal(h, np.eye(n)) else ()
    meas = _names(ctx, m, "measurement_names", h.shape[0], default_meas, "z")
    trim = _direct_trim(doc, ctx)
    name = ctx.text(doc, "name", "")
    model = LinearModel(
        A=a,
        B=b,
        G=g,
        H=h,
        Q=q,
        R=r,
        dt=dt,
        state_names=states,
        input_names=inputs,
        measurement_names=meas,
        trim=trim,
        name=name,
    )
    w_names = states if g.shape[1] == n else tuple(f"w{i + 1}" for i in range(g.shape[1]))
    return Airframe(
        name=name,
        description=doc.get("description", ""),
        source=ctx.source,
        format="linear",
        mavlink=_mavlink(doc, ctx),
        sensor_noise_std=types.MappingProxyType(
            dict(zip(meas, map(float, np.sqrt(np.diag(r))), strict=True))
        ),
        process_noise_std=types.MappingProxyType(
            dict(zip(w_names, map(float, np.sqrt(np.diag(q))), strict=True))
        ),
        measurement_names=meas,
        G=g,
        H=h,
        direct_model=model,
    )


def _covariance(ctx: FileChecker, value: object, key: str, size: int, why: str) -> np.ndarray:
    mat = ctx.matrix(value, key, (size, size), why)
    if not np.allclose(mat, mat.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(mat).max())):
        raise ctx.error(key, value, "must be symmetric")
    if np.linalg.eigvalsh(mat).min() <= 0.0:
        raise ctx.error(key, value, "must be positive definite")
    return mat


def _names(ctx, table, key, count, default, prefix) -> tuple[str, ...]:
    if key in table:
        return ctx.names(table[key], f"model.{key}", count)
    if len(default) == count:
        return tuple(default)
    return tuple(f"{prefix}{i + 1}" for i in range(count))


def _direct_trim(doc: Mapping, ctx: FileChecker) -> Trim:
    if "trim" not in doc:
        return Trim()
    t = ctx.table(doc, "trim")
    fields = tuple(Trim.__dataclass_fields__)
    ctx.keys(t, "trim.", (), fields)
    values = {k: ctx.number(t, k, "trim.") for k in t}
    return replace(Trim(), **values)
