"""A simulator run's ground truth in the ALFA ``<name>.truth.json`` format, for `fdi-service score`.

`sim-bridge run --truth RUN.jsonl` writes JSON lines whose header names the faults; this adapter
turns that header into the per-flight file `fdi-service score` reads beside a log:
failure_type (engine for the throttle, else the surface), failure_start_s and failure_end_s in
seconds from the log's first frame (the simulator's t = 0), and failures[] with every actuator
fault. Sensor faults have no ALFA failure type and are refused by name.

  python -m sim_bridge.alfa_truth RUN.jsonl [--out NAME.truth.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

FAILURE_TYPE = {
    "throttle": "engine",
    "elevator": "elevator",
    "aileron": "aileron",
    "rudder": "rudder",
}


def alfa_truth(header: Mapping[str, Any], name: str) -> dict[str, Any]:
    """The ALFA truth document of a run from its --truth header."""
    failures = []
    for fault in header.get("faults", []):
        target = fault.get("target")
        if target not in FAILURE_TYPE:
            raise ValueError(
                f"fault {fault.get('spec', fault)!r}: only actuator faults have an ALFA "
                f"failure type ({', '.join(FAILURE_TYPE)})"
            )
        failures.append(
            {
                "failure_type": FAILURE_TYPE[target],
                "failure_subtype": fault.get("kind"),
                "failure_channel": target,
                "failure_start_s": fault.get("start"),
                "failure_end_s": fault.get("end"),
            }
        )
    failures.sort(key=lambda f: f["failure_start_s"])
    first = failures[0] if failures else {}
    return {
        "sequence": name,
        "failure_type": first.get("failure_type", "none"),
        "failure_subtype": first.get("failure_subtype"),
        "failure_channel": first.get("failure_channel"),
        "failure_start_s": first.get("failure_start_s"),
        "failure_end_s": first.get("failure_end_s"),
        "failures": failures,
        "duration_s": header.get("duration_s"),
        "fault_site": header.get("fault_site", "actuator"),
        "source": f"sim-bridge run, seed {header.get('seed')}, {header.get('fidelity')} plant",
    }


def read_header(path: Path) -> dict[str, Any]:
    with path.open(encoding="utf-8") as fh:
        first = json.loads(fh.readline() or "{}")
    if "header" not in first:
        raise ValueError(f"{path}: not a sim-bridge --truth file (no header line)")
    return first["header"]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.alfa_truth", description=__doc__)
    parser.add_argument("truth", type=Path, help="a sim-bridge --truth JSON-lines file")
    parser.add_argument("--out", type=Path, help="default: <truth stem>.truth.json beside it")
    args = parser.parse_args(argv)
    out = args.out or args.truth.with_name(args.truth.stem + ".truth.json")
    try:
        doc = alfa_truth(read_header(args.truth), out.name.removesuffix(".truth.json"))
    except (OSError, ValueError) as exc:
        print(f"alfa_truth: {exc}", file=sys.stderr)
        return 2
    out.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
