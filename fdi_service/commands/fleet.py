"""`fdi-service fleet PATH... --out DIR [--airframe F] [--workers N] [--dask ADDRESS] [--resume]`.

The command-line shell around :mod:`fdi_service.fleet`: finds the logs, replays them on local
processes or a Dask cluster, writes DIR/flights.parquet and DIR/events.parquet, prints a summary.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from fdi_service.config import load_config
from fdi_service.replay import ProgressBar


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "fleet",
        help="replay every log under the paths (locally or on Dask) into Parquet tables",
        description="Find every .tlog, .bin and .ulg under PATH..., replay each through the "
        "monitor (scored against <name>.truth.json beside it when there is one) and write "
        "DIR/flights.parquet (one row a log) and DIR/events.parquet (one row an event).",
    )
    parser.add_argument("paths", nargs="+", type=Path, metavar="PATH", help="logs or folders")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument("--airframe", metavar="F", help="airframe name or TOML file for all logs")
    parser.add_argument("--config", type=Path, help="TOML file overriding the defaults")
    parser.add_argument(
        "--workers",
        type=int,
        default=max(1, len(os.sched_getaffinity(0))),
        metavar="N",
        help="local worker processes (default: the cores this process may use)",
    )
    parser.add_argument(
        "--dask", metavar="ADDRESS", help="run on this dask.distributed scheduler (tcp://H:8786)"
    )
    parser.add_argument(
        "--resume", action="store_true", help="skip logs whose SHA-256 is already in DIR"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fdi_service.config import with_airframe
    from fdi_service.fleet.discover import FleetError
    from fdi_service.fleet.runner import run_fleet
    from fdi_service.fleet.summary import summary

    config = with_airframe(load_config(args.config), args.airframe)
    bar = None if args.no_progress or not sys.stderr.isatty() else ProgressBar(sys.stderr)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.update(done / max(total, 1))

    try:
        result = run_fleet(
            args.paths, args.out, config, args.workers, args.dask, args.resume, progress
        )
    except FleetError as exc:
        print(f"fdi-service fleet: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    print(summary(result))
    print(f"  tables: {args.out / 'flights.parquet'} ({result.total_rows} rows), "
          f"{args.out / 'events.parquet'}")  # fmt: skip
    return 0
