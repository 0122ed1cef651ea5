"""Leave-one-out: each flight against an airframe identified without it, and how near that
flight's nominal part came to a threshold (its margin against a false alarm)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.estimation.command_path import CommandPathModel
from fdi_service.identification.airframe_file import IdentifiedAirframe, load_identified
from fdi_service.identification.command_path import (
    FlightArrays,
    in_modes,
    pair_label,
    run_detector,
)
from fdi_service.identification.identify import (
    IdentifyOptions,
    Inputs,
    LogSpec,
    identify,
    in_flight,
    read_inputs,
)
from fdi_service.identification.servo_map import ServoMap


def nominal_parts(
    flights: Sequence[tuple[Path, Mapping[str, Any]]], servo_map: ServoMap | None, dt: float
) -> Inputs:
    """The logs with ground truth, read to their nominal parts: flights without a failure
    whole, failure flights up to their onset (``failure_start_s``)."""
    specs = []
    for path, truth in flights:
        onset = truth.get("failure_start_s")
        specs.append(LogSpec(path, ((0.0, float(onset)),) if onset else ()))
    return read_inputs(specs, servo_map, dt)


def airframes_without_each(
    inputs: Inputs, options: IdentifyOptions, workers: int | None = None
) -> list[IdentifiedAirframe]:
    """Fold i: identified from every flight's nominal data but flight i's.

    The folds do not depend on each other, so they are identified in ``workers`` processes
    (default: one per core, never more than there are folds); each fold is the same identify
    on the same data whichever process runs it, so the airframes do not depend on ``workers``.
    The workers are spawned: a script that calls this with more than one needs the
    ``if __name__ == "__main__":`` guard (the commands have it).
    """
    return [airframe for airframe, _ in each_fold(inputs, options, None, workers)]


FoldTask = Callable[[int, IdentifiedAirframe, FlightArrays], Any]


def each_fold(
    inputs: Inputs, options: IdentifyOptions, task: FoldTask | None, workers: int | None = None
) -> list[tuple[IdentifiedAirframe, Any]]:
    """Each fold's airframe (as :func:`airframes_without_each`) and ``task(i, airframe,
    flight)`` on it (``flight``: the held-out flight's arrays; None without a task), run in the
    worker that identified the fold: what is done with a fold's airframe (scoring its held-out
    flight) then shares the cores with the identification instead of following it in one
    process. ``task`` must be picklable (a module-level function, or a ``functools.partial``
    of one), and so must its result."""
    jobs = [(inputs, i, options, task) for i in range(len(inputs.flights))]
    workers = min(len(jobs), os.cpu_count() or 1) if workers is None else workers
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if workers == 1 or len(jobs) < 2:
        done = [_fold(job) for job in jobs]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: the parent may hold threads (numba, a logger) a fork would copy
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            done = list(pool.map(_fold, jobs))
    return [
        (load_identified(doc, f"leave-one-out fold {i}"), result)
        for i, (doc, result) in enumerate(done)
    ]


def _fold(job: tuple[Inputs, int, IdentifyOptions, FoldTask | None]) -> tuple[dict, Any]:
    """One worker's task: fold i's airframe document, and the task's result on it."""
    inputs, i, options, task = job
    doc = _fold_document((inputs, i, options))
    if task is None:
        return doc, None
    airframe = load_identified(doc, f"leave-one-out fold {i}")
    return doc, task(i, airframe, inputs.flights[i])


def _fold_document(job: tuple[Inputs, int, IdentifyOptions]) -> dict[str, Any]:
    """The airframe document identified without flight i (one worker's task)."""
    inputs, i, options = job
    others = Inputs(
        [f for j, f in enumerate(inputs.flights) if j != i],
        inputs.servo_map,
        [s for j, s in enumerate(inputs.sources) if j != i],
    )
    doc, _ = identify(others, options, name=f"without-{inputs.flights[i].name}")
    return doc


def closest_approach(
    airframe: IdentifiedAirframe, flight: FlightArrays, options: IdentifyOptions
) -> dict[str, Any] | None:
    """The largest statistic / threshold of every test (the command path's and the redundant
    pairs') over the flight's nominal part, where the tests were calibrated (in flight, in the
    modes identified), with its test, part and time: 1.0 would have been a false alarm."""
    from fdi_service.identification import redundancy

    model = airframe.command_path
    flight = flight.select(in_flight(flight, options))
    flight = flight.select(in_modes(flight, model.modes))
    approaches = [_command_path_approach(model, flight)]
    if airframe.redundancy is not None:
        approaches.append(redundancy.closest_approach(airframe.redundancy, flight))
    found = [a for a in approaches if a is not None]
    return max(found, key=lambda a: a["ratio"]) if found else None


def _command_path_approach(model: CommandPathModel, flight: FlightArrays) -> dict[str, Any] | None:
    run = run_detector(model, flight)
    parts, pairs = [c.name for c in model.channels], [pair_label(p) for p in model.pairs]
    tests = {
        "residual": (run.residual, model.residual_thresholds, parts),
        "frozen": (run.frozen, model.frozen_thresholds, parts),
        "pair": (run.pair, model.pair_thresholds, pairs),
    }
    if model.response is not None:  # its "channel" is the measured state that departed
        tests["response"] = (run.response, model.response_thresholds, model.response.states)
    best: dict[str, Any] | None = None
    for test, (statistics, thresholds, names) in tests.items():
        if not statistics.size:
            continue
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.nan_to_num(statistics / thresholds, nan=0.0, posinf=0.0)
        step, column = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        if best is None or ratio[step, column] > best["ratio"]:
            best = {
                "ratio": round(float(ratio[step, column]), 3),
                "test": test,
                "channel": names[column],
                "time_s": round(float(flight.time_s[step]), 1),
            }
    return best if best and not math.isnan(best["ratio"]) else None
