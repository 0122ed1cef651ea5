"""Output paths checked before any work starts, so a typo costs one line, not a whole replay.

Each check raises :class:`OutputPathError` naming the option, the path and what is wrong; the
command line turns it into one line on stderr and exit code 2.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that cannot be written: ``option path: why``."""

    def __init__(self, option: str, path: str | Path, why: str) -> None:
        glue = "" if option.endswith(":") else " "  # "--rerun save:PATH", "--report PATH"
        super().__init__(f"{option}{glue}{path}: {why}")


def check_output_file(path: str | Path, option: str) -> Path:
    """``path`` can be created or replaced as a file: its folder exists and is writable."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(option, path, "is a folder, not a file")
    folder = path.parent
    if not folder.is_dir():
        why = "is not a folder" if folder.exists() else "does not exist"
        raise OutputPathError(option, path, f"folder {folder} {why}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputPathError(option, path, f"folder {folder} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputPathError(option, path, "exists and is not writable")
    _try_open(path, option)
    return path


def _try_open(path: Path, option: str) -> None:
    """Open ``path`` for appending and close it (removed again if it was not there): what the
    checks above cannot see (a folder that takes no files, such as /proc, a full disk; root
    passes every os.access) fails here, not after the work."""
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise OutputPathError(option, path, f"cannot be written ({exc.strerror})") from None
    if not existed:
        path.unlink(missing_ok=True)


def check_output_folder(path: str | Path, option: str) -> Path:
    """``path`` is a writable folder, or can be made one (its nearest existing parent is)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(option, path, "exists and is not a folder")
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise OutputPathError(option, path, f"{existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputPathError(option, path, f"folder {existing} is not writable")
    try:  # what os.access cannot see (a folder that takes no folders, such as /proc, as root)
        trial = tempfile.mkdtemp(prefix=".fdi-check-", dir=existing)
    except OSError as exc:
        raise OutputPathError(option, path, f"cannot be made ({exc.strerror})") from None
    os.rmdir(trial)
    return path
