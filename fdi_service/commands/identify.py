"""`fdi-service identify LOG[:START-END]... --out AIRFRAME.toml [--servos MAP] [--json]`.

Builds the airframe file the monitor runs on from nominal flight of the user's own aircraft
(fdi_service.identification). Bad input: one line naming what is missing, exit 2, no file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from fdi_service.config import load_config
from fdi_service.outputs.paths import check_output_file


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "identify",
        help="identify an airframe file from nominal flight logs of your aircraft",
        description="Fit the command path (each servo output from the autopilot's demands) "
        "and the detector thresholds from nominal flight, and write an airframe file.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG[:START-END]", help=".tlog or .bin, segments")
    p.add_argument("--out", type=Path, required=True, help="the airframe .toml to write")
    p.add_argument("--servos", help="servo map, e.g. 2:elevator,3:throttle,4:rudder,5:aileron")
    p.add_argument("--name", help="airframe name in the file (default: the file's stem)")
    p.add_argument("--config", type=Path, help="TOML file with an [identify] section")
    p.add_argument("--json", action="store_true", help="print the fit report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fdi_service.identification.airframe_file import to_toml
    from fdi_service.identification.fit_report import format_report
    from fdi_service.identification.identify import (
        IdentifyError,
        IdentifyOptions,
        identify,
        parse_log_spec,
        read_inputs,
    )
    from fdi_service.identification.servo_map import ServoMapError, parse_servo_map

    check_output_file(args.out, "--out")  # before the identification, not after it
    config = load_config(args.config)
    options = IdentifyOptions.from_config(config.get("identify"))
    try:
        servo_map = parse_servo_map(args.servos) if args.servos else None
        specs = [parse_log_spec(text) for text in args.logs]
        inputs = read_inputs(specs, servo_map, options.dt)
        doc, report = identify(inputs, options, name=args.name or args.out.stem, held_out=True)
    except (IdentifyError, ServoMapError) as exc:
        print(f"fdi-service identify: {exc}", file=sys.stderr)
        return 2
    command = "fdi-service identify " + " ".join(args.logs)
    if args.servos:
        command += f" --servos {args.servos}"
    header = (
        f"Identified airframe, written by fdi-service identify. Do not edit the numbers by hand;\n"
        f"identify again from your logs instead.\nCommand: {command} --out {args.out.name}"
    )
    tmp = args.out.with_name(args.out.name + ".tmp")
    try:  # whole or not at all: a reader never finds half an airframe
        tmp.write_text(to_toml(doc, header))
        tmp.replace(args.out)
    except OSError as exc:  # a disk that filled during the identification
        tmp.unlink(missing_ok=True)
        print(f"fdi-service identify: --out {args.out}: {exc.strerror}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"airframe": str(args.out), **report}, indent=2, allow_nan=False))
    else:
        print(format_report(report))
        print(f"  servo map ({inputs.servo_map.source}): {inputs.servo_map.as_table()}")
        print(f"  written: {args.out}")
    return 0
