"""Score a replay report against a ground-truth file (the ALFA ``.truth.json`` format).

Per flight: the first detection at or after the failure onset, its delay, class and channel,
and the false alarms (detections before the onset, or any in a flight without a failure).
Overall: recall within the window, mean and max delay, precision, false alarms per flight hour,
class and channel (part) accuracy. failure_type "engine" is the throttle channel; the three
aileron subtypes are the part "aileron", and left/right is scored apart where it is known.

A part named from the first detection on that did not fail is a "wrong part" (a pilot told in
an emergency that a second part failed): naming the failed part again is not, nor either
aileron where both failed, nor a generic "aileron" where one did. The mean delay per failure
class stands beside the RLS baseline's (Keipour, Mousaei, Scherer, ICRA 2019).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

LOG_SUFFIXES = (".tlog", ".bin", ".BIN", ".log", ".ulg")

PART_OF_CHANNEL = {
    "throttle": "engine",
    "elevator": "elevator",
    "rudder": "rudder",
    "aileron": "aileron",
    "aileron_left": "aileron",
    "aileron_right": "aileron",
}
SIDE_OF_SUBTYPE = {"left_stuck_zero": "aileron_left", "right_stuck_zero": "aileron_right"}
AILERONS = frozenset({"aileron", "aileron_left", "aileron_right"})
#: Mean detection delay (s) per failure class of the RLS baseline on ALFA (ICRA 2019).
RLS_BASELINE_DELAY_S = {
    "engine": 2.28,
    "rudder": 0.21,
    "elevator": 0.36,
    "aileron": 3.31,
    "rudder_and_aileron": 3.48,
}


def failure_class_of(failure: str | None) -> str | None:
    """The failure class a delay is averaged over: ``failure_type``, with a failure of the
    rudder and an aileron together as one class ("rudder_and_aileron")."""
    if not failure:
        return None
    text = failure.lower()
    if "rudder" in text and "aileron" in text:
        return "rudder_and_aileron"
    return text


def failed_parts(failure: str | None, subtype: str | None) -> frozenset[str]:
    """The channels that failed: naming any of these is not a wrong part."""
    kind = failure_class_of(failure)
    if kind is None:
        return frozenset()
    side = SIDE_OF_SUBTYPE.get(subtype or "")
    if side is None:  # the subtype names the side in some spellings ("left_aileron...")
        text = (subtype or "").lower()
        side = next((s for s in ("aileron_left", "aileron_right") if s[8:] in text), None)
    ailerons = frozenset({"aileron", side}) if side else AILERONS
    parts = {c for c, p in PART_OF_CHANNEL.items() if p == kind and p != "aileron"}
    if kind in ("aileron", "rudder_and_aileron"):
        parts |= ailerons
    if kind == "rudder_and_aileron":
        parts.add("rudder")
    return frozenset(parts)


def wrong_parts(
    isolated: Sequence[Mapping[str, Any]], failed: frozenset[str]
) -> list[dict[str, Any]]:
    """Each part or measurement named (in ``isolated``) that is not one of ``failed``, at its
    first naming, with its class and time."""
    wrong: dict[str, dict[str, Any]] = {}
    for event in isolated:
        channel = event.get("channel")
        if channel is None or channel in failed or channel in wrong:
            continue
        wrong[channel] = {
            "channel": channel,
            "fault_class": event.get("fault_class"),
            "time_s": event.get("time_s"),
            "detail": event.get("detail"),
        }
    return list(wrong.values())


class TruthError(ValueError):
    """Ground-truth files that cannot be scored against; the message names each and why."""


def find_flights(folder: Path) -> list[tuple[Path, dict[str, Any]]]:
    """(log, parsed truth) for every log directly in ``folder`` that has a ``<name>.truth.json``
    beside it, in name order: the flights that ``score`` and the injection study can score.
    TruthError names every truth file that is not one (:func:`truth_problem`), all at once."""
    flights, problems = [], []
    for path in sorted(folder.iterdir()):
        if path.suffix not in LOG_SUFFIXES:
            continue
        truth_path = path.with_name(path.stem + ".truth.json")
        if not truth_path.is_file():
            continue
        truth, problem = read_truth(truth_path)
        if problem:
            problems.append(f"{truth_path}: {problem}")
        else:
            flights.append((path, truth))
    if problems:
        raise TruthError("ground truth that cannot be scored against:\n  " + "\n  ".join(problems))
    return flights


def scored_flights(folder: Path) -> list[tuple[Path, dict[str, Any]]]:
    """:func:`find_flights` of a folder that must hold some: TruthError also when ``folder`` is
    not one or holds no log with ground truth beside it."""
    if not folder.is_dir():
        raise TruthError(f"{folder}: no such folder")
    flights = find_flights(folder)
    if not flights:
        raise TruthError(f"{folder}: no log with a .truth.json beside it")
    return flights


def read_truth(path: Path) -> tuple[dict[str, Any], str | None]:
    """A truth file's contents, or what is wrong with it (the fields scoring reads)."""
    try:
        truth = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        return {}, f"cannot be read ({exc})"
    except json.JSONDecodeError as exc:
        return {}, f"is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})"
    if not isinstance(truth, dict):
        return {}, f"holds a JSON {type(truth).__name__}, not an object of fields"
    return truth, truth_problem(truth)


