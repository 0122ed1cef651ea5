"""`fdi-service replay LOG --report out.json [--rrd out.rrd] [--realtime] [--config FILE]`.

The command-line shell around :mod:`fdi_service.replay` (the driver): the same Monitor as the
live service, fed from a log; the report and the .rrd are written even when the replay is
interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from fdi_service.config import load_config, with_airframe
from fdi_service.outputs.paths import check_output_file
from fdi_service.outputs.report import summary, write_report
from fdi_service.provenance import for_config
from fdi_service.replay import ProgressBar, ReplayError, replay_log, replay_problem


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="run the monitor over a .tlog, DataFlash .bin or PX4 .ulg log",
        description="Replay a telemetry log (.tlog), an ArduPilot DataFlash log (.bin) or a PX4 "
        "ULog (.ulg) through the fault monitor and write a JSON report of its events and "
        "statistics.",
    )
    parser.add_argument("log", type=Path, help="the .tlog, .bin or .ulg file")
    parser.add_argument("--report", type=Path, help="write the JSON report here")
    parser.add_argument("--rrd", type=Path, help="also write a Rerun recording (.rrd) here")
    parser.add_argument(
        "--realtime", action="store_true", help="pace the replay at the log's own speed"
    )
    parser.add_argument("--config", type=Path, help="TOML file overriding the defaults")
    parser.add_argument(
        "--airframe",
        metavar="FILE|NAME",
        help="airframe to monitor (a bundled name such as zagi or carbonz, or a file made by "
        "fdi-service identify); overrides [airframe] name",
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="no progress bar even on a terminal"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fdi_service.monitor import make_monitor

    if not args.log.is_file():
        print(f"fdi-service replay: {args.log}: no such file", file=sys.stderr)
        return 1
    for option, path in (("--report", args.report), ("--rrd", args.rrd)):
        if path is not None:
            check_output_file(path, option)  # a typo costs one line, not a whole replay
    config = with_airframe(load_config(args.config), getattr(args, "airframe", None))
    monitor = make_monitor(config)
    provenance = for_config(config)
    sink = None
    if args.rrd is not None:
        from fdi_service.outputs.rerun_factory import rerun_logger_for

        sink = rerun_logger_for(
            monitor, config.get("rerun"), save=args.rrd, provenance=provenance, save_option="--rrd"
        )
    progress = None if args.no_progress or not sys.stderr.isatty() else ProgressBar(sys.stderr)
    try:
        result = replay_log(
            args.log,
            config,
            monitor=monitor,
            on_step=sink.log_step if sink else None,
            realtime=args.realtime,
            progress=progress,
            provenance=provenance,
        )
    except ReplayError as exc:
        print(f"fdi-service replay: {exc}", file=sys.stderr)
        return 1
    finally:
        if sink is not None:
            sink.close()
    if args.report is not None:
        write_report(args.report, result.report)
    print(summary(result.report, args.log.name))
    problems = result.report["stats"].get("airframe_problems") or []
    for problem in problems:
        print(f"fdi-service replay: {args.log.name}: {problem}", file=sys.stderr)
    for note in result.report["stats"].get("redundancy_problems") or []:  # the rest is tested
        print(f"fdi-service replay: {args.log.name}: {note}", file=sys.stderr)
    if args.report is not None:
        print(f"  report: {args.report}")
    if args.rrd is not None:
        print(f"  rerun: {args.rrd}  (open with: rerun {args.rrd})")
    if result.interrupted:
        return 130
    failure = replay_problem(result.report["stats"])  # monitored nothing: say why
    if failure is not None:
        print(f"fdi-service replay: {args.log}: {failure}", file=sys.stderr)
        return 1
    return 2 if problems else 0


def main(argv: list[str] | None = None) -> int:
    """Run the replay command alone (``python -m fdi_service.commands.replay``)."""
    parser = argparse.ArgumentParser(prog="fdi-service")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["replay", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
