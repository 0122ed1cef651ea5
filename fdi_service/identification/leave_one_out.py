"""Leave-one-out: each flight against an airframe identified without it, and how near that
flight's nominal part came to a threshold (its margin against a false alarm)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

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
    doc = fold_document(inputs, i, options)
    if task is None:
        return doc, None
    airframe = load_identified(doc, f"leave-one-out fold {i}")
    return doc, task(i, airframe, inputs.flights[i])


def fold_document(inputs: Inputs, i: int, options: IdentifyOptions) -> dict[str, Any]:
    """The airframe document identified without flight i."""
    others = Inputs(
        [f for j, f in enumerate(inputs.flights) if j != i],
        inputs.servo_map,
        [s for j, s in enumerate(inputs.sources) if j != i],
    )
    doc, _ = identify(others, options, name=f"without-{inputs.flights[i].name}")
    return doc


def approaches(
    airframe: IdentifiedAirframe, flight: FlightArrays, options: IdentifyOptions
) -> list[dict[str, Any]]:
    """Per test that runs (each command path test of each part, each response state, each
    redundant pair): its largest statistic / threshold over the flight's nominal part, where
    the tests were calibrated (in flight, in the modes identified), with the time; 1.0 would
    have been a false alarm. Largest first."""
    from fdi_service.identification.redundancy import run_on_flight

    model = airframe.command_path
    flight = flight.select(in_flight(flight, options))
    flight = flight.select(in_modes(flight, model.modes))
    run = run_detector(model, flight)
    parts, pairs = [c.name for c in model.channels], [pair_label(p) for p in model.pairs]
    times = flight.time_s
    tests = [
        ("residual", run.residual, model.residual_thresholds, parts, times),
        ("frozen", run.frozen, model.frozen_thresholds, parts, times),
        ("pair", run.pair, model.pair_thresholds, pairs, times),
    ]
    if model.response is not None:  # its "channel" is the measured state that departed
        tests.append(("response", run.response, model.response_thresholds,
                      model.response.states, times))  # fmt: skip
    redundancy = airframe.redundancy
    if redundancy is not None and redundancy.pairs:
        paired = run_on_flight(redundancy, flight)
        thresholds = np.array([p.threshold for p in redundancy.pairs])
        labels = [f"{p.label} ({p.test})" for p in redundancy.pairs]
        tests.append(("redundancy", paired["statistics"], thresholds, labels, paired["time_s"]))
    found = [a for test in tests for a in _column_approaches(*test)]
    return sorted(found, key=lambda a: -a["ratio"])


def _column_approaches(
    test: str, statistics: np.ndarray, thresholds: np.ndarray, names: Sequence[str],
    times: np.ndarray,
) -> list[dict[str, Any]]:  # fmt: skip
    """Each column's largest statistic over its threshold (columns whose test is off, an
    infinite threshold, or that never had a statistic, left out)."""
    out = []
    for column, name in enumerate(names):
        values = statistics[:, column]
        if not math.isfinite(thresholds[column]) or not np.isfinite(values).any():
            continue
        step = int(np.nanargmax(values))
        out.append({
            "ratio": round(float(values[step] / thresholds[column]), 3),
            "test": test,
            "channel": name,
            "time_s": round(float(times[step]), 1),
        })  # fmt: skip
    return out
