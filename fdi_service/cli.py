"""`fdi-service` command line: one subcommand per module in fdi_service/commands/."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fdi_service.config import ConfigError

COMMANDS = ("run", "replay", "identify", "score", "fleet", "demo", "reproduce", "evaluate", "bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fdi-service",
        description="Onboard sensor/actuator fault detection and isolation (RAKF) over MAVLink.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(f"fdi_service.commands.{name}")
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"fdi-service: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