def truth_problem(truth: Mapping[str, Any]) -> str | None:
    """What makes ``truth`` unusable: ``failure_start_s`` must be null or a number of seconds
    >= 0, ``failure_type`` and ``failure_subtype`` null or text (None: it can be used)."""
    onset = truth.get("failure_start_s")
    is_number = isinstance(onset, int | float) and not isinstance(onset, bool)
    if onset is not None and not (is_number and math.isfinite(onset) and onset >= 0):
        return f"failure_start_s = {onset!r}: must be null or a number of seconds >= 0"
    for key in ("failure_type", "failure_subtype"):
        value = truth.get(key)
        if value is not None and not isinstance(value, str):
            return f"{key} = {value!r}: must be null or text"
    return None


def onset_after_end(log: Path, truth: Mapping[str, Any], duration_s: float | None) -> None:
    """TruthError if the truth's failure starts after the log ends (``duration_s``, from its
    first frame; a second's grace): scored, its failure would be a miss and every detection a
    false alarm, where the file is what is wrong."""
    onset = truth.get("failure_start_s")
    if onset is None or duration_s is None or onset <= duration_s + 1.0:
        return
    raise TruthError(
        f"{log.with_name(log.stem + '.truth.json')}: failure_start_s = {onset:g} is after the "
        f"log's end ({duration_s:.1f} s from its first frame)"
    )


def scored_failure(truth: Mapping[str, Any]) -> tuple[str | None, float | None]:
    """The truth's failure type and onset (s from the log's first frame), both None for a
    flight without a failure."""
    onset = truth.get("failure_start_s")
    failure = truth.get("failure_type")
    if failure in (None, "none", "") or onset is None:
        return None, None
    return failure, onset


def false_alarm_events(
    report: Mapping[str, Any], truth: Mapping[str, Any]
) -> list[Mapping[str, Any]]:
    """The report's detections before the failure's onset (all of them without a failure):
    what :func:`score_flight` counts as false alarms."""
    _, onset = scored_failure(truth)
    return [e for e in report["events"]
            if e["type"] == "detected" and (onset is None or e["time_s"] < onset)]  # fmt: skip


def score_flight(
    report: Mapping[str, Any], truth: Mapping[str, Any], window_s: float
) -> dict[str, Any]:
    failure, onset = scored_failure(truth)
    before = false_alarm_events(report, truth)
    detections = [e for e in report["events"] if e["type"] == "detected"]
    after = [e for e in detections if onset is not None and e["time_s"] >= onset]
    first = after[0] if after else None
    isolated = [
        e
        for e in report["events"]
        if e["type"] == "isolated" and first and e["step"] >= first["step"]
    ]
    named = isolated[0] if isolated else first
    delay = None if first is None else round(first["time_s"] - onset, 3)
    channel = named["channel"] if named else None
    wrong = wrong_parts(isolated, failed_parts(failure, truth.get("failure_subtype")))
    return {
        "log": report["stats"].get("log"),
        "failure_type": failure,
        "failure_subtype": truth.get("failure_subtype"),
        "failure_start_s": onset,
        "first_detected_s": None if first is None else first["time_s"],
        "delay_s": delay,
        "detected_in_window": delay is not None and delay <= window_s,
        "fault_class": named["fault_class"] if named else None,
        "channel": channel,
        "part_right": channel is not None and PART_OF_CHANNEL.get(channel) == failure,
        "side_right": _side_right(truth, isolated),
        "false_alarms": len(before),
        "wrong_parts": wrong,
        "duration_s": report["stats"].get("log_duration_s", 0.0),
    }


