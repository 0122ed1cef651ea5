"""Expensive inputs built once for the whole test run, across the xdist workers."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any


def shared(tmp_path_factory: Any, name: str, build: Callable[[], Any]) -> Any:
    """``build()``, built once for the whole test run and read by every module that asks.

    The xdist workers are separate processes, so the first to ask builds it under a file lock
    in the run's common temporary folder (the parent of the workers' own) and leaves it there
    as a pickle; the others wait on the lock and read it. Without xdist the run's own
    temporary folder holds it. For expensive inputs many modules share, never for what a test
    asserts about how it was built."""
    import fcntl
    import pickle

    root = shared_root(tmp_path_factory)
    done, lock = root / f"shared-{name}.pickle", root / f"shared-{name}.lock"
    with lock.open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # released when closed
        if done.is_file():
            return pickle.loads(done.read_bytes())
        value = build()
        part = done.with_suffix(".part")
        part.write_bytes(pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))
        part.replace(done)
        return value


def shared_root(tmp_path_factory: Any) -> Path:
    """The temporary folder of the whole run: every xdist worker's parent, else the run's own."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root
