"""The identified airframe file: plain TOML with a schema version, read back strictly.

Written by ``fdi-service identify``; read by the monitor (``--airframe FILE|NAME``). It holds
what the monitor runs on (the grid, the signals, the servo map, the command-path model with its
thresholds) and where it came from (the logs with their SHA-256 and segments, the fit figures,
the date), so a reader can tell what was flown and how well the model fits.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fdi_service.config import ConfigError
from fdi_service.estimation.command_path import (
    ChannelModel,
    CommandPathModel,
    PairModel,
    needed_signals,
)
from fdi_service.estimation.redundancy import (
    DERIVED,
    QUIET_SHARE,
    RedundancyModel,
    RedundantPair,
    output_signal,
)
from fdi_service.estimation.response import ResponseModel, input_names
from fdi_service.identification.servo_map import ServoMap, ServoMapError, servo_map_from_table
from fdi_service.identification.signals import parse_source

FORMAT = "identified"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class IdentifiedAirframe:
    name: str
    description: str
    source: str
    servo_map: ServoMap
    signals: dict[str, tuple[str, ...]]
    command_path: CommandPathModel
    provenance: dict[str, Any]
    fit: dict[str, Any]

    format: str = FORMAT
    redundancy: RedundancyModel | None = None  # files without [redundancy]: no such tests


# ----------------------------------------------------------------------------- writing
def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        if math.isnan(value):
            return "nan"
        return repr(float(f"{value:.9g}"))
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(_value(v) for v in list(value)) + "]"
    if isinstance(value, np.generic):
        return _value(value.item())
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _key(key: str) -> str:
    bare = key.replace("_", "").replace("-", "").isalnum()
    return key if bare else _value(key)


def to_toml(doc: Mapping[str, Any], comment: str = "") -> str:
    """A small TOML writer for our files: scalars and arrays first, then tables in order."""
    lines = [f"# {line}" if line else "#" for line in comment.splitlines()]
    _emit(doc, [], lines)
    return "\n".join(lines).strip() + "\n"


def _emit(table: Mapping[str, Any], path: list[str], lines: list[str]) -> None:
    nested = {}
    for key, value in table.items():
        if (isinstance(value, Mapping) and not _inline(value)) or (
            isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value)
        ):
            nested[key] = value
        else:
            lines.append(f"{_key(key)} = {_value(value)}")
    for key, value in nested.items():
        full = ".".join(_key(k) for k in [*path, key])
        if isinstance(value, list):
            for item in value:
                lines += ["", f"[[{full}]]"]
                _emit(item, [*path, key], lines)
        else:
            lines += ["", f"[{full}]"]
            _emit(value, [*path, key], lines)


def _inline(value: Mapping[str, Any]) -> bool:
    return all(not isinstance(v, Mapping | list) for v in value.values()) and len(value) <= 3


def airframe_document(
    name: str,
    description: str,
    servo_map: ServoMap,
    signals: Mapping[str, tuple[str, ...]],
    model: CommandPathModel,
    provenance: Mapping[str, Any],
    fit: Mapping[str, Any],
    redundancy: RedundancyModel | None = None,
) -> dict[str, Any]:
    response = {} if model.response is None else {"response": _response_table(model.response)}
    if redundancy is not None:
        response["redundancy"] = redundancy_table(redundancy)
    return {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "name": name,
        "description": description,
        "provenance": dict(provenance),
        "servos": {**servo_map.as_table()},
        "signals": {k: list(v) for k, v in signals.items()},
        "command_path": {
            "dt": model.dt,
            "regressors": list(model.regressors),
            "modes": list(model.modes),
            "window": model.window,
            "frozen_samples": model.frozen_samples,
            "startup_s": model.startup_s,
            "delay_s": model.delay_s,
            "envelope": [list(pair) for pair in model.envelope],
            "channel": [
                {
                    "name": c.name,
                    "direction": c.direction,
                    "sigma_us": c.sigma,
                    "drift_us_per_sqrt_s": c.drift,
                    "threshold": c.threshold,
                    "frozen_threshold_sigma": c.frozen_threshold,
                    **({"floor_us": c.floor} if math.isfinite(c.floor) else {}),
                    **({"ceiling_us": c.ceiling} if math.isfinite(c.ceiling) else {}),
                    **(
                        {"frozen_allowance_sigma2": c.frozen_allowance}
                        if c.frozen_allowance
                        else {}
                    ),
                    **({"held_samples": c.held_samples} if c.direction == "both" else {}),
                    "theta": [float(v) for v in c.theta],
                }
                for c in model.channels
            ],
            "pair_samples": model.pair_samples,
            **(
                {"servo_rate_hz": model.servo_rate_hz} if math.isfinite(model.servo_rate_hz) else {}
            ),
            "pair": [
                {
                    "first": p.first,
                    "second": p.second,
                    "gain": p.gain,
                    "offset_us": p.offset,
                    "sigma_us": p.sigma,
                    "threshold": p.threshold,
                }
                for p in model.pairs
            ],
        },
        **response,
        "fit": dict(fit),
    }


_PAIR_KEYS = ("quantity", "first", "second", "first_signal", "second_signal", "scale", "offset",
              "lag", "sigma", "windows", "window_ratio", "threshold", "start_limit",
              "frozen_samples", "single", "min_second", "sample_on", "cross_signals",
              "cross", "cross_floors", "coupling_sd", "drift", "roughness", "quiet_limit",
              "smoothing")  # fmt: skip


def redundancy_table(model: RedundancyModel) -> dict[str, Any]:
    """The [redundancy] table: the redundant pairs, what the logs lacked, what disagreed."""
    return {
        "dt": model.dt,
        "rate_per_hour": model.rate_per_hour,
        "baseline_s": model.baseline_s,
        "coupling_s": model.coupling_s,
        "startup_steps": model.startup_steps,
        "clear_steps": model.clear_steps,
        "isolation_steps": model.isolation_steps,
        "missing": list(model.missing),
        "disagreements": list(model.disagreements),
        "signals": {k: list(v) for k, v in model.signals.items()},
        "pair": [
            {k: list(getattr(p, k)) if isinstance(getattr(p, k), tuple) else getattr(p, k)
             for k in _PAIR_KEYS}
            for p in model.pairs
        ],
    }  # fmt: skip


def _response_table(response: ResponseModel) -> dict[str, Any]:
    return {
        "states": list(response.states),
        "inputs": list(response.inputs),
        "dt": response.dt,
        "speed_ref": response.speed_ref,
        "window": response.window,
        "isolation_steps": response.isolation_steps,
        "thresholds": [float(v) for v in response.thresholds],
        "process_std": [float(v) for v in response.process_std],
        "noise_std": [float(v) for v in response.noise_std],
        "a": [[float(v) for v in row] for row in response.a],
        "b": [[float(v) for v in row] for row in response.b],
    }


# ----------------------------------------------------------------------------- reading
def _need(table: Mapping[str, Any], key: str, where: str, kind: type | tuple) -> Any:
    if key not in table:
        raise ConfigError(f"{where}{key}", None, "is missing")
    value = table[key]
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise ConfigError(f"{where}{key}", value, f"must be {getattr(kind, '__name__', kind)}")
    return value


def _number(table: Mapping[str, Any], key: str, where: str, positive: bool = False) -> float:
    value = float(_need(table, key, where, int | float))
    if math.isnan(value) or (positive and not value > 0):
        raise ConfigError(f"{where}{key}", value, "must be a positive number")
    return value


def _optional_number(
    table: Mapping[str, Any],
    key: str,
    where: str,
    default: float,
    valid: Callable[[float], bool],
    allowed: str,
) -> float:
    """An optional number (``default`` where a file written before has none); ConfigError with
    ``allowed`` where it is not a number (a bool is none) or not ``valid``."""
    value = table.get(key, default)
    numeric = isinstance(value, int | float) and not isinstance(value, bool)
    if not numeric or not valid(value):
        raise ConfigError(f"{where}{key}", value, allowed)
    return float(value)


def _signal_table(table: Mapping[str, Any], where: str) -> dict[str, tuple[str, ...]]:
    """A signals table, name -> its sources ("MSG.field*k"), each source checked here so that a
    bad one is named at load, not met in the first message the monitor reads."""
    signals = {}
    for name, sources in table.items():
        if not isinstance(sources, list) or not all(isinstance(s, str) for s in sources):
            allowed = "must be a list of 'MESSAGE.field' sources"
            raise ConfigError(f"{where}{name}", sources, allowed)
        for text in sources:
            try:
                parse_source(text)
            except ValueError as exc:
                raise ConfigError(f"{where}{name}", text, str(exc)) from exc
        signals[str(name)] = tuple(sources)
    return signals


def _known(key: str, names: set[str], signals: Mapping[str, Any]) -> None:
    """ConfigError where ``names`` holds a signal the file does not read: the test that uses it
    would see it absent on every step, and so never test."""
    unknown = sorted(names - set(signals))
    if unknown:
        raise ConfigError(key, unknown, f"no such signal (the file reads: {', '.join(signals)})")


def _envelope(cp: Mapping[str, Any], count: int) -> tuple[tuple[float, float], ...]:
    pairs = _need(cp, "envelope", "command_path.", list)
    if pairs and (len(pairs) != count or any(len(p) != 2 or not p[0] <= p[1] for p in pairs)):
        raise ConfigError(
            "command_path.envelope", len(pairs), f"needs {count} [low, high] pairs, low <= high"
        )
    return tuple((float(a), float(b)) for a, b in pairs)


def _pairs(cp: Mapping[str, Any], channels: set[str]) -> tuple[PairModel, ...]:
    """The optional [[command_path.pair]] tables (files without them: no pair test)."""
    pairs = []
    for i, table in enumerate(cp.get("pair", [])):
        where = f"command_path.pair[{i}]."
        first, second = _need(table, "first", where, str), _need(table, "second", where, str)
        for key, name in (("first", first), ("second", second)):
            if name not in channels:
                raise ConfigError(f"{where}{key}", name, "is not a command_path.channel")
        pairs.append(
            PairModel(
                first=first,
                second=second,
                gain=_number(table, "gain", where),
                offset=_number(table, "offset_us", where),
                sigma=_number(table, "sigma_us", where, positive=True),
                threshold=_number(table, "threshold", where, positive=True),
            )
        )
    return tuple(pairs)


def load_identified(doc: Mapping[str, Any], source: str) -> IdentifiedAirframe:
    """Check and load an identified airframe document; ConfigError names the bad key."""
    version = doc.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ConfigError(
            "schema_version",
            version,
            f"{source} is an identified airframe of schema {version}; this monitor reads "
            f"schema {SCHEMA_VERSION} (run fdi-service identify again)",
        )
    try:
        servo_map = servo_map_from_table(_need(doc, "servos", "", dict))
    except ServoMapError as exc:
        raise ConfigError("servos", doc.get("servos"), str(exc)) from exc
    signals = _signal_table(_need(doc, "signals", "", dict), "signals.")
    cp = _need(doc, "command_path", "", dict)
    regressors = tuple(str(r) for r in _need(cp, "regressors", "command_path.", list))
    _known("command_path.regressors", set(needed_signals(regressors)), signals)
    channels = []
    for i, ch in enumerate(_need(cp, "channel", "command_path.", list)):
        where = f"command_path.channel[{i}]."
        theta = np.asarray(_need(ch, "theta", where, list), dtype=float)
        if theta.shape != (len(regressors),):
            raise ConfigError(f"{where}theta", len(theta), f"needs {len(regressors)} values")
        direction = _need(ch, "direction", where, str)
        if direction not in ("both", "low"):
            raise ConfigError(f"{where}direction", direction, "must be 'both' or 'low'")
        channels.append(
            ChannelModel(
                name=_need(ch, "name", where, str),
                theta=theta,
                sigma=_number(ch, "sigma_us", where, positive=True),
                drift=_number(ch, "drift_us_per_sqrt_s", where, positive=True),
                direction=direction,
                threshold=_number(ch, "threshold", where, positive=True),
                frozen_threshold=_number(ch, "frozen_threshold_sigma", where, positive=True),
                floor=_number(ch, "floor_us", where) if "floor_us" in ch else math.nan,
                # a file written before the ceiling has none: full throttle counts as any value
                ceiling=_number(ch, "ceiling_us", where) if "ceiling_us" in ch else math.nan,
                # a file written before the allowance has none: every gap adds, as it did
                frozen_allowance=_optional_number(
                    ch, "frozen_allowance_sigma2", where, 0.0, lambda v: v >= 0, "must be >= 0"
                ),
                # a file written before the held test has none: not held-tested
                held_samples=_optional_number(
                    ch, "held_samples", where, math.inf, lambda v: v >= 1, "must be >= 1 sample"
                ),
            )
        )
    unknown = {c.name for c in channels} - set(servo_map.channels)
    if unknown:
        raise ConfigError("command_path.channel", sorted(unknown), "not in the [servos] map")
    model = CommandPathModel(
        dt=_number(cp, "dt", "command_path.", positive=True),
        regressors=regressors,
        channels=tuple(channels),
        modes=tuple(int(m) for m in cp.get("modes", [])),
        window=int(_number(cp, "window", "command_path.", positive=True)),
        frozen_samples=int(_number(cp, "frozen_samples", "command_path.", positive=True)),
        startup_s=_number(cp, "startup_s", "command_path."),
        delay_s=_number(cp, "delay_s", "command_path.", positive=True),
        envelope=_envelope(cp, len(regressors)),
        pairs=_pairs(cp, {c.name for c in channels}),
        pair_samples=int(_number(cp, "pair_samples", "command_path.", positive=True))
        if "pair_samples" in cp
        else 2,
        # a file written before the rate was recorded has none: the rate is not checked
        servo_rate_hz=_optional_number(
            cp, "servo_rate_hz", "command_path.", math.nan, lambda v: not v <= 0, "must be > 0"
        ),
    )
    if "response" in doc:  # files without it: the command path only
        response = _response(_need(doc, "response", "", dict), servo_map.channels)
        _known("response.states", set(response.states), signals)
        model = replace(model, response=response)
    redundancy = None
    if "redundancy" in doc:  # files without it: no redundancy tests
        redundancy = load_redundancy(_need(doc, "redundancy", "", dict))
        read = {**signals, **redundancy.signals, **DERIVED}  # the grid's, and what it gives
        read.update(dict.fromkeys(map(output_signal, servo_map.channels)))  # its outputs too
        for i, pair in enumerate(redundancy.pairs):
            used = {pair.first_signal, pair.second_signal, *pair.cross_signals}
            _known(f"redundancy.pair[{i}] signals", used, read)
    return IdentifiedAirframe(
        name=str(doc.get("name", "")),
        description=str(doc.get("description", "")),
        source=source,
        servo_map=servo_map,
        signals=signals,
        command_path=model,
        provenance=dict(doc.get("provenance", {})),
        fit=dict(doc.get("fit", {})),
        redundancy=redundancy,
    )


def load_redundancy(table: Mapping[str, Any]) -> RedundancyModel:
    """The [redundancy] table, checked; ConfigError names the bad key."""
    where = "redundancy."
    signals = _signal_table(_need(table, "signals", where, dict), f"{where}signals.")
    pairs = []
    for i, t in enumerate(table.get("pair", [])):
        at = f"redundancy.pair[{i}]."
        windows = tuple(int(w) for w in _need(t, "windows", at, list))
        ratios = tuple(float(r) for r in _need(t, "window_ratio", at, list))
        if not windows or len(ratios) != len(windows) or min(windows) < 1 or min(ratios) <= 0:
            raise ConfigError(
                f"{at}window_ratio",
                list(ratios),
                f"needs {len(windows)} positive numbers, one per window",
            )
        sample_on = _need(t, "sample_on", at, str)
        if sample_on not in ("both", "first", "second"):
            raise ConfigError(f"{at}sample_on", sample_on, "must be 'both', 'first' or 'second'")
        cross_signals = tuple(str(n) for n in t.get("cross_signals", []))
        cross = tuple(float(c) for c in t.get("cross", []))
        if len(cross) != len(cross_signals) or not all(map(math.isfinite, cross)):
            raise ConfigError(
                f"{at}cross",
                list(cross),
                f"needs one finite number per cross signal "
                f"({len(cross_signals)}: {list(cross_signals)})",
            )
        floors = tuple(float(f) for f in t.get("cross_floors", []))  # files without: none
        if (floors and len(floors) != len(cross)) or any(map(math.isnan, floors)):
            raise ConfigError(
                f"{at}cross_floors",
                list(floors),
                f"needs none or one number per cross signal (-inf: none; "
                f"{len(cross_signals)}: {list(cross_signals)})",
            )
        drift = _optional_number(t, "drift", at, 0.0, lambda v: 0 <= v < math.inf,
                                 "must be a number >= 0 (0: the step test)")  # fmt: skip
        roughness = t.get("roughness", False)  # files without it: no roughness test
        if not isinstance(roughness, bool):
            raise ConfigError(f"{at}roughness", roughness, "must be true or false")
        threshold = _number(t, "threshold", at, positive=True)
        # files without it: the limit the detector then used, a quarter of the threshold
        quiet_limit = _optional_number(t, "quiet_limit", at, QUIET_SHARE * threshold,
                                       lambda v: v > 0, "must be a number > 0")  # fmt: skip
        smoothing = _optional_number(
            t, "smoothing", at, 1.0, lambda v: 0 < v <= 1, "must be a number in (0, 1]"
        )  # files without it: as read
        pairs.append(
            RedundantPair(
                quantity=_need(t, "quantity", at, str),
                first=_need(t, "first", at, str),
                second=_need(t, "second", at, str),
                first_signal=_need(t, "first_signal", at, str),
                second_signal=_need(t, "second_signal", at, str),
                scale=_number(t, "scale", at),
                offset=_number(t, "offset", at),
                lag=int(_need(t, "lag", at, int)),
                sigma=_number(t, "sigma", at, positive=True),
                windows=windows,
                window_ratio=ratios,
                threshold=threshold,
                start_limit=_number(t, "start_limit", at, positive=True),
                frozen_samples=int(_need(t, "frozen_samples", at, int)),
                single=bool(_need(t, "single", at, bool)),
                min_second=_number(t, "min_second", at),
                sample_on=sample_on,
                cross_signals=cross_signals,
                cross=cross,
                cross_floors=floors,
                coupling_sd=float(t.get("coupling_sd", 0.0)),
                drift=drift,
                roughness=roughness,
                quiet_limit=quiet_limit,
                smoothing=smoothing,
            )
        )  # fmt: skip
    return RedundancyModel(
        dt=_number(table, "dt", where, positive=True),
        pairs=tuple(pairs),
        rate_per_hour=_number(table, "rate_per_hour", where, positive=True),
        baseline_s=_number(table, "baseline_s", where, positive=True),
        coupling_s=float(table.get("coupling_s", 600.0)),
        startup_steps=int(_number(table, "startup_steps", where, positive=True)),
        clear_steps=int(_number(table, "clear_steps", where, positive=True)),
        isolation_steps=int(_number(table, "isolation_steps", where, positive=True)),
        missing=tuple(str(m) for m in table.get("missing", [])),
        disagreements=tuple(str(m) for m in table.get("disagreements", [])),
        signals=signals,
    )


def _vector(table: Mapping[str, Any], key: str, size: int, positive: bool = False) -> np.ndarray:
    values = np.asarray(_need(table, key, "response.", list), dtype=float)
    if values.shape != (size,) or np.isnan(values).any() or (positive and not np.all(values > 0)):
        allowed = f"needs {size} {'positive ' if positive else ''}numbers"
        raise ConfigError(f"response.{key}", _need(table, key, "response.", list), allowed)
    return values


def _matrix(table: Mapping[str, Any], key: str, shape: tuple[int, int]) -> np.ndarray:
    value = _need(table, key, "response.", list)
    try:
        matrix = np.asarray(value, dtype=float)
    except ValueError:
        matrix = np.zeros(0)
    if matrix.shape != shape or not np.all(np.isfinite(matrix)):
        raise ConfigError(f"response.{key}", value, f"must be a {shape[0]} x {shape[1]} matrix")
    return matrix


def _response(table: Mapping[str, Any], channels: tuple[str, ...]) -> ResponseModel:
    """The optional [response] table: the aircraft's response model and its tests."""
    states = tuple(str(s) for s in _need(table, "states", "response.", list))
    names = tuple(str(s) for s in _need(table, "inputs", "response.", list))
    parts = tuple(name.split(":", 1)[1] for name in names if name.startswith("servo:"))
    if set(parts) != set(channels) or names != input_names(parts):
        allowed = f"must be {list(input_names(channels))} (the [servos] parts, in any order)"
        raise ConfigError("response.inputs", list(names), allowed)
    n, m = len(states), len(names)
    thresholds = _vector(table, "thresholds", n, positive=True)
    return ResponseModel(
        states=states,
        inputs=names,
        a=_matrix(table, "a", (n, n)),
        b=_matrix(table, "b", (n, m)),
        process_std=_vector(table, "process_std", n, positive=True),
        noise_std=_vector(table, "noise_std", n, positive=True),
        dt=_number(table, "dt", "response.", positive=True),
        speed_ref=_number(table, "speed_ref", "response.", positive=True),
        window=int(_number(table, "window", "response.", positive=True)),
        isolation_steps=int(_number(table, "isolation_steps", "response.", positive=True)),
        thresholds=thresholds,
    )
