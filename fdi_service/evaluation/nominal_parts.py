"""The nominal, in-flight part of each flight with ground truth, for the studies of a pair's
relation (the baro's on the throttle, the pitot's slope against the airspeed triangle)."""

from __future__ import annotations

from collections.abc import Iterator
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
