"""`fdi-service score DIR [--airframe F] [--window 5] [--json] [--leave-one-out]`.

Replays every log in DIR that has a ``<name>.truth.json`` beside it and scores the monitor's
detections against it (fdi_service.evaluation.scoring). With ``--leave-one-out`` each flight is
scored with an airframe identified without it: from the other flights' nominal parts (flights
without a failure whole, failure flights up to their onset). With ``--leave-out K --folds N``
each of N folds holds K flights out and scores each of them (a row per flight and fold): how
the monitor does with an airframe identified on fewer flights. With ``--leave-out-day`` each fold
holds out one day's flights (by the UTC date the log starts): how it does on a day it has not
seen.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from fdi_service.config import load_config


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "score",
        help="replay logs with ground truth and score the detections",
        description="Replay every log in DIR with a <name>.truth.json beside it and print "
        "per-flight and overall detection figures.",
    )
    p.add_argument("dir", type=Path, help="folder of logs with .truth.json files")
    p.add_argument("--airframe", metavar="FILE|NAME", help="airframe to monitor with")
    p.add_argument("--window", type=float, default=5.0, help="detection window after onset, s")
    p.add_argument("--leave-one-out", action="store_true", help="identify without each flight")
    p.add_argument(
        "--leave-out", type=int, metavar="K", help="identify without K flights at a time"
    )
    p.add_argument(
        "--folds", type=int, metavar="N", help="folds of --leave-out (default: one a flight)"
    )
    p.add_argument(
        "--leave-out-day",
        action="store_true",
        help="identify without each day's flights (by the UTC date each log starts)",
    )
    p.add_argument("--seed", type=int, default=0, help="which flights --leave-out draws")
    p.add_argument("--servos", help="servo map for --leave-out when the logs carry none")
    p.add_argument("--config", type=Path, help="TOML file overriding the defaults")
    p.add_argument("--json", action="store_true", help="print the scores as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fdi_service.config import with_airframe
    from fdi_service.evaluation.scoring import TruthError, format_scores, scored_flights, summarise
    from fdi_service.identification.identify import IdentifyError
    from fdi_service.identification.servo_map import ServoMapError
    from fdi_service.provenance import for_config, in_memory
    from fdi_service.replay import ReplayError

    try:
        flights = scored_flights(args.dir)
    except TruthError as exc:
        print(f"fdi-service score: {exc}", file=sys.stderr)
        return 2
    try:
        folds = _folds(args, len(flights))
    except ValueError as exc:
        print(f"fdi-service score: {exc}", file=sys.stderr)
        return 2
    config = with_airframe(load_config(args.config), args.airframe)
    leaving_out = bool(folds or args.leave_out_day)  # the airframes are identified here
    if args.leave_out_day:  # one airframe a fold, identified in memory: no file to hash
        provenance = in_memory(LEAVE_OUT_DAY)
    elif folds:
        provenance = in_memory(LEAVE_ONE_OUT if len(folds[0]) == 1 else LEAVE_OUT)
    else:
        provenance = for_config(config)
    try:
        if leaving_out:
            scores = _leave_out(flights, folds, args, config, provenance)
        else:
            scores = [
                _scored(path, truth, config, None, provenance, args.window)
                for path, truth in flights
            ]
    except (IdentifyError, ServoMapError, TruthError) as exc:
        print(f"fdi-service score: {exc}", file=sys.stderr)
        return 2
    except ReplayError as exc:
        print(f"fdi-service score: {exc}", file=sys.stderr)
        return 1
    summary = summarise(scores, args.window)
    if args.json:
        report = {"provenance": provenance.as_dict(), "flights": scores, "summary": summary}
        print(json.dumps(report, indent=2, allow_nan=False))
    else:
        print(format_scores(scores, summary))
        print(provenance.line())
    unfit = [(score["log"], p) for score in scores for p in score["airframe_problems"]]
    for log, problem in unfit:
        print(f"fdi-service score: {Path(str(log)).name}: {problem}", file=sys.stderr)
    # a log unfit for the airframe given is bad input, as for replay; one unfit for a fold's
    # airframe is part of what the folds measure (an airframe from few flights covers less)
    return 2 if unfit and not leaving_out else 0


# The airframes of --leave-one-out, --leave-out K and --leave-out-day: one a fold, in memory.
LEAVE_ONE_OUT = "leave-one-out: identified from the other flights"
LEAVE_OUT = "leave-out: identified without the fold's flights"
LEAVE_OUT_DAY = "leave-out-day: identified without the flights of the day held out"


def _scored(
    path: Path,
    truth: dict[str, Any],
    config: dict[str, Any],
    monitor: Any,
    provenance: Any,
    window: float,
) -> dict[str, Any]:
    """One flight replayed (by ``monitor``, else the one ``config`` calls for) and scored."""
    from fdi_service.evaluation.scoring import onset_after_end, score_flight
    from fdi_service.replay import replay_log

    result = replay_log(path, config, monitor=monitor, provenance=provenance)
    onset_after_end(path, truth, result.report["stats"].get("log_duration_s"))
    score = score_flight(result.report, truth, window)
    # what makes the log unfit for the airframe (replay says it and exits 2): scored anyway
    score["airframe_problems"] = result.report["stats"].get("airframe_problems") or []
    return score


def _folds(args: argparse.Namespace, flights: int) -> list[tuple[int, ...]]:
    """The folds --leave-one-out or --leave-out K [--folds N] asks for (none: no identification,
    or --leave-out-day's, which the logs' days give once read). ValueError names what cannot be
    done."""
    from fdi_service.identification.leave_one_out import choose_folds

    if args.leave_one_out and args.leave_out is not None:
        raise ValueError("--leave-one-out is --leave-out 1: give one of them")
    if args.leave_out_day and (args.leave_one_out or args.leave_out is not None):
        raise ValueError("--leave-out-day chooses its own folds: give it alone")
    if args.leave_out is None:
        if args.folds is not None:
            raise ValueError("--folds needs --leave-out K")
        return choose_folds(flights, 1, flights) if args.leave_one_out else []
    folds = flights if args.folds is None else args.folds
    return choose_folds(flights, args.leave_out, folds, args.seed)


def _leave_out(
    flights: list[tuple[Path, dict[str, Any]]],
    folds: list[tuple[int, ...]],
    args: argparse.Namespace,
    config: dict[str, Any],
    provenance: Any,
) -> list[dict[str, Any]]:
    """Each flight a fold holds out scored against the airframe identified without them, with
    its closest approach; each in the worker that identified its fold. With more than one held
    out, each row names the flights held out with it (``held_out``). With --leave-out-day the
    folds are the days (none given here), and each row names its day (``day``)."""
    from functools import partial

    from fdi_service.identification.identify import IdentifyError, IdentifyOptions
    from fdi_service.identification.leave_one_out import (
        days_of,
        each_fold,
        folds_by_day,
        nominal_parts,
    )
    from fdi_service.identification.servo_map import parse_servo_map

    options = IdentifyOptions.from_config(config.get("identify"))
    servo_map = parse_servo_map(args.servos) if args.servos else None
    inputs = nominal_parts(flights, servo_map, options.dt)
    days = None
    if args.leave_out_day:
        try:
            days = days_of(inputs.flights)
            folds = folds_by_day(days)
        except ValueError as exc:
            raise IdentifyError(f"--leave-out-day: {exc}") from exc
    task = partial(_held_out_score, flights, config, options, provenance, args.window)
    scores = []
    for fold, (_, held) in zip(folds, each_fold(inputs, options, task, folds=folds), strict=True):
        for score in held:
            if len(fold) > 1:
                score["held_out"] = [str(flights[i][0]) for i in fold]  # as "log" names it
            if days is not None:
                score["day"] = days[fold[0]]
            scores.append(score)
    return scores


def _held_out_score(
    flights: list[tuple[Path, dict[str, Any]]],
    config: dict[str, Any],
    options: Any,
    provenance: Any,
    window: float,
    i: int,
    airframe: Any,
    flight: Any,
) -> dict[str, Any]:
    """Fold i's task: flight i replayed by a monitor of the airframe identified without it,
    scored, with how near its nominal part came to a false alarm and, after a failure, how
    near a test that may still name a part came to naming one that did not fail: the tests
    run once over the whole log, counted before and after the onset."""
    from fdi_service.identification.leave_one_out import approaches, test_runs
    from fdi_service.monitor import make_monitor

    path, truth = flights[i]
    monitor = make_monitor(config, airframe=airframe)
    score = _scored(path, truth, config, monitor, provenance, window)
    runs = test_runs(airframe, flight.whole(), options)
    cut = truth.get("failure_start_s")  # where nominal_parts ended the flight's nominal part
    score["approaches"] = approaches(runs, until_s=math.inf if cut is None else float(cut))
    score["closest_approach"] = score["approaches"][0] if score["approaches"] else None
    if score["failure_start_s"] is not None:
        after = _after_failure_approaches(runs, score)
        score["after_failure_approach"] = after[0] if after else None
    return score


def _after_failure_approaches(runs: Any, score: dict[str, Any]) -> list[dict[str, Any]]:
    """The approaches from the failure's onset on, of the tests that may still name a part
    once one has failed (the monitor's own rule) on parts that did not fail."""
    from fdi_service.command_monitor import names_after_a_failure, unit_named_after_a_failure
    from fdi_service.evaluation.scoring import failed_parts
    from fdi_service.identification.leave_one_out import approaches

    failed = failed_parts(score["failure_type"], score["failure_subtype"])

    def still_names(approach: dict[str, Any]) -> bool:
        if approach["test"] == "redundancy":
            return unit_named_after_a_failure(approach["quantity"])
        return names_after_a_failure(approach["test"], approach["channel"].split("+"), failed)

    found = approaches(runs, since_s=score["failure_start_s"])
    return [a for a in found if still_names(a)]
