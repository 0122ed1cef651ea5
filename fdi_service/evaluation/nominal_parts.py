"""The nominal, in-flight part of each flight with ground truth, for the studies of a pair's
relation (the baro's on the throttle, the pitot's slope against the airspeed triangle)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class NominalPart:
    log: str
    flight: Any  # identification.flight.FlightArrays on the identification grid
    flying: np.ndarray  # (steps,) bool: in flight by identify's rule
    nominal: np.ndarray  # (steps,) bool: in flight and before the failure (the whole, if none)
    onset_s: float | None  # the failure's onset, None for a no-failure flight
    dt: float  # the grid step (s)


def nominal_parts(folder: Path, servo_map: Any) -> Iterator[NominalPart]:
    """Each log of ``folder`` with a truth file beside it, read as ``identify`` reads it
    (its configured grid step and in-flight rule)."""
    from fdi_service.config import load_config
    from fdi_service.evaluation.scoring import find_flights
    from fdi_service.identification.identify import IdentifyOptions, LogSpec, in_flight, read_inputs

    options = IdentifyOptions.from_config(load_config().get("identify"))
    for path, truth in find_flights(folder):
        (flight,) = read_inputs([LogSpec(path)], servo_map, options.dt).flights
        onset = truth.get("failure_start_s")
        flying = in_flight(flight, options)
        nominal = flying & (flight.time_s < onset if onset else True)
        yield NominalPart(path.name, flight, flying, nominal, onset, options.dt)


def study_main(
    argv: list[str] | None,
    module: str,
    doc: str,
    measure: Callable[[Path, str, str | None], Any],
    as_json: Callable[[Any], Any],
    table: Callable[[Any], str],
) -> int:
    """The command line of a study of ``module`` (``python -m`` it): a folder of logs, the
    airframe whose pairs it reads, a servo map, and the figures as a table or as JSON; a
    folder or airframe it cannot read is said on one line, exit 2."""
    name = module.rsplit(".", 1)[-1]
    parser = argparse.ArgumentParser(prog=f"python -m {module}", description=doc.splitlines()[0])
    parser.add_argument("dir", type=Path, help="folder of logs with .truth.json beside")
    parser.add_argument("--airframe", default="carbonz", help="airframe name or file")
    parser.add_argument("--servos", help="servo map when not the airframe's")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    try:
        result = measure(args.dir, args.airframe, args.servos)
    except (OSError, ValueError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(as_json(result), indent=1) if args.json else table(result))
    return 0
