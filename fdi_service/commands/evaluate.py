"""`fdi-service evaluate --runs N [--seed S] [--mode paper|default] [--json]`.

Monte Carlo over fault-free runs and random faults on the linear ZAGI model: detection rate and
delay, false alarms per flight hour, isolation and channel accuracy, estimation RMSE during the
fault against the plain OKF, for each mode.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

from fdi_service.evaluation.montecarlo import MODES, evaluate, summarise, terminal_progress
from fdi_service.model import load_model
from fdi_service.provenance import for_airframe


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="Monte Carlo accuracy of detection and isolation",
        description="Fly N runs of the linear ZAGI model (20 %% fault-free, the rest with one "
        "random sensor or actuator fault) and score the monitor against the truth.",
    )
    parser.add_argument("--runs", type=int, default=1000, help="runs per mode (default 1000)")
    parser.add_argument("--steps", type=int, default=1000, help="steps per run (0.1 s each)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mode", choices=tuple(MODES), help="one mode (default: both)")
    parser.add_argument("--airframe", default="zagi", help="airframe name or file")
    parser.add_argument(
        "--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes"
    )
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.runs < 1:
        print(f"fdi-service evaluate: --runs {args.runs}: must be >= 1", file=sys.stderr)
        return 2
    if args.steps < 200:
        print(f"fdi-service evaluate: --steps {args.steps}: must be >= 200", file=sys.stderr)
        return 2
    model = load_model(args.airframe)
    modes = [args.mode] if args.mode else list(MODES)
    results = {}
    for mode in modes:
        started = time.perf_counter()
        scores = evaluate(
            model,
            mode,
            args.runs,
            args.steps,
            args.seed,
            workers=args.workers,
            progress=terminal_progress,
        )
        summary = summarise(scores, model.dt)
        summary["seconds"] = round(time.perf_counter() - started, 2)
        results[mode] = summary
    if args.json:
        made_by = for_airframe(args.airframe).as_dict()
        document = {"provenance": made_by, "seed": args.seed, "steps": args.steps, "modes": results}
        print(json.dumps(document, indent=2))
    else:
        print(format_summary(results))
    return 0


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def format_summary(results: dict[str, dict]) -> str:
    modes = list(results)
    rows = [
        ("runs (faulty)", lambda s: f"{s['runs']} ({s['faulty_runs']})"),
        ("detection rate", lambda s: _fmt(s["detection_rate"])),
        ("median detection delay (s)", lambda s: _fmt(s["detection_delay_s"]["median"], 2)),
        ("p95 detection delay (s)", lambda s: _fmt(s["detection_delay_s"]["p95"], 2)),
        ("bias/noise >= 5 sigma found in 1 s", lambda s: _fmt(s["detected_within_1s_for_5sigma"])),
        ("false alarms per flight hour", lambda s: _fmt(s["false_alarms_per_flight_hour"], 2)),
        ("isolation accuracy (class)", lambda s: _fmt(s["isolation_accuracy"])),
        ("channel accuracy", lambda s: _fmt(s["channel_accuracy"])),
        ("RMSE in fault, monitor", lambda s: _fmt(s["rmse_during_fault"]["monitor"])),
        ("RMSE in fault, plain OKF", lambda s: _fmt(s["rmse_during_fault"]["okf_only"])),
        ("wall time (s)", lambda s: _fmt(s["seconds"], 1)),
    ]
    width = 36
    lines = [f"{'':<{width}}" + "".join(f"{m:>12}" for m in modes)]
    lines += [
        f"{label:<{width}}" + "".join(f"{cell(results[m]):>12}" for m in modes)
        for label, cell in rows
    ]
    lines.append("")
    lines.append(
        "by fault kind: detection rate / class accuracy / channel accuracy / median delay s"
    )
    kinds = results[modes[0]]["by_kind"]
    for kind in kinds:
        cells = []
        for m in modes:
            k = results[m]["by_kind"][kind]
            cells.append(
                f"{_fmt(k['detection_rate'], 2)}/{_fmt(k['isolation_accuracy'], 2)}/"
                f"{_fmt(k['channel_accuracy'], 2)}/{_fmt(k['median_delay_s'], 1)}"
            )
        runs = results[modes[0]]["by_kind"][kind]["runs"]
        lines.append(f"  {kind:<18}{runs:>5} runs " + "".join(f"{c:>24}" for c in cells))
    return "\n".join(lines)
