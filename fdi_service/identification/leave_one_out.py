"""Leave-one-out: each flight against an airframe identified without it, and how near that
flight's nominal part came to a threshold (its margin against a false alarm). Leave-k-out the
same with k flights held out of each fold (:func:`choose_folds`): an airframe resting on fewer
flights, as an owner's first ones would."""

from __future__ import annotations

import math
import os
import random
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
Fold = tuple[int, ...]  # the flights a fold holds out


def choose_folds(flights: int, leave_out: int, folds: int, seed: int = 0) -> list[Fold]:
    """``folds`` folds of ``leave_out`` of the ``flights`` each: the flights shuffled (by
    ``seed``) and cut into sets of ``leave_out``, shuffled again as often as it takes, so that
    every flight is held out about as often as any other. Leaving one out: each flight once,
    in order (``folds`` is then the number of flights)."""
    if not 1 <= leave_out < flights:
        raise ValueError(f"leave out 1 to {flights - 1} of {flights} flights, not {leave_out}")
    if leave_out == 1:
        return [(i,) for i in range(flights)]
    if folds < 1:
        raise ValueError(f"folds must be at least 1, got {folds}")
    draw, order, out = random.Random(seed), list(range(flights)), []
    while len(out) < folds:
        draw.shuffle(order)
        cuts = range(0, flights - leave_out + 1, leave_out)
        out += [tuple(sorted(order[start : start + leave_out])) for start in cuts]
    return out[:folds]


# A log whose first message is stamped before 2000-01-01 UTC counts from the autopilot's boot (a
# DataFlash log without GPS time, a ULog), not from the wall clock: its day is not known.
WALL_CLOCK_AFTER_S = 946_684_800.0


def days_of(flights: Sequence[FlightArrays]) -> list[str]:
    """Each flight's UTC date (YYYY-MM-DD), from its log's first message on the wall clock (a
    .tlog's stamps are the ground station's clock). ValueError naming every flight whose log
    counts from boot instead."""
    import datetime as _dt

    unknown = [f.name for f in flights if not f.start_s >= WALL_CLOCK_AFTER_S]
    if unknown:
        raise ValueError(
            "no wall-clock start, so no day, in " + ", ".join(unknown) + " (stamped from "
            "the autopilot's boot: a DataFlash log without GPS time, or a ULog)"
        )
    return [_dt.datetime.fromtimestamp(f.start_s, _dt.UTC).date().isoformat() for f in flights]


def folds_by_day(days: Sequence[str]) -> list[Fold]:
    """A fold per day: the flights of one date held out together (a new day's weather, wind and
    installation are what an airframe identified on the other days has not seen), the days in
    the order their first flight comes. ValueError with fewer than two days."""
    groups: dict[str, list[int]] = {}
    for i, day in enumerate(days):
        groups.setdefault(day, []).append(i)
    if len(groups) < 2:
        raise ValueError(f"every flight is of one day ({days[0] if days else 'none'}): a day "
                         "cannot be held out of it")  # fmt: skip
    return [tuple(members) for members in groups.values()]


def fold_of_each(flights: Sequence[FlightArrays], by_day: bool) -> dict[int, Fold]:
    """Each flight's fold, by its index: the flight alone (the leave-one-out), or with
    ``by_day`` every flight of its day (:func:`folds_by_day`)."""
    if not by_day:
        return {i: (i,) for i in range(len(flights))}
    return {i: fold for fold in folds_by_day(days_of(flights)) for i in fold}


def each_fold(
    inputs: Inputs,
    options: IdentifyOptions,
    task: FoldTask | None,
    workers: int | None = None,
    folds: Sequence[Fold] | None = None,
) -> list[tuple[IdentifiedAirframe, list[Any]]]:
    """Each fold's airframe (as :func:`airframes_without_each`; ``folds`` from
    :func:`choose_folds`, by default each flight alone) and ``task(i, airframe, flight)`` on it
    for each flight i it holds out (``flight``: that flight's arrays; none without a task), run
    in the worker that identified the fold: what is done with a fold's airframe (scoring its
    held-out flights) then shares the cores with the identification instead of following it in
    one process. ``task`` must be picklable (a module-level function, or a
    ``functools.partial`` of one), and so must its result."""
    folds = [(i,) for i in range(len(inputs.flights))] if folds is None else folds
    jobs = [(inputs, fold, options, task) for fold in folds]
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
        (load_identified(doc, _source(fold)), results)
        for fold, (doc, results) in zip(folds, done, strict=True)
    ]


def _source(fold: Fold) -> str:
    """What a fold's airframe is called where it is loaded (in an error it names)."""
    return f"the fold without flight(s) {', '.join(map(str, fold))}"


