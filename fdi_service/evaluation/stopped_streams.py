"""A message the autopilot stops sending in flight, and what the monitor still finds.

For each flight with ground truth in a folder and each message asked for, the message's frames
are left out of a copy of the .tlog from half-way through the nominal part (as the sensor
faults of :mod:`fdi_service.evaluation.log_faults` start) to the end of the log: an IMU that
dies, a stream a ground station or router stops asking for. The copy is replayed with the
airframe, as ``fdi-service replay --airframe`` does, and its detections and namings are
compared with the whole log's. The airframe is the same for both (the bundled one was
identified on these flights): this measures the monitor's tolerance of a lost stream, not how
it generalises to flights it has not seen.

    python -m fdi_service.evaluation.stopped_streams ../shared/data/real/alfa --airframe carbonz
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

from fdi_service.ingest.tlog import tlog_bytes, tlog_spans

#: The streams the identified monitor of an ArduPlane reads, each of which may stop alone.
DEFAULT_MESSAGES = (
    "SCALED_IMU2",
    "RAW_IMU",
    "VFR_HUD",
    "SCALED_PRESSURE",
    "GLOBAL_POSITION_INT",
    "AHRS2",
)
FINDINGS = ("detected", "isolated")  # what a stop must not change; its dropouts it may add


def message_id(name: str) -> int:
    """The MAVLink id of message ``name`` (ValueError naming it where the dialect has none)."""
    from fdi_service.mavlink import dialect

    msgid = getattr(dialect.load(), f"MAVLINK_MSG_ID_{name.upper()}", None)
    if msgid is None:
        raise ValueError(f"{name}: no such MAVLink message")
    return int(msgid)


def without(data: bytes, msgid: int, start_s: float, end_s: float = math.inf) -> bytes:
    """A .tlog's bytes without message ``msgid``'s frames whose record stamps lie in
    ``[start_s, end_s)`` seconds after its first record; every other record as it was."""
    spans = list(tlog_spans(data))
    if not spans:
        return data
    first = spans[0][0]
    return tlog_bytes(
        (stamp, data[begin:end])
        for stamp, begin, end, mid in spans
        if not (mid == msgid and start_s <= (stamp - first) / 1e6 < end_s)
    )


def findings(report: dict[str, Any]) -> list[tuple[str, str | None, float]]:
    """(type, channel, time) of each detection and naming of a replay report."""
    return [
        (e["type"], e["channel"], round(e["time_s"], 1))
        for e in report["events"]
        if e["type"] in FINDINGS
    ]


def compare(whole: dict[str, Any], stopped: dict[str, Any]) -> dict[str, Any]:
    """The stopped replay against the whole log's: the same findings, or how they differ."""
    before, after = findings(whole), findings(stopped)
    return {
        "same": before == after,
        "same_parts": [(t, c) for t, c, _ in before] == [(t, c) for t, c, _ in after],
        "whole": before,
        "stopped": after,
        "dropouts": sorted({e["channel"] for e in stopped["events"] if e["type"] == "dropout"}),
    }


def measure(folder: Path, airframe: str, messages: tuple[str, ...]) -> list[dict[str, Any]]:
    """One row a flight and message stopped (:func:`compare`, with where the stop began)."""
    from fdi_service.config import load_config, with_airframe
    from fdi_service.evaluation.log_faults import fault_start_s, log_duration_s
    from fdi_service.evaluation.scoring import scored_flights
    from fdi_service.replay import replay_log

    ids = {name: message_id(name) for name in messages}
    config = with_airframe(load_config(), airframe)
    rows = []
    with tempfile.TemporaryDirectory(prefix="stopped-") as tmp:
        copy = Path(tmp) / "stopped.tlog"
        for log, truth in scored_flights(folder):
            if log.suffix != ".tlog":  # the frames to leave out are MAVLink records
                print(f"{log.name}: not a .tlog, skipped", file=sys.stderr, flush=True)
                continue
            whole = replay_log(log, config).report
            start = fault_start_s(truth, log_duration_s(log))
            data = log.read_bytes()
            for name, msgid in ids.items():
                copy.write_bytes(without(data, msgid, start))
                stopped = replay_log(copy, config).report
                rows.append({"log": log.name, "message": name, "from_s": round(start, 1),
                             **compare(whole, stopped)})  # fmt: skip
            print(f"{log.name}: {len(ids)} streams stopped", file=sys.stderr, flush=True)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """Per message: the flights whose findings stayed the same, and each that did not."""
    lines = [f"{'message stopped':22s} {'flights':>7s} {'same':>5s} {'same parts':>10s}"]
    differ = []
    for name in dict.fromkeys(r["message"] for r in rows):
        mine = [r for r in rows if r["message"] == name]
        same = sum(r["same"] for r in mine)
        parts = sum(r["same_parts"] for r in mine)
        lines.append(f"{name:22s} {len(mine):7d} {same:5d} {parts:10d}")
        differ += [r for r in mine if not r["same"]]
    for r in differ:
        lines.append(f"  {r['message']} from {r['from_s']} s of {r['log']}:")
        lines.append(f"    whole {r['whole']}")
        lines.append(f"    stopped {r['stopped']} (dropouts: {', '.join(r['dropouts']) or '-'})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fdi_service.evaluation.stopped_streams",
        description="Stop one message at a time from half-way through each flight's nominal "
        "part and compare what the monitor finds with the whole log's findings.",
    )
    parser.add_argument("dir", type=Path, help="folder of .tlog files with .truth.json beside")
    parser.add_argument("--airframe", default="carbonz", help="airframe name or file")
    parser.add_argument(
        "--messages", default=",".join(DEFAULT_MESSAGES), help="MESSAGE,... (MAVLink names)"
    )
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    messages = tuple(m.strip() for m in args.messages.split(",") if m.strip())
    try:
        rows = measure(args.dir, args.airframe, messages)
    except ValueError as exc:  # a message the dialect lacks, ground truth that cannot be read
        print(f"stopped_streams: {exc}", file=sys.stderr)
        return 2
    if args.json:
        import json

        print(json.dumps(rows, indent=1))
    else:
        print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
