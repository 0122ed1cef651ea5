"""`fdi-service reproduce [--mode paper|default] [--json] [--plots DIR] [--seed S]`.

The paper's section 4 on our ZAGI model: the three scenarios, tau, eps*_RKF, eps*_AKF and the
decision beside the paper's values; with --plots, figures like the paper's Figs. 1-18.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from fdi_service.evaluation.reproduction import format_table, reproduce
from fdi_service.model import load_model
from fdi_service.outputs.paths import check_output_folder
from fdi_service.provenance import for_airframe


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "reproduce",
        help="reproduce the paper's three fault scenarios (section 4)",
        description="Run the paper's pitch-attitude bias, pitch-attitude noise and elevator "
        "loss-of-effectiveness scenarios (1000 steps, faults on 300 <= j <= 600) and print "
        "tau, eps*_RKF, eps*_AKF and the decision beside the paper's values.",
    )
    parser.add_argument("--mode", choices=("paper", "default"), default="default")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--armed-at-onset",
        action="store_true",
        help="mute the detector until step 300, as the paper's figures show no earlier alarm",
    )
    parser.add_argument("--airframe", default="zagi", help="airframe name or file")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--plots", type=Path, metavar="DIR", help="write PNG figures here")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.plots:
        check_output_folder(args.plots, "--plots")  # before the runs, not after them
    model = load_model(args.airframe)
    rows, traces = reproduce(model, args.mode, args.seed, args.armed_at_onset)
    if args.json:
        made_by = for_airframe(args.airframe).as_dict()
        document = {"provenance": made_by, "mode": args.mode, "seed": args.seed, "scenarios": rows}
        print(json.dumps(document, indent=2))
    else:
        print(format_table(rows, args.mode))
    if args.plots:
        try:
            from fdi_service.evaluation.figures import write_figures
        except ImportError as exc:  # matplotlib is the optional "plots" extra
            print(f"fdi-service: --plots needs matplotlib ({exc})", file=sys.stderr)
            return 2
        paths = write_figures(model, traces, args.plots)
        print(f"wrote {len(paths)} figures to {args.plots}", file=sys.stderr)
    return 0
