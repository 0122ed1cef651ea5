"""A log that begins in flight: what the monitor says in the seconds after its tests arm.

A companion computer started, or its logging restarted, in the air hands the monitor a stream
that begins wherever the aircraft is: in a turn, a climb at full throttle, a descent at idle.
The tests arm after their start-up, and whatever the loop is doing then is the first thing
they judge. For each flight with ground truth in a folder, copies of its .tlog cut every
``every_s`` seconds (the records before the cut left out, every other record as it was) are
replayed with an airframe identified without that flight (``score --leave-one-out``'s folds)
and scored as ``score`` scores a log: a detection before the failure's onset is a false alarm,
a part named after it that did not fail is a wrong part. The cuts go on to ``margin_s`` before
the onset (a flight without a failure: before the end), so each copy holds that much nominal
flight at least, and the failure where there is one.

    python -m fdi_service.evaluation.late_start ../shared/data/real/alfa \
        --servos 2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from fdi_service.ingest.tlog import tlog_bytes, tlog_spans

DEFAULT_EVERY_S = 10.0
DEFAULT_MARGIN_S = 10.0  # of nominal flight each cut copy keeps, at least
WINDOW_S = 5.0  # the detection window, as score's default


def cut_from(data: bytes, start_s: float) -> tuple[bytes, float]:
    """A .tlog's bytes without its records stamped before ``start_s`` seconds after its first
    record, and the offset of the copy's first record from the original's first (s)."""
    spans = list(tlog_spans(data))
    if not spans:
        return data, 0.0
    first = spans[0][0]
    kept = [(stamp, data[begin:end]) for stamp, begin, end, _ in spans
            if (stamp - first) / 1e6 >= start_s]  # fmt: skip
    if not kept:
        return b"", 0.0
    return tlog_bytes(kept), (kept[0][0] - first) / 1e6


def cuts(
    duration_s: float,
    onset_s: float | None,
    every_s: float,
    margin_s: float,
    before_s: tuple[float, ...] = (),
) -> list[float]:
    """The cut times: every ``every_s`` from ``every_s`` on, to ``margin_s`` before the onset
    (or the end); with ``before_s``, instead, each of those seconds before the onset (none on
    a flight without a failure, nor one before the log's start)."""
    if before_s:
        return [] if onset_s is None else [onset_s - s for s in before_s if onset_s - s > 0]
    last = (onset_s if onset_s is not None else duration_s) - margin_s
    count = int(last // every_s) if last > 0 else 0
    return [every_s * (k + 1) for k in range(count) if every_s * (k + 1) <= last]


def shifted_truth(truth: dict[str, Any], offset_s: float) -> dict[str, Any]:
    """The ground truth of a copy whose first record is ``offset_s`` into the original."""
    onset = truth.get("failure_start_s")
    return truth if onset is None else {**truth, "failure_start_s": float(onset) - offset_s}


def score_cuts(job: tuple[Any, ...]) -> list[dict[str, Any]]:
    """One flight (a worker's task): identified without it, then each cut copy replayed and
    scored, a row each."""
    from fdi_service.config import with_airframe
    from fdi_service.evaluation.log_faults import log_duration_s
    from fdi_service.evaluation.scoring import false_alarm_events, score_flight
    from fdi_service.identification.airframe_file import to_toml
    from fdi_service.identification.leave_one_out import fold_document
    from fdi_service.replay import replay_log

    index, fold, src, truth, inputs, options, config, every_s, margin_s, before_s, work = job
    onset = truth.get("failure_start_s") or None
    starts = cuts(log_duration_s(src), onset, every_s, margin_s, before_s)
    if not starts:
        return []  # nothing to replay: no fold to identify
    airframe = Path(work) / f"fold-{index}.toml"
    airframe.write_text(to_toml(fold_document(inputs, fold, options)))
    config = with_airframe(config, str(airframe))
    data = src.read_bytes()
    copy = Path(work) / f"cut-{index}.tlog"
    rows = []
    for start in starts:
        cut, offset = cut_from(data, start)
        copy.write_bytes(cut)
        report = replay_log(copy, config).report
        shifted = shifted_truth(truth, offset)
        score = score_flight(report, shifted, WINDOW_S)
        onset_cut = score["failure_start_s"]
        alarms = false_alarm_events(report, shifted)
        first = alarms[0] if alarms else None
        rows.append({
            "log": src.name,
            "cut_s": round(offset, 2),
            "onset_after_cut_s": None if onset_cut is None else round(onset_cut, 2),
            "false_alarms": score["false_alarms"],
            "first_alarm_after_cut_s": None if first is None else round(first["time_s"], 2),
            "first_alarm": None if first is None else first["detail"],
            "delay_s": score["delay_s"],
            "detected_in_window": score["detected_in_window"],
            "part_right": score["part_right"] if onset is not None else None,
            "wrong_parts": score["wrong_parts"],
        })  # fmt: skip
    copy.unlink(missing_ok=True)
    return rows


def measure(
    folder: Path,
    servos: str | None,
    every_s: float,
    margin_s: float,
    workers: int,
    before_s: tuple[float, ...] = (),
    by_day: bool = False,
) -> list[dict[str, Any]]:
    """Every flight's cut copies (:func:`cuts`), each flight unseen by the airframe it is
    replayed with (with ``by_day``, no flight of its day either, as ``score --leave-out-day``)."""
    from fdi_service.config import load_config
    from fdi_service.evaluation.scoring import find_flights
    from fdi_service.identification.identify import IdentifyOptions
    from fdi_service.identification.leave_one_out import fold_of_each, nominal_parts
    from fdi_service.identification.servo_map import parse_servo_map

    flights = []
    for src, truth in find_flights(folder):
        if src.suffix == ".tlog":  # the records to leave out are a .tlog's
            flights.append((src, truth))
        else:
            print(f"{src.name}: not a .tlog, skipped", file=sys.stderr, flush=True)
    if len(flights) < 2:
        raise ValueError(f"{folder}: need at least two .tlog files with a .truth.json beside them")
    config = load_config()
    options = IdentifyOptions.from_config(config.get("identify"))
    inputs = nominal_parts(flights, parse_servo_map(servos) if servos else None, options.dt)
    fold_of = fold_of_each(inputs.flights, by_day)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="late-start-") as work:
        jobs = [(i, fold_of[i], src, truth, inputs, options, config, every_s, margin_s,
                 before_s, work) for i, (src, truth) in enumerate(flights)]  # fmt: skip
        with ProcessPoolExecutor(max(1, workers)) as pool:
            for (_, _, src, *_rest), result in zip(jobs, pool.map(score_cuts, jobs), strict=True):
                print(f"{src.name}: {len(result)} cuts", file=sys.stderr, flush=True)
                rows += result
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Cuts, the false alarms among them, and the failures still found within the window."""
    failures = [r for r in rows if r["onset_after_cut_s"] is not None]
    return {
        "cuts": len(rows),
        "flights": len({r["log"] for r in rows}),
        "cuts_with_false_alarm": sum(r["false_alarms"] > 0 for r in rows),
        "failure_cuts": len(failures),
        "found_in_window": sum(r["detected_in_window"] for r in failures),
        "part_right": sum(bool(r["part_right"]) for r in failures),
        "cuts_with_wrong_parts": sum(bool(r["wrong_parts"]) for r in rows),
    }


def format_table(rows: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    """The summary, then each cut that alarmed, missed or named a wrong part."""
    s = summary
    lines = [
        f"{s['cuts']} cuts of {s['flights']} flights: false alarm in {s['cuts_with_false_alarm']}, "
        f"failure found within {WINDOW_S:g} s in {s['found_in_window']} of {s['failure_cuts']} "
        f"(part right {s['part_right']}), a wrong part named in {s['cuts_with_wrong_parts']}"
    ]
    for r in rows:
        missed = r["onset_after_cut_s"] is not None and not r["detected_in_window"]
        if r["false_alarms"] or missed or r["wrong_parts"]:
            lines.append(
                f"  {r['log']} from {r['cut_s']} s: false alarms {r['false_alarms']}"
                f" (first {r['first_alarm_after_cut_s']} s after the cut: {r['first_alarm']}),"
                f" delay {r['delay_s']}, wrong parts {r['wrong_parts'] or '-'}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fdi_service.evaluation.late_start",
        description="Replay copies of each flight cut to begin in the air, each with an airframe "
        "identified without the flight, and count what the monitor raises.",
    )
    parser.add_argument("dir", type=Path, help="folder of .tlog files with .truth.json beside")
    parser.add_argument("--servos", help="servo map when the logs carry none")
    parser.add_argument("--every", type=float, default=DEFAULT_EVERY_S, help="s between cuts")
    parser.add_argument(
        "--margin", type=float, default=DEFAULT_MARGIN_S, help="s of nominal flight kept at least"
    )
    parser.add_argument(
        "--before",
        metavar="S,S,...",
        help="cut each failure flight these seconds before its onset instead (a failure soon "
        "after the log begins)",
    )
    parser.add_argument(
        "--leave-out-day",
        action="store_true",
        help="identify without every flight of the copied flight's day (its log's UTC date)",
    )
    parser.add_argument("--workers", type=int, default=2, help="processes (one per flight)")
    parser.add_argument("--json", action="store_true", help="print rows and summary as JSON")
    args = parser.parse_args(argv)
    if not args.dir.is_dir():
        print(f"late_start: {args.dir}: no such folder", file=sys.stderr)
        return 2
    if not args.every > 0 or not args.margin >= 0:
        print("late_start: --every must be > 0 s and --margin >= 0 s", file=sys.stderr)
        return 2
    try:
        before = tuple(float(s) for s in args.before.split(",")) if args.before else ()
    except ValueError:
        print(f"late_start: --before {args.before!r}: expected seconds, S,S,...", file=sys.stderr)
        return 2
    try:
        rows = measure(args.dir, args.servos, args.every, args.margin, args.workers, before,
                       args.leave_out_day)  # fmt: skip
    except ValueError as exc:
        print(f"late_start: {exc}", file=sys.stderr)
        return 2
    summary = summarise(rows)
    if args.json:
        print(json.dumps({"rows": rows, "summary": summary}, indent=1))
    else:
        print(format_table(rows, summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
