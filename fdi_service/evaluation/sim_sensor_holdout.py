"""Score replays of held-out simulator flights against the faults the simulator injected.

Each case is a flight's ``--truth`` file (its header names the faults) beside the JSON report
of ``fdi-service replay`` of its log (``NAME.jsonl`` and ``NAME.json``). Per fault kind it
counts: found (the first alarm, detected or isolated, within ``FOUND_S`` of the onset), the
delay of the first alarm after the onset (found within 5 s or not), named right (the first
sensor or actuator named after the onset is the faulty quantity and, where the name gives a
unit, the faulty unit: the primary one, IMU 1, ATTITUDE or the baro), and false alarms (an
alarm before the onset, or any in a fault-free flight).

  python -m fdi_service.evaluation.sim_sensor_holdout DIR [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fdi_service.evaluation.log_faults import LogFault, named_right
from sim_bridge.alfa_truth import read_header

FOUND_S = 5.0
ALARMS = ("detected", "isolated")
#: The ALFA-log fault whose naming rule fits a simulator channel fault on its primary unit.
_LOG_FAULT = {"q": ("gyro_q", "RAW_IMU"), "p": ("gyro_p", "RAW_IMU"), "r": ("gyro_r", "RAW_IMU"),
              "h": ("baro_alt", "baro")}  # fmt: skip
_ATTITUDE_WORDS = {"theta": {"pitch", "theta"}, "phi": {"roll", "phi"}}


def name_fits(fault: Mapping[str, Any], fault_class: str | None, name: str | None) -> bool:
    """Whether a name the monitor gave fits the injected fault (see the module docstring)."""
    target = fault["target"]
    words = set(re.findall(r"[a-z]+|\d+", (name or "").lower()))
    if target in _LOG_FAULT:
        quantity, unit = _LOG_FAULT[target]
        return named_right(LogFault(quantity, unit, "bias", 0.0, 0.0), fault_class, name)
    if target in _ATTITUDE_WORDS:
        return (
            fault_class == "sensor"
            and bool(_ATTITUDE_WORDS[target] & words)
            and ("ahrs" not in words)
        )
    if fault.get("kind") in ("loe", "stuck", "hardover", "float"):
        return fault_class == "actuator" and target in words
    return False


def score_case(header: Mapping[str, Any], events: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One flight: its fault (or none) against the replay's events."""
    faults = header.get("faults", [])
    alarms = [e for e in events if e["type"] in ALARMS]
    if not faults:
        return {"case": "fault-free", "false_alarms": len(alarms), "found": None}
    fault = faults[0]
    onset = float(fault["start"])
    first = next((e for e in alarms if e["time_s"] >= onset - 1e-6), None)
    delay = None if first is None else round(first["time_s"] - onset, 2)
    named = next(
        (e for e in events if e["type"] == "isolated" and e["time_s"] >= onset - 1e-6), None
    )
    return {
        "case": fault["spec"].split("@")[0],
        "false_alarms": sum(e["time_s"] < onset - 1e-6 for e in alarms),
        "found": delay is not None and delay <= FOUND_S,
        "delay_s": delay,
        "named_as": None if named is None else f"{named['fault_class']} {named['channel']}",
        "named_delay_s": None if named is None else round(named["time_s"] - onset, 2),
        "named_right": named is not None
        and name_fits(fault, named["fault_class"], named["channel"]),
    }


def score_dir(directory: Path) -> list[dict[str, Any]]:
    """Every case of a directory (``NAME.jsonl`` with ``NAME.json`` beside it), by name."""
    rows = []
    for truth in sorted(directory.glob("*.jsonl")):
        report = truth.with_suffix(".json")
        if not report.exists():
            raise FileNotFoundError(f"{truth}: no replay report {report.name} beside it")
        events = json.loads(report.read_text())["events"]
        rows.append({"flight": truth.stem, **score_case(read_header(truth), events)})
    return rows


def summarise(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One line per case kind: flights, found within 5 s, delays, named right, false alarms."""
    out = []
    cases = sorted(dict.fromkeys(r["case"] for r in rows), key=lambda c: c == "fault-free")
    for case in cases:
        group = [r for r in rows if r["case"] == case]
        line: dict[str, Any] = {"case": case, "flights": len(group),
                                "false_alarms": sum(r["false_alarms"] for r in group)}  # fmt: skip
        if case != "fault-free":
            delays = [r["delay_s"] for r in group if r["delay_s"] is not None]
            line |= {
                "found_5s": sum(r["found"] for r in group),
                "delays_s": delays,
                "median_delay_s": statistics.median(delays) if delays else math.nan,
                "named_right": sum(r["named_right"] for r in group),
                "named_as": sorted({r["named_as"] or "-" for r in group}),
            }
        out.append(line)
    return out


def format_table(summary: Sequence[Mapping[str, Any]]) -> str:
    lines = [
        "| case | flights | found within 5 s | delay of the first alarm (s) | named right | "
        "named as | false alarms |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        if s["case"] == "fault-free":
            lines.append(f"| fault-free | {s['flights']} | - | - | - | - | {s['false_alarms']} |")
            continue
        delays = ", ".join(f"{d:g}" for d in s["delays_s"]) or "none"
        names = "; ".join(s["named_as"])
        lines.append(
            f"| {s['case']} | {s['flights']} | {s['found_5s']} | {delays} | "
            f"{s['named_right']} | {names} | {s['false_alarms']} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fdi_service.evaluation.sim_sensor_holdout", description=__doc__
    )
    parser.add_argument("directory", type=Path, help="truth files and replay reports")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON too")
    args = parser.parse_args(argv)
    try:
        rows = score_dir(args.directory)
    except (OSError, ValueError, KeyError) as exc:
        print(f"sim_sensor_holdout: {exc}", file=sys.stderr)
        return 2
    if not rows:
        print(f"sim_sensor_holdout: {args.directory}: no *.jsonl truth files", file=sys.stderr)
        return 2
    print(format_table(summarise(rows)))
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
