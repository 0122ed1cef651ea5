"""Find the logs under the given paths, and the truth file beside each."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

LOG_SUFFIXES = (".tlog", ".bin", ".ulg")
TRUTH_SUFFIX = ".truth.json"


class FleetError(ValueError):
    """Input the fleet command cannot use at all (a path that does not exist, no logs)."""


def find_logs(paths: Iterable[str | Path]) -> list[Path]:
    """Every .tlog, .bin and .ulg file at or under ``paths`` (absolute, sorted, no duplicates)."""
    found: set[Path] = set()
    for raw in paths:
        path = Path(raw)
        if path.is_file():
            found.add(path.resolve())
        elif path.is_dir():
            found.update(
                p.resolve()
                for p in path.rglob("*")
                if p.is_file() and p.suffix.lower() in LOG_SUFFIXES
            )
        else:
            raise FleetError(f"{path}: no such file or directory")
    return sorted(found)


def truth_path(log: Path) -> Path:
    """``<name>.truth.json`` beside ``<name>.<suffix>``."""
    return log.with_name(log.stem + TRUTH_SUFFIX)


def load_truth(log: Path) -> dict[str, Any] | None:
    """The truth beside ``log``, None if there is none; ValueError naming a bad file."""
    from fdi_service.evaluation.scoring import read_truth

    path = truth_path(log)
    if not path.is_file():
        return None
    truth, problem = read_truth(path)
    if problem:
        raise ValueError(f"truth {path.name}: {problem}")
    if "failure_type" not in truth:
        raise ValueError(f"truth {path.name}: no failure_type (expected the ALFA truth format)")
    return truth
