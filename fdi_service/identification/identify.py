"""``identify``: nominal flight logs in, an identified airframe document and a fit report out.

The steps: read each log on the grid; decide the servo map (flag, else the log's
SERVOn_FUNCTION parameters); keep the in-flight steps inside the asked segments; fit each
command-path channel (fdi_service.identification.command_path); report held-out prediction
errors (fit on the first part of each segment, scored on the last part); refit on all of it;
calibrate the thresholds on all of it, each test for its share of a stated false-alarm rate
per flight hour (fdi_service.identification.thresholds), and report how near the data held
out came to the thresholds calibrated without it. Bad input raises :class:`IdentifyError`
with one line that names what is missing, before anything is written.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.estimation.command_path import REGRESSORS, CommandPathModel, needed_signals
from fdi_service.estimation.redundancy import UNIT_SIGNALS
from fdi_service.identification.command_path import (
    RESIDUAL_TEST_MAX_RATIO,
    RESPONSE_HELD_OUT_MAX_RATIO,
    FlightArrays,
    calibrate,
    envelope,
    expected_false_alarms,
    fit_channel,
    fit_pairs,
    heldout_approach,
    in_modes,
    pair_label,
    regressor_matrix,
    servo_rate,
)
from fdi_service.identification.fit_report import HORIZON, fit_report
from fdi_service.identification.logs import LogContents, LogError, flight_arrays, read_log
from fdi_service.identification.redundancy import (
    MIN_PAIR_FLIGHTS,
    REPORTED_SIGNALS,
    fit_redundancy,
)
from fdi_service.identification.response import fit_response
from fdi_service.identification.servo_map import (
    ServoMap,
    ServoMapError,
    contradictions,
    servo_map_from_parameters,
    servo_map_from_px4_parameters,
)
from fdi_service.identification.signals import DEFAULT_SIGNALS, IN_FLIGHT_SPEED, SERVO_MESSAGES
from fdi_service.identification.thresholds import SHAPE_SE_MARGIN
from fdi_service.logs.px4_outputs import output_names

LOGGED_UNITS = {**UNIT_SIGNALS, **REPORTED_SIGNALS}  # the units read beside the grid's signals

ALL_SERVOS = tuple(range(1, 17))


class IdentifyError(ValueError):
    """Input that cannot be identified from; the message is one line naming what is wrong."""


@dataclass(frozen=True)
class IdentifyOptions:
    dt: float = 0.1
    false_alarms_per_hour: float = 0.1  # expected, all tests together (see calibrate)
    block_s: float = 20.0  # s per block of the extreme-value fit of the nominal statistics
    min_flight_s: float = 60.0  # in-flight data needed in all
    min_groundspeed: float = IN_FLIGHT_SPEED  # m/s: below this the aircraft is on the ground
    holdout_fraction: float = 0.2  # last part of each segment, for the fit report
    window: int = 3
    frozen_samples: int = 3
    startup_s: float = 10.0  # s of complete signals (and one mode) before the tests are armed
    min_mode_s: float = 10.0  # a mode counts as flown (and monitored) from this much data
    response_window: int = 20  # steps of the response test's innovation mean (2 s at 0.1 s)
    isolation_steps: int = 50  # steps the response test's GLR looks back over (5 s at 0.1 s)
    min_pair_flights: int = MIN_PAIR_FLIGHTS  # a redundant pair is tested from this many
    min_state_flights: int = 3  # a response state is tested when measured on this many
    shape_margin: float = SHAPE_SE_MARGIN  # standard errors added to each tail's fitted shape
    advised_flights: int = 7  # fewer: the fit report warns (see _few_flights)

    @classmethod
    def from_config(cls, section: dict[str, Any] | None) -> IdentifyOptions:
        from fdi_service.config import section_to_dataclass

        return section_to_dataclass(cls, dict(section or {}), "identify")

    def validate(self) -> None:
        """The ranges the fit can use (ConfigError naming the key): checked on [identify]."""
        from fdi_service.config import ConfigError

        rules = {
            "dt": (self.dt > 0, "must be > 0 s"),
            "false_alarms_per_hour": (self.false_alarms_per_hour > 0, "must be > 0"),
            "block_s": (self.block_s >= self.dt, f"must be >= dt ({self.dt:g} s)"),
            "min_flight_s": (self.min_flight_s >= 0, "must be >= 0 s"),
            "min_groundspeed": (self.min_groundspeed >= 0, "must be >= 0 m/s"),
            "holdout_fraction": (0 < self.holdout_fraction < 1, "must be strictly between 0 and 1"),
            "startup_s": (self.startup_s >= 0, "must be >= 0 s"),
            "min_mode_s": (self.min_mode_s >= 0, "must be >= 0 s"),
            "advised_flights": (self.advised_flights >= 0, "must be >= 0 (0: never warn)"),
            "shape_margin": (self.shape_margin >= 0, "must be >= 0 (0: the fitted shape)"),
        }
        for key in ("window", "frozen_samples", "response_window", "isolation_steps",
                    "min_pair_flights", "min_state_flights"):  # fmt: skip
            rules[key] = (getattr(self, key) >= 1, "must be a whole number >= 1")
        for key, (ok, allowed) in rules.items():
            if not ok:  # NaN fails every comparison, so it is refused too
                raise ConfigError(f"identify.{key}", getattr(self, key), allowed)


@dataclass(frozen=True)
class LogSpec:
    path: Path
    segments: tuple[tuple[float, float], ...] = ()  # seconds from the log's first frame

    @property
    def label(self) -> str:
        spans = ",".join(f"{a:g}-{b:g}" for a, b in self.segments)
        return f"{self.path.name}:{spans}" if spans else self.path.name


def parse_log_spec(text: str) -> LogSpec:
    """``LOG`` or ``LOG:START-END[,START-END...]`` (seconds from the log's first frame)."""
    path_text, colon, spans = text.rpartition(":")
    if not colon or not spans or (not spans[0].isdigit() and spans[0] != "."):
        return LogSpec(Path(text))
    segments = []
    for span in spans.split(","):
        start, dash, end = span.partition("-")
        try:
            a, b = float(start), float(end)
        except ValueError:
            raise IdentifyError(f"segment {span!r} of {text!r} must be START-END in s") from None
        if not dash or not 0 <= a < b:
            raise IdentifyError(f"segment {span!r} of {text!r} needs 0 <= START < END")
        segments.append((a, b))
    return LogSpec(Path(path_text), tuple(segments))


@dataclass
class Inputs:
    """The logs read and cut to their nominal in-flight parts."""

    flights: list[FlightArrays]
    servo_map: ServoMap
    sources: list[dict[str, Any]]


def read_inputs(specs: Sequence[LogSpec], servo_map: ServoMap | None, dt: float) -> Inputs:
    contents = []
    for spec in specs:
        try:
            contents.append(read_log(spec.path, DEFAULT_SIGNALS, ALL_SERVOS, dt, LOGGED_UNITS))
        except LogError as exc:
            raise IdentifyError(str(exc)) from exc
    if servo_map is None:
        servo_map = _map_from_logs(contents)
    _check_map(contents, servo_map)
    flights, sources = [], []
    for spec, content in zip(specs, contents, strict=True):
        _check_content(content, servo_map)
        flight = flight_arrays(content, servo_map, spec.label)
        flights.append(flight.select(_segment_mask(spec, flight, content)))
        sources.append(
            {
                "log": spec.path.name,
                "sha256": content.sha256,
                "segments": [list(s) for s in spec.segments] or "whole",
                "duration_s": round(content.duration_s, 3),
            }
        )
    return Inputs(flights, servo_map, sources)


def _map_from_logs(contents: Sequence[LogContents]) -> ServoMap:
    readers = (("SERVOn_FUNCTION", servo_map_from_parameters),
               ("PWM_MAIN_FUNCn", servo_map_from_px4_parameters))  # fmt: skip
    for content in contents:
        for names, reader in readers:
            try:
                found = reader(content.parameters)
            except ServoMapError as exc:
                raise IdentifyError(f"{content.path.name}: {names} parameters: {exc}") from exc
            if found is not None:
                return found
    from fdi_service.ingest.readers import log_kind

    px4 = [c for c in contents if log_kind(c.path) == "ulog"]
    # e.g. "this PX4 names its outputs in the mixer of airframe SYS_AUTOSTART=13014"
    why = f" ({output_names(px4[0].parameters)[1].rpartition(': ')[2]})" if px4 else ""
    raise IdentifyError(
        f"no SERVOn_FUNCTION (ArduPilot) or PWM_MAIN_FUNCn (PX4) parameters in the logs{why}: "
        "give the servo map with --servos "
        "(e.g. 2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right)"
    )


def _check_map(contents: Sequence[LogContents], servo_map: ServoMap) -> None:
    """Refuse a map that a log's own output parameters (SERVOn_FUNCTION, PWM_MAIN_FUNCn)
    contradict: a log of another aircraft, or outputs given wrong, would be fitted as this
    aircraft's parts."""
    given = "--servos" if servo_map.source == "flag" else "the first log's map"
    for content in contents:
        found = contradictions(servo_map, content.parameters)
        if found:
            raise IdentifyError(
                f"{content.path.name}: its output parameters contradict {given} "
                f"({'; '.join(found)}): is it a log of this aircraft, and are its outputs "
                "given right?"
            )


def _check_content(content: LogContents, servo_map: ServoMap) -> None:
    name = content.path.name
    if not content.steps:
        raise IdentifyError(
            f"{name}: none of the messages identify reads (ATTITUDE, SERVO_OUTPUT_RAW, "
            "NAV_CONTROLLER_OUTPUT, their DataFlash names or PX4 ULog topics)"
        )
    if not content.servos_seen:
        raise IdentifyError(f"{name}: no servo outputs ({' or '.join(SERVO_MESSAGES)})")
    values = np.vstack([s.values for s in content.steps])
    column = {n: i for i, n in enumerate(content.names)}
    for servo in servo_map.servos:
        if not np.isfinite(values[:, column[f"servo{servo}"]]).any():
            raise IdentifyError(f"{name}: servo {servo} ({servo_map.outputs[servo]}) never set")
    for signal in (*needed_signals(REGRESSORS), "airspeed"):
        if not np.isfinite(values[:, column[signal]]).any():
            where = " or ".join(DEFAULT_SIGNALS[signal])
            raise IdentifyError(f"{name}: no {signal} ({where})")


def _segment_mask(spec: LogSpec, flight: FlightArrays, content: LogContents) -> np.ndarray:
    if not spec.segments:
        return np.ones(len(flight.time_s), dtype=bool)
    mask = np.zeros(len(flight.time_s), dtype=bool)
    for start, end in spec.segments:
        if end > content.duration_s + 1e-6:
            raise IdentifyError(
                f"{spec.path.name}: segment {start:g}-{end:g} s ends after the log "
                f"({content.duration_s:.1f} s)"
            )
        mask |= (flight.time_s >= start) & (flight.time_s < end)
    return mask


def in_flight(flight: FlightArrays, options: IdentifyOptions) -> np.ndarray:
    speed = flight.signals["groundspeed"]
    airspeed = flight.signals["airspeed"]
    return (np.nan_to_num(speed) >= options.min_groundspeed) | (
        np.nan_to_num(airspeed) >= options.min_groundspeed
    )


def flown_modes(flights: Sequence[FlightArrays], options: IdentifyOptions) -> tuple[int, ...]:
    counts: dict[int, int] = {}
    for flight in flights:
        mode = flight.signals["mode"][flight.use]
        for value in mode[np.isfinite(mode)].astype(int):
            counts[int(value)] = counts.get(int(value), 0) + 1
    need = options.min_mode_s / options.dt
    return tuple(sorted(m for m, n in counts.items() if n >= need))


def identify(
    inputs: Inputs, options: IdentifyOptions, name: str = "identified", held_out: bool = False
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The airframe document and the fit report from nominal flights already read (with
    ``held_out`` the report gives each redundant pair's closest approach on a flight whose
    threshold was set without it: a fold's own report, never read, goes without)."""
    from fdi_service.identification.airframe_file import airframe_document

    flights, flown_s, modes = _flown(inputs.flights, options)
    model, report = _command_path(flights, inputs.servo_map.channels, options, modes)
    provenance = {
        "created": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "tool": "fdi-service identify",
        "servo_map_source": inputs.servo_map.source,
        "flight_s": round(flown_s, 1),
        "logs": inputs.sources,
    }
    fit = {
        name: {k: v for k, v in f.items() if isinstance(v, int | float | str)}
        for name, f in [
            *report["channels"].items(),
            *((f"response_{s}", f) for s, f in report["response"].items()),
        ]
    }
    redundancy, report["redundancy"] = fit_redundancy(
        flights, options.dt, held_out=held_out, min_flights=options.min_pair_flights,
        shape_margin=options.shape_margin,
    )  # fmt: skip
    if len(flights) < options.advised_flights:
        report["warnings"].append(_few_flights(len(flights), options.advised_flights))
    doc = airframe_document(
        name=name,
        description=f"identified by fdi-service identify from {len(flights)} log(s)",
        servo_map=inputs.servo_map,
        signals={k: v for k, v in DEFAULT_SIGNALS.items()},
        model=model,
        provenance=provenance,
        fit=fit,
        redundancy=redundancy,
    )
    return doc, report


def _flown(
    flights: Sequence[FlightArrays], options: IdentifyOptions
) -> tuple[list[FlightArrays], float, tuple[int, ...]]:
    """The flights' steps in flight and in the modes flown long enough, the seconds in flight,
    and those modes; IdentifyError when there is too little flight to identify."""
    flights = [f.select(in_flight(f, options)) for f in flights]
    flown_s = sum(int(f.use.sum()) for f in flights) * options.dt
    if flown_s == 0:
        raise IdentifyError(
            "the logs hold no flight: on the ground only "
            f"(ground and air speed < {options.min_groundspeed:g} m/s)"
        )
    if flown_s < options.min_flight_s:
        raise IdentifyError(
            f"only {flown_s:.0f} s of flight in the logs; need {options.min_flight_s:.0f} s"
        )
    modes = flown_modes(flights, options)
    return [f.select(in_modes(f, modes)) for f in flights], flown_s, modes


def _command_path(
    flights: list[FlightArrays],
    channels: Sequence[str],
    options: IdentifyOptions,
    modes: tuple[int, ...],
) -> tuple[CommandPathModel, dict[str, Any]]:
    """The command path and response model, fitted and calibrated, and its fit report: fitted
    on each flight's first part and judged on the rest (the report's held-out figures and the
    response tests that do not generalise), then fitted and calibrated on all of it."""
    train, held = zip(*(_split(f, options.holdout_fraction) for f in flights), strict=True)
    holdout_model, _ = _fit(list(train), channels, options, modes)
    model, measured = _fit(flights, channels, options, modes)
    report = fit_report(holdout_model, model, list(held), flights, options)
    for state, figures in report["response"].items():  # the flights each state was fitted on
        figures["flights"] = measured.get(state, {}).get("flights")
    multi_step = {c: f[f"heldout_{HORIZON}_step_rms_us"] for c, f in report["channels"].items()}
    approach = heldout_approach(
        holdout_model, train, held, options.false_alarms_per_hour, multi_step, options.block_s,
        options.shape_margin,
    )  # fmt: skip
    model, peaks = calibrate(
        model, flights, options.false_alarms_per_hour, multi_step, options.block_s,
        options.shape_margin,
    )  # fmt: skip
    model = _response_off_where_it_does_not_generalise(model, approach["response"], report)
    model = _response_off_on_few_flights(model, report, options.min_state_flights)
    total, unclaimed = expected_false_alarms(peaks)
    report["servo_rate_hz"] = _round(model.servo_rate_hz)  # what the tests' sample counts hold at
    report["false_alarms"] = {
        "asked_per_hour": options.false_alarms_per_hour,
        "expected_per_hour": round(total, 4),
        "tests_without_a_tail": unclaimed,
        "block_s": options.block_s,
        "shape_margin": options.shape_margin,
    }
    _report_channels(report, model, peaks, approach)
    for i, state in enumerate(model.response.states):
        figures = report["response"][state]
        figures.update(peaks.get(f"response:{state}", {}))
        threshold = float(model.response.thresholds[i])
        figures["threshold"] = round(threshold, 2) if math.isfinite(threshold) else None
    report["pairs"] = [
        {
            "first": pair.first,
            "second": pair.second,
            "gain": round(pair.gain, 4),
            "offset_us": round(pair.offset, 2),
            "sigma_us": round(pair.sigma, 2),
            "threshold": round(pair.threshold, 2),
            "heldout_peak_over_threshold": _round(approach["pair"][j]),
            **peaks[pair_label(pair)],
        }
        for j, pair in enumerate(model.pairs)
    ]
    return model, report


def _report_channels(
    report: dict[str, Any],
    model: CommandPathModel,
    peaks: dict[str, dict[str, Any]],
    approach: dict[str, np.ndarray],
) -> None:
    """Each channel's calibration in the report: its nominal peaks and rates, its thresholds
    and its held-out approach per test (and a warning where only the frozen test runs)."""
    for i, channel in enumerate(model.channels):
        figures = report["channels"][channel.name]
        figures.update(peaks[channel.name])
        figures["heldout_peak_over_threshold"] = _round(approach["residual"][i])
        figures["heldout_frozen_peak_over_threshold"] = _round(approach["frozen"][i])
        if channel.direction == "both":
            held = channel.held_samples
            figures["held_samples"] = held if held < math.inf else None
            figures["heldout_held_peak_over_threshold"] = _round(approach["held"][i])
        finite = math.isfinite(channel.threshold)
        figures["threshold"] = channel.threshold if finite else None
        figures["frozen_threshold_sigma"] = channel.frozen_threshold
        if math.isinf(channel.threshold):
            report["warnings"].append(
                f"{channel.name}: held-out {HORIZON}-step error is over "
                f"{RESIDUAL_TEST_MAX_RATIO:g} x sqrt(2) sigma: only the frozen-output test runs"
            )


def _few_flights(flights: int, advised: int) -> str:
    """The warning for an airframe identified on fewer flights than ``advised``: what such
    airframes did on flights they had not seen, measured on ALFA's Carbon Z with `score
    --leave-out` (docs/identification.md, Fewer flights)."""
    return (
        f"identified on {flights} flight(s), fewer than {advised}: on ALFA's Carbon Z, airframes "
        "from 3 flights raised false alarms on 24 of 140 flights they had not seen, from 5 on 3 of "
        "120, from 7 on none of 100; identify on more flights before trusting its alarms"
    )


def _round(value: float) -> float | None:
    return round(float(value), 3) if np.isfinite(value) else None


def _response_off_where_it_does_not_generalise(
    model: CommandPathModel, ratio: np.ndarray, report: dict[str, Any]
) -> CommandPathModel:
    """The response tests whose held-out data came within RESPONSE_HELD_OUT_MAX_RATIO of the
    threshold calibrated without it, off (with a warning): the response model does not
    generalise from these logs, and the next flight would raise false alarms."""
    for i, state in enumerate(model.response.states):
        report["response"][state]["heldout_peak_over_threshold"] = _round(ratio[i])

    def why(i: int, state: str) -> str | None:
        if not ratio[i] > RESPONSE_HELD_OUT_MAX_RATIO:
            return None
        return (
            f"held-out data reached {ratio[i]:.2f} of its threshold (over "
            f"{RESPONSE_HELD_OUT_MAX_RATIO:g}): the model does not generalise from these logs"
        )

    return _response_off(model, report, why)


def _response_off_on_few_flights(
    model: CommandPathModel, report: dict[str, Any], min_flights: int
) -> CommandPathModel:
    """The response tests of states measured on fewer than ``min_flights`` flights, off (with a
    warning): as a redundant pair's spread, a response fitted on one or two flights does not
    carry to the next. On ALFA, identified on 9 flights of which 2 had a working pitot (the
    others read 0, no airspeed), the airspeed response test raised false alarms on 4 of the
    July flights held out (2.1 thresholds at most)."""

    def why(i: int, state: str) -> str | None:
        flights = report["response"][state].get("flights")
        if flights is None or flights >= min_flights:
            return None
        return (
            f"measured on {flights} flight(s), {min_flights} wanted: a fit from fewer does not "
            "carry to the next flight"
        )

    return _response_off(model, report, why)


def _response_off(
    model: CommandPathModel, report: dict[str, Any], why: Callable[[int, str], str | None]
) -> CommandPathModel:
    """Each response test still on that ``why(i, state)`` gives a reason for, off, with the
    warning "response STATE: REASON, so its test is off"."""
    response = model.response
    thresholds = response.thresholds.copy()
    for i, state in enumerate(response.states):
        reason = why(i, state) if math.isfinite(thresholds[i]) else None
        if reason:
            thresholds[i] = math.inf
            report["warnings"].append(f"response {state}: {reason}, so its test is off")
    return replace(model, response=response.with_thresholds(thresholds))


def _fit(
    flights: Sequence[FlightArrays],
    channels: Sequence[str],
    options: IdentifyOptions,
    modes: tuple[int, ...],
) -> tuple[CommandPathModel, dict[str, dict[str, float]]]:
    """The command path model, and the response fit's figures per state (``fit_response``)."""
    fitted = []
    for channel in channels:
        try:
            model, _ = fit_channel(flights, channel, REGRESSORS, options.dt)
        except ValueError as exc:
            raise IdentifyError(str(exc)) from exc
        fitted.append(model)
    try:
        response, figures = fit_response(
            flights, channels, options.dt, options.response_window, options.isolation_steps
        )
    except ValueError as exc:
        raise IdentifyError(str(exc)) from exc
    model = CommandPathModel(
        dt=options.dt,
        regressors=REGRESSORS,
        envelope=envelope(flights, REGRESSORS),
        channels=tuple(fitted),
        pairs=fit_pairs(flights, channels),
        modes=modes,
        window=options.window,
        frozen_samples=options.frozen_samples,
        startup_s=options.startup_s,
        response=response,
        servo_rate_hz=servo_rate(flights, channels, options.dt),
    )
    return model, figures


def _split(flight: FlightArrays, fraction: float) -> tuple[FlightArrays, FlightArrays]:
    """First (1 - fraction) of each contiguous run of used steps to fit, the rest to score."""
    use = flight.use
    train = np.zeros_like(use)
    edges = np.flatnonzero(np.diff(np.r_[0, use.astype(int), 0]))
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        cut = start + math.ceil((end - start) * (1 - fraction))
        train[start:cut] = True
    return replace(flight, use=train), replace(flight, use=use & ~train)


__all__ = [
    "IdentifyError",
    "IdentifyOptions",
    "Inputs",
    "LogSpec",
    "identify",
    "parse_log_spec",
    "read_inputs",
    "regressor_matrix",
]
