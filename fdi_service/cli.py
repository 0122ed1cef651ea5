"""`fdi-service` command line: one subcommand per module in fdi_service/commands/."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from fdi_service.threads import single_threaded_defaults

single_threaded_defaults()  # before anything imports numpy (fdi_service.threads says why)

from fdi_service.config import ConfigError  # noqa: E402
from fdi_service.outputs.paths import OutputPathError  # noqa: E402
from fdi_service.provenance import package_version  # noqa: E402

COMMANDS = ("run", "replay", "identify", "score", "fleet", "demo", "reproduce", "evaluate", "bench")


def build_parser(commands: Sequence[str] = COMMANDS) -> argparse.ArgumentParser:
    """The parser of ``commands``: each one's module is imported to add its own, so a run of
    one command imports only what it needs (the daemon none of the batch work)."""
    parser = argparse.ArgumentParser(
        prog="fdi-service",
        description="Onboard sensor/actuator fault detection and isolation (RAKF) over MAVLink.",
    )
    parser.add_argument("--version", action="version", version=f"fdi-service {package_version()}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in commands:
        module = importlib.import_module(f"fdi_service.commands.{name}")
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--version"]:  # at once, without loading the commands and the estimator
        print(f"fdi-service {package_version()}")
        return 0
    named = argv[0] if argv and argv[0] in COMMANDS else None
    parser = build_parser((named,) if named else COMMANDS)
    args = parser.parse_args(argv)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at exit
        return code
    except (ConfigError, OutputPathError) as exc:
        print(f"fdi-service: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `fdi-service ... | head`: the reader left, which is not an error
        _silence_stdout()
        return 141  # 128 + SIGPIPE, what a shell reports for a command killed by a closed pipe


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's exit-time flush cannot raise again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
