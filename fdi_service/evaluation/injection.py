"""Sensor faults injected into real flights: does the response test find and name them?

The ALFA flights hold actuator failures only. To measure the identified monitor on sensor
faults of the real aircraft, a bias is added to one measured signal (a gyro, an attitude
angle) half-way through each flight's nominal part, and the flight is run through the
command-path detector of an airframe identified without it (leave-one-out, as ``score``), as
the monitor does: the first alarm or finding is "detected", the first named finding
"isolated". A sensor fault is found when it is detected within the window and named as that
sensor. The flight before the injection is also the false-alarm check.

    python -m fdi_service.evaluation.injection DIR --servos MAP [--bias p=0.05,...] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.estimation.command_path import CommandPathDetector, CommandPathModel
from fdi_service.identification.command_path import FlightArrays, in_modes

#: Biases injected by default: about 3 deg/s on a gyro, 3 deg on an attitude angle.
DEFAULT_BIASES = {"p": 0.05, "q": 0.05, "r": 0.05, "roll": 0.05, "pitch": 0.05}


def inject(flight: FlightArrays, signal: str, bias: float, onset_s: float) -> FlightArrays:
    """The flight with ``bias`` added to ``signal`` from ``onset_s`` on."""
    values = flight.signals[signal] + np.where(flight.time_s >= onset_s, bias, 0.0)
    return replace(flight, signals={**flight.signals, signal: values})


def first_events(model: CommandPathModel, flight: FlightArrays) -> dict[str, Any]:
    """Time of the first detection and the first isolation (class, name) over the used steps."""
    detector = CommandPathDetector(model)
    detected = isolated = None
    for k in np.flatnonzero(flight.use):
        signals = {name: float(values[k]) for name, values in flight.signals.items()}
        outputs = {name: float(values[k]) for name, values in flight.outputs.items()}
        fresh = {name: bool(values[k]) for name, values in flight.fresh.items()}
        step = detector.step(signals, outputs, fresh)
        if detected is None and (step.alarm is not None or step.findings):
            detected = float(flight.time_s[k])
        if step.findings:
            finding = step.findings[0]
            isolated = (float(flight.time_s[k]), finding.fault_class, finding.channel)
            break
    return {"detected_s": detected, "isolated": isolated}


def score_injection(
    model: CommandPathModel,
    flight: FlightArrays,
    signal: str,
    bias: float,
    window_s: float,
) -> dict[str, Any]:
    """One flight, one sensor: the bias from the middle of the nominal part on."""
    flight = flight.select(in_modes(flight, model.modes))
    used = flight.time_s[flight.use]
    if len(used) < 2:
        return {"log": flight.name, "signal": signal, "skipped": "no nominal flight in a mode"}
    onset = float(used[0] + (used[-1] - used[0]) / 2.0)
    events = first_events(model, inject(flight, signal, bias, onset))
    detected, isolated = events["detected_s"], events["isolated"]
    early = detected is not None and detected < onset
    delay = None if detected is None or early else round(detected - onset, 2)
    named = isolated is not None and isolated[1:] == ("sensor", signal) and not early
    return {
        "log": flight.name,
        "signal": signal,
        "bias": bias,
        "onset_s": round(onset, 1),
        "false_alarm": early,
        "delay_s": delay,
        "detected_in_window": delay is not None and delay <= window_s,
        "isolated_as": None if isolated is None else f"{isolated[1]} {isolated[2]}",
        "named_right": named,
    }


def summarise(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per signal: found within the window, named right, mean delay; and false alarms."""
    out: dict[str, Any] = {}
    for signal in dict.fromkeys(r["signal"] for r in rows):
        mine = [r for r in rows if r["signal"] == signal and "skipped" not in r]
        delays = [r["delay_s"] for r in mine if r["detected_in_window"]]
        out[signal] = {
            "flights": len(mine),
            "detected": sum(r["detected_in_window"] for r in mine),
            "named_right": sum(r["named_right"] and r["detected_in_window"] for r in mine),
            "mean_delay_s": round(float(np.mean(delays)), 2) if delays else None,
            "false_alarms": sum(r["false_alarm"] for r in mine),
        }
    return out


def parse_biases(text: str | None) -> dict[str, float]:
    if not text:
        return dict(DEFAULT_BIASES)
    biases = {}
    for item in text.split(","):
        name, eq, value = item.partition("=")
        try:
            biases[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--bias {item!r}: expected SIGNAL=VALUE (rad/s or rad)") from None
        if not eq or not math.isfinite(biases[name.strip()]):
            raise ValueError(f"--bias {item!r}: expected SIGNAL=VALUE (rad/s or rad)")
    return biases


def main(argv: Sequence[str] | None = None) -> int:
    from fdi_service.evaluation.scoring import TruthError, scored_flights
    from fdi_service.identification.identify import IdentifyOptions, in_flight
    from fdi_service.identification.leave_one_out import airframes_without_each, nominal_parts
    from fdi_service.identification.servo_map import parse_servo_map

    parser = argparse.ArgumentParser(prog="python -m fdi_service.evaluation.injection")
    parser.add_argument("dir", type=Path, help="folder of logs with .truth.json files")
    parser.add_argument("--servos", help="servo map when the logs carry none")
    parser.add_argument("--bias", help="SIGNAL=VALUE,... (default: 0.05 on p, q, r, roll, pitch)")
    parser.add_argument("--window", type=float, default=5.0, help="detection window, s")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        biases = parse_biases(args.bias)
    except ValueError as exc:
        print(f"injection: {exc}", file=sys.stderr)
        return 2
    try:
        flights = scored_flights(args.dir)
    except TruthError as exc:
        print(f"injection: {exc}", file=sys.stderr)
        return 2
    options = IdentifyOptions()
    servo_map = parse_servo_map(args.servos) if args.servos else None
    inputs = nominal_parts(flights, servo_map, options.dt)
    airframes = airframes_without_each(inputs, options)
    rows = []
    for airframe, flight in zip(airframes, inputs.flights, strict=True):
        nominal = flight.select(in_flight(flight, options))
        for signal, bias in biases.items():
            rows.append(score_injection(airframe.command_path, nominal, signal, bias, args.window))
    summary = summarise(rows)
    if args.json:
        print(json.dumps({"flights": rows, "summary": summary}, indent=1))
        return 0
    for signal, s in summary.items():
        print(
            f"{signal:8s} bias {biases[signal]:g}: detected within {args.window:g} s "
            f"{s['detected']}/{s['flights']}, named right {s['named_right']}, mean delay "
            f"{s['mean_delay_s']} s, false alarms before the injection {s['false_alarms']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