def _fold(job: tuple[Inputs, Fold, IdentifyOptions, FoldTask | None]) -> tuple[dict, list[Any]]:
    """One worker's task: a fold's airframe document, and the task's result on each flight it
    holds out."""
    inputs, fold, options, task = job
    doc = fold_document(inputs, fold, options)
    if task is None:
        return doc, []
    airframe = load_identified(doc, _source(fold))
    return doc, [task(i, airframe, inputs.flights[i]) for i in fold]


def fold_document(inputs: Inputs, fold: Fold, options: IdentifyOptions) -> dict[str, Any]:
    """The airframe document identified without the flights of ``fold``."""
    held = set(fold)
    others = Inputs(
        [f for j, f in enumerate(inputs.flights) if j not in held],
        inputs.servo_map,
        [s for j, s in enumerate(inputs.sources) if j not in held],
    )
    names = "+".join(inputs.flights[j].name for j in sorted(held))
    doc, _ = identify(others, options, name=f"without-{names}")
    return doc


TestRun = tuple[str, np.ndarray, np.ndarray, Sequence[str], np.ndarray, Sequence[str] | None]


def test_runs(
    airframe: IdentifiedAirframe, flight: FlightArrays, options: IdentifyOptions
) -> list[TestRun]:
    """Each kind of test that runs (the command path's on each part, the response on each
    state, each redundant pair, with its quantity) over ``flight`` where the tests were
    calibrated (in flight, in the modes identified): (test, statistics by step and column,
    thresholds, column names, step times, quantities or None)."""
    from fdi_service.identification.redundancy import run_on_flight

    model = airframe.command_path
    flight = flight.select(in_flight(flight, options))
    flight = flight.select(in_modes(flight, model.modes))
    run = run_detector(model, flight)
    parts, pairs = [c.name for c in model.channels], [pair_label(p) for p in model.pairs]
    times = flight.time_s
    tests: list[TestRun] = [
        ("residual", run.residual, model.residual_thresholds, parts, times, None),
        ("frozen", run.frozen, model.frozen_thresholds, parts, times, None),
        ("held", run.held, model.held_thresholds, parts, times, None),
        ("pair", run.pair, model.pair_thresholds, pairs, times, None),
    ]
    if model.response is not None:  # its "channel" is the measured state that departed
        tests.append(("response", run.response, model.response_thresholds,
                      model.response.states, times, None))  # fmt: skip
    redundancy = airframe.redundancy
    if redundancy is not None and redundancy.pairs:
        paired = run_on_flight(redundancy, flight)
        thresholds = np.array([p.threshold for p in redundancy.pairs])
        labels = [f"{p.label} ({p.test})" for p in redundancy.pairs]
        quantities = [p.quantity for p in redundancy.pairs]
        tests.append(("redundancy", paired["statistics"], thresholds, labels, paired["time_s"],
                      quantities))  # fmt: skip
    return tests


def approaches(
    runs: Sequence[TestRun], since_s: float = -math.inf, until_s: float = math.inf
) -> list[dict[str, Any]]:
    """Per column of :func:`test_runs`: its largest statistic / threshold over the steps from
    ``since_s`` to before ``until_s`` (a failure flight's nominal part ends at its onset, and
    after it the tests go on as they ran from the log's start), with the time; 1.0 would have
    been an alarm. Largest first."""
    found = [a for run in runs for a in _column_approaches(*run, since_s, until_s)]
    return sorted(found, key=lambda a: -a["ratio"])


def _column_approaches(
    test: str, statistics: np.ndarray, thresholds: np.ndarray, names: Sequence[str],
    times: np.ndarray, quantities: Sequence[str] | None, since_s: float, until_s: float,
) -> list[dict[str, Any]]:  # fmt: skip
    """Each column's largest statistic over its threshold from ``since_s`` to before
    ``until_s`` (columns whose test is off, an infinite threshold, or that never had a
    statistic there, left out)."""
    out = []
    times = np.asarray(times)
    counted = (times >= since_s) & (times < until_s)
    for column, name in enumerate(names):
        values = np.where(counted, statistics[:, column], np.nan)
        if not math.isfinite(thresholds[column]) or not np.isfinite(values).any():
            continue
        step = int(np.nanargmax(values))
        out.append({
            "ratio": round(float(values[step] / thresholds[column]), 3),
            "test": test,
            "channel": name,
            "time_s": round(float(times[step]), 1),
            **({"quantity": quantities[column]} if quantities is not None else {}),
        })  # fmt: skip
    return out
