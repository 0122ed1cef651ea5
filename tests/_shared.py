"""Expensive inputs built once for the whole test run, across the xdist workers.

The xdist workers are separate processes that share one temporary folder (the parent of each
worker's own, :func:`shared_root`). An entry there is named by what makes it (:func:`entry_key`:
the command line, the configuration, the digest of each input file's content), built by the
first process that asks under a file lock beside it, and only read by every later asker, which
waits on the lock while the first builds it. A test thus reads the same bytes whether its own
process built the entry or another did."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import pickle
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any


def file_digest(path: Path) -> str:
    """SHA-256 of a file's content: an entry made from a file is named by what it holds, so an
    input changed in place names another entry."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def entry_key(*parts: Any) -> str:
    """A short digest of ``parts`` (strings, numbers, lists, dicts and paths). A path stands
    for its string and, when it is a file, its content's digest."""

    def plain(value: Any) -> Any:
        if isinstance(value, Path):
            return [str(value), file_digest(value) if value.is_file() else None]
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if value is None or isinstance(value, (str, int, float, bool)):
            return value
        raise TypeError(f"entry_key: {type(value).__name__} is not a key part: {value!r}")

    text = json.dumps(plain(list(parts)), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def shared_root(tmp_path_factory: Any) -> Path:
    """The temporary folder of the whole run: every xdist worker's parent, else the run's own."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


@contextlib.contextmanager
def _held(lock: Path) -> Iterator[None]:
    """An exclusive lock on ``lock`` (created if absent), released when the block ends or the
    process dies: a second asker waits here while the first builds."""
    with lock.open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        yield


def shared_folder(
    tmp_path_factory: Any, name: str, key: tuple, build: Callable[[Path], None]
) -> Path:
    """A folder of files ``build(folder)`` writes, built once for the whole run for ``name``
    and ``key`` (:func:`entry_key`) and returned to every asker. Built in place (a path a
    file records stays true) and marked complete after ``build`` returns, so a build that
    raised leaves no entry and the next asker builds it again from an empty folder. Read the
    files; never write beside them (another module reads the same folder)."""
    folder = shared_root(tmp_path_factory) / f"shared-{name}-{entry_key(*key)}"
    complete = folder.with_name(folder.name + ".complete")
    with _held(folder.with_name(folder.name + ".lock")):
        if complete.is_file():
            return folder
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        build(folder)
        complete.touch()
        return folder


def shared(tmp_path_factory: Any, name: str, build: Callable[[], Any], key: tuple = ()) -> Any:
    """``build()``, built once for the whole run for ``name`` and ``key`` and kept as a pickle
    (:func:`shared_folder`) that each asker loads. For expensive inputs many modules share
    (arrays, fitted models, replays), never for what a test asserts about how it was built."""

    def keep(folder: Path) -> None:
        value = build()
        (folder / "value.pickle").write_bytes(pickle.dumps(value, pickle.HIGHEST_PROTOCOL))

    folder = shared_folder(tmp_path_factory, name, key, keep)
    return pickle.loads((folder / "value.pickle").read_bytes())


def shared_dialect(tmp_path_factory: Any) -> ModuleType:
    """The FDI MAVLink dialect, generated once a run into a cache folder of the run's (not the
    user's cache) for the modules that build their frames with it: each would otherwise run
    mavgen into a fresh folder of its own. Keyed by the shipped fdi.xml's content and the
    pymavlink whose definitions it includes."""
    import pymavlink

    from fdi_service.mavlink import dialect

    key = (dialect.xml_path(), pymavlink.__version__)
    folder = shared_folder(tmp_path_factory, "dialect", key, _generate)
    return dialect.load(folder)


def _generate(cache: Path) -> None:
    """mavgen's dialect into ``cache`` (:func:`shared_dialect`'s entry)."""
    from fdi_service.mavlink import dialect

    dialect.load(cache)