def _side_right(truth: Mapping[str, Any], isolated: Sequence[Mapping[str, Any]]) -> bool | None:
    side = SIDE_OF_SUBTYPE.get(truth.get("failure_subtype") or "")
    if side is None:
        return None
    return bool(isolated) and isolated[0]["channel"] == side


def summarise(flights: Sequence[Mapping[str, Any]], window_s: float) -> dict[str, Any]:
    failures = [f for f in flights if f["failure_type"]]
    detected = [f for f in failures if f["detected_in_window"]]
    delays = [f["delay_s"] for f in detected]
    false_alarms = sum(f["false_alarms"] for f in flights)
    hours = sum(f["duration_s"] or 0.0 for f in flights) / 3600.0
    true_positives = len(detected)
    sides = [f["side_right"] for f in failures if f["side_right"] is not None]

    def ratio(a: float, b: float) -> float | None:
        return None if b == 0 else round(a / b, 4)

    return {
        "window_s": window_s,
        "flights": len(flights),
        "failures": len(failures),
        "detected": true_positives,
        "recall": ratio(true_positives, len(failures)),
        "mean_delay_s": round(sum(delays) / len(delays), 3) if delays else None,
        "max_delay_s": max(delays) if delays else None,
        "precision": ratio(true_positives, true_positives + false_alarms),
        "false_alarms": false_alarms,
        "flights_with_false_alarms": sum(1 for f in flights if f["false_alarms"]),
        "false_alarms_per_hour": round(false_alarms / hours, 3) if hours else None,
        "class_accuracy": ratio(
            sum(f["fault_class"] == "actuator" for f in detected), len(detected)
        ),
        "channel_accuracy": ratio(sum(f["part_right"] for f in detected), len(detected)),
        "side_accuracy": ratio(sum(sides), len(sides)),
        "wrong_parts": sum(len(f.get("wrong_parts", ())) for f in flights),
        "flights_with_wrong_parts": sum(1 for f in flights if f.get("wrong_parts")),
        "by_class": by_class(failures),
        "flight_hours": round(hours, 4),
        **_closest(flights),
    }


