"""A command line run in the test's own process: its exit code and what it printed.

For tests about a command's answer (its exit code, its one line on stderr, its output), not
about its process: the interpreter's start-up and the command's imports are then paid once a
worker instead of once a test. Each command the README gives keeps at least one test that runs
it as a real subprocess.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Sequence
from typing import Any


def in_process(
    main: Callable[[list[str]], int], argv: Sequence[str], capfd: Any
) -> subprocess.CompletedProcess:
    """``main(argv)`` as a finished process would give it: the code it returned (or an
    argparse ``SystemExit``'s), and what it wrote to stdout and stderr, read by pytest's
    ``capfd`` at the file descriptors, so C code and redirected streams are caught too."""
    capfd.readouterr()  # what the test printed before is not the command's
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse's usage errors (2) and --help (0)
        code = exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(list(argv), code, out, err)