def by_class(failures: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per failure class: the failures, how many were detected (at all and within the window),
    the mean delay of those detected at all (a late detection counts with its delay) and the
    RLS baseline's mean delay for that class (None where it published none)."""
    classes: dict[str, list[Mapping[str, Any]]] = {}
    for flight in failures:
        classes.setdefault(str(failure_class_of(flight["failure_type"])), []).append(flight)
    out = {}
    for kind, flights in sorted(classes.items()):
        delays = [float(f["delay_s"]) for f in flights if f["delay_s"] is not None]
        out[kind] = {
            "failures": len(flights),
            "detected": len(delays),
            "within_window": sum(1 for f in flights if f["detected_in_window"]),
            "mean_delay_s": round(sum(delays) / len(delays), 3) if delays else None,
            "rls_baseline_delay_s": RLS_BASELINE_DELAY_S.get(kind),
        }
    return out


def _closest(flights: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The flight whose nominal part came nearest to a threshold, each test's closest
    approach over the flights (largest first), and the failure flight where a test that may
    still name a part came nearest to naming one that did not fail: leave-one-out only."""
    approaches = [
        {**f["closest_approach"], "log": f["log"]} for f in flights if f.get("closest_approach")
    ]
    if not approaches:
        return {}
    by_test: dict[tuple[str, str], dict[str, Any]] = {}
    for flight in flights:
        for approach in flight.get("approaches", ()):
            key = (approach["test"], approach["channel"])
            if key not in by_test or approach["ratio"] > by_test[key]["ratio"]:
                by_test[key] = {**approach, "log": flight["log"]}
    after = [
        {**f["after_failure_approach"], "log": f["log"]}
        for f in flights
        if f.get("after_failure_approach")
    ]
    return {
        "closest_approach": max(approaches, key=lambda a: a["ratio"]),
        "closest_by_test": sorted(by_test.values(), key=lambda a: -a["ratio"]),
        **({"closest_after_failure": max(after, key=lambda a: a["ratio"])} if after else {}),
    }


def format_scores(flights: Sequence[Mapping[str, Any]], summary: Mapping[str, Any]) -> str:
    def num(value: Any, fmt: str = "6.2f") -> str:
        """The value in ``fmt``, or "-" as wide as the field (a flight without a failure)."""
        if value is None or (isinstance(value, float) and math.isnan(value)):
            width = fmt.split(".")[0]
            return format("-", f">{width}") if width else "-"
        return format(value, fmt)

    lines = [
        f"  {'log':58s} {'failure':9s} {'onset':>7s} {'delay':>6s} {'class':9s} {'part':14s} FA"
        "  wrong parts"
    ]
    for f in flights:
        name = str(f["log"]).rsplit("/", 1)[-1][:58]
        wrong = ", ".join(
            f"{w['channel']} at {num(w['time_s'], '.1f')} s" for w in f.get("wrong_parts", ())
        )
        lines.append(
            f"  {name:58s} {f['failure_type'] or '-':9s} {num(f['failure_start_s'], '7.1f')} "
            f"{num(f['delay_s'])} {f['fault_class'] or '-':9s} {f['channel'] or '-':14s} "
            f"{f['false_alarms']:2d}  {wrong or '-'}"
        )
    s = summary
    closest = s.get("closest_approach")
    if closest:
        lines.append(
            f"  closest nominal approach to a threshold: {closest['ratio']:.2f} of it "
            f"({closest['test']} test, {closest['channel']}, {closest['time_s']:.1f} s into "
            f"{str(closest['log']).rsplit('/', 1)[-1]}); 1.00 would be a false alarm"
        )
        kinds: dict[str, Mapping[str, Any]] = {}
        for approach in s.get("closest_by_test", ()):  # largest first: each kind's first
            kinds.setdefault(approach["test"], approach)
        lines.append(
            "  closest per kind of test: "
            + "; ".join(f"{k} {a['ratio']:.2f} ({a['channel']})" for k, a in kinds.items())
        )
    after = s.get("closest_after_failure")
    if after:
        lines.append(
            f"  closest approach after a failure of a test that may still name a part: "
            f"{after['ratio']:.2f} ({after['test']} test, {after['channel']}, "
            f"{after['time_s']:.1f} s into {str(after['log']).rsplit('/', 1)[-1]}); 1.00 would "
            f"name a part that did not fail"
        )
    lines.append(
        f"  recall {num(s['recall'], '.3f')} within {s['window_s']:g} s "
        f"({s['detected']}/{s['failures']}), mean delay {num(s['mean_delay_s'])} s, max "
        f"{num(s['max_delay_s'])} s; precision {num(s['precision'], '.3f')}; false alarms "
        f"{s['false_alarms']} in {s['flights_with_false_alarms']} flights "
        f"({num(s['false_alarms_per_hour'], '.1f')}/h); class {num(s['class_accuracy'], '.3f')}, "
        f"part {num(s['channel_accuracy'], '.3f')}, left/right {num(s['side_accuracy'], '.3f')}"
    )
    lines.append(
        f"  wrong parts named after a failure: {s['wrong_parts']} in "
        f"{s['flights_with_wrong_parts']} flights"
    )
    for kind, c in s["by_class"].items():
        lines.append(
            f"  {kind:20s} {c['within_window']} of {c['failures']} within {s['window_s']:g} s, "
            f"{c['detected']} detected, mean delay "
            f"{num(c['mean_delay_s'], '.2f')} s "
            f"(RLS baseline {num(c['rls_baseline_delay_s'], '.2f')} s)"
        )
    return "\n".join(lines)
