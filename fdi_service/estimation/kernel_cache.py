"""Whether to run the compiled kernels, and compiling them without making anyone wait.

The compiled kernels (numba) make the same decisions as the numpy path with steps 8 to 25 times
cheaper (by the supervisor's state), but numba and LLVM cost a process more memory than the
whole numpy daemon, and on an empty cache the first use compiles for over a minute. So this module,
which imports numba only where the compiled kernels are to be taken (to check their cache
files), decides per process (``[kernels]`` in the configuration, or ``FDI_SERVICE_KERNELS``):

- ``numpy``: the numpy supervisor and the message-by-message log path; numba is never loaded.
- ``auto``: the compiled kernels if the cache holds them for this machine (a stamp written when
  they were compiled: numba's version, the Python, the CPU and every kernel source's size and
  time, as numba keys its cache), else numpy for this run while a separate, niced process
  (``python -m fdi_service.commands.warm GROUP``) compiles them for the next start.
  That process holds its own GIL and memory, so the monitor's loop and its alerts never wait.
  A run does not switch to the compiled supervisor when the compile finishes: loading numba
  and the kernels blocks the loop for about a second, and the numpy step is cheap at the
  airframe's rate; the next start uses them.
- ``compiled``: the compiled kernels, compiled first if need be (batch work).

A cache directory that cannot be written (a read-only install, a full disk) leaves numba
nothing to load or save: the monitor runs uncompiled and says so once. A cache from another
numba version or CPU fails the stamp, so it is treated as empty: numpy now, compiled in the
background (numba itself ignores another version's files and keys compiled code by CPU). A
stamped cache whose files numba cannot read (corrupt, truncated) would raise inside numba when
a kernel first loads, so before any does the group's index files are read as numba reads them
(with the data files changed since the stamp recorded them) and the unreadable ones dropped
(:func:`drop_unreadable`; numba then compiles those kernels again): under ``compiled`` at once,
under ``auto`` by the background compile while this run goes on uncompiled
(:func:`load_failed`, also what a load that still fails calls: files numba reads but cannot
rebuild code from). The background compile drops such a kernel's index file when numba fails
on it (:func:`failing_index`) and makes that kernel anew.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from fdi_service.config import ConfigError, section_to_dataclass

MODES = ("numpy", "auto", "compiled")
ENVIRONMENT = "FDI_SERVICE_KERNELS"  # overrides [kernels] live and logs
HERE = Path(__file__).resolve().parent
INGEST = HERE.parent / "ingest"
# the modules whose kernels each group compiles (numba keys its cache by each source file)
SUPERVISOR_SOURCES = (
    "kernels.py", "step_kernels.py", "bank_kernels.py", "held_arguments.py", "fused_step.py"
)  # fmt: skip
GROUPS: dict[str, tuple[Path, ...]] = {
    "supervisor": tuple(HERE / name for name in SUPERVISOR_SOURCES),
    "logs": tuple(HERE / name for name in SUPERVISOR_SOURCES)
    + tuple(INGEST / name for name in ("batch_kernel.py", "tlog_scan.py", "tlog_fast.py")),
}
USES = {"live": "supervisor", "logs": "logs"}  # what each kind of run needs compiled
# numba keeps each source file's kernels apart by the file's path; so do the stamps, as one
# cache may serve several installs (a virtualenv and a checkout)
STAMP = "fdi-service-{group}-" + hashlib.sha256(str(HERE).encode()).hexdigest()[:12] + ".json"
PROGRESS_S = 10.0  # the background compile's progress lines, at most one this often
LOCK = "fdi-service-compile.lock"  # held by whoever compiles into the cache
COMPILING = "FDI_SERVICE_COMPILING"  # set in the compile's processes (see compiling)
# the stamp's record of the data files as compiled: unpickling all of them (58 MB) to check
# them costs a process about 0.4 s, a stat of each next to nothing
FILES = "files"


def cache_dir() -> Path:
    """Where compiled kernels are cached (NUMBA_CACHE_DIR wins)."""
    explicit = os.environ.get("NUMBA_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fdi-service" / "numba"


def set_numba_environment() -> None:
    """numba's settings for this process, unless the environment gives them: the cache in
    :func:`cache_dir` and LLVM's optimisation level 1. numba reads them once, when it is first
    imported, so whatever imports numba here calls this first: a numba loaded before would
    cache every kernel compiled in this process beside its source, and load none from the
    cache. Level 1, not numba's default 3: numba links each kernel's callees into it and
    optimises the whole again, so the level weighs on every layer of the fused step's kernel
    tree; level 1 keeps the inlining and the loops of 9x9 products fast (measured in
    docs/figures.md). The level is not part of numba's cache key: a kernel cached at another
    level loads as it is."""
    os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_dir()))
    os.environ.setdefault("NUMBA_OPT", "1")


@dataclasses.dataclass(frozen=True)
class KernelsConfig:
    """``[kernels]``: which path each kind of run takes (see the module docstring)."""

    live: str = "numpy"  # fdi-service run
    logs: str = "auto"  # replay and everything that replays a log
    background: bool = True  # "auto" compiles what is missing in a separate process

    def validate(self) -> None:
        for key in ("live", "logs"):
            value = getattr(self, key)
            if value not in MODES:
                raise ConfigError(f"kernels.{key}", value, f"must be one of {', '.join(MODES)}")

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> KernelsConfig:
        section = dict((config or {}).get("kernels", {}))
        override = os.environ.get(ENVIRONMENT)
        if override:
            if override not in MODES:
                raise ConfigError(ENVIRONMENT, override, f"must be one of {', '.join(MODES)}")
            section["live"] = section["logs"] = override
        return section_to_dataclass(cls, section, "kernels")


PROBE_BYTES = 1 << 16  # about one compiled kernel's file: a full disk refuses it


def unwritable(folder: Path) -> str | None:
    """Why numba could not save compiled code in ``folder`` (None: it can): the folder is
    made if missing and a file of a kernel's size written to disk and removed in it (numba
    itself only checks that an empty file can be made, which a full disk still allows)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder) as probe:
            probe.write(bytes(PROBE_BYTES))
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def _cpu() -> str:
    """What numba's compiled code depends on of this machine: the CPU's model and flags (as
    /proc/cpuinfo gives them), and the CPU numba is told to target, if any."""
    lines = []
    with (
        contextlib.suppress(OSError),
        open("/proc/cpuinfo", encoding="utf-8", errors="replace") as info,
    ):
        for line in info:
            if not line.strip():
                break  # the first processor is enough
            if line.startswith(("model name", "flags", "Features", "CPU part")):
                lines.append(line.strip())
    lines += [platform.machine(), platform.processor()]
    lines += [os.environ.get(key, "") for key in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")]
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()[:16]


def fingerprint(group: str) -> dict[str, Any]:
    """What the group's compiled kernels were made for: a stamp that differs on anything
    that makes numba's cache miss (its version, the Python, the CPU, a kernel source)."""
    try:
        numba_version = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        numba_version = None
    sources = {}
    for path in GROUPS[group]:
        stat = path.stat()
        sources[path.name] = [stat.st_mtime, stat.st_size]
    return {
        "numba": numba_version,
        "python": sys.version.split()[0],
        "cpu": _cpu(),
        "sources": sources,
    }


def stamp_path(group: str, folder: Path | None = None) -> Path:
    return (cache_dir() if folder is None else folder) / STAMP.format(group=group)


def ready(group: str) -> bool:
    """Whether the cache holds the group's kernels for this machine and these sources."""
    stamp = _stamp(group)
    return {k: v for k, v in stamp.items() if k != FILES} == fingerprint(group)


def _stamp(group: str) -> dict[str, Any]:
    try:
        stamp = json.loads(stamp_path(group).read_text())
    except (OSError, ValueError):
        return {}
    return stamp if isinstance(stamp, dict) else {}


def mark_ready(groups: tuple[str, ...] = tuple(GROUPS)) -> None:
    """Stamp the groups as compiled into the cache (after compiling them all), with the size
    and time of each of their data files, which :func:`drop_unreadable` then trusts unread."""
    for group in groups:
        path = stamp_path(group)
        temporary = path.with_suffix(".tmp")
        temporary.write_text(json.dumps({**fingerprint(group), FILES: _data_files(group)}))
        temporary.replace(path)


def _data_files(group: str) -> dict[str, list[int]]:
    """Each of the group's numba data files (``*.nbc``) in the cache: its size and mtime_ns."""
    files = {}
    for source in GROUPS[group]:
        for data in sorted(numba_folder(source).glob(f"{source.stem}.*.nbc")):
            stat = data.stat()
            files[str(data)] = [stat.st_size, stat.st_mtime_ns]
    return files


def forget(group: str) -> None:
    """The group's kernels failed to load: drop its stamp and those of the groups sharing a
    source with it (their files may be the broken ones), so the next compile repairs the cache
    instead of trusting it."""
    for name, sources in GROUPS.items():
        if set(GROUPS[group]) & set(sources):
            stamp_path(name).unlink(missing_ok=True)


def say_on_stderr(text: str) -> None:
    print(f"fdi-service: {text}", file=sys.stderr, flush=True)


_said: set[str] = set()  # what this process has said already (a monitor may be rebuilt)
_started: dict[str, subprocess.Popen] = {}  # background compiles this process started
_awaited: set[str] = set()  # groups whose compile in progress elsewhere this process waited out
_background: dict[str, bool] = {}  # per group, whether [kernels] lets a failed load repair it
_checked: set[str] = set()  # groups whose cache files this process has read once already


def _say_once(key: str, text: str, say: Callable[[str], None]) -> None:
    if key not in _said:
        _said.add(key)
        say(text)


@contextlib.contextmanager
def compiling() -> Iterator[None]:
    """Held while this process compiles into the cache (``fdi_service.commands.warm``): one
    compile at a time per cache; another waits for it (:func:`await_compile`), then finds the
    kernels there instead of compiling them a second time beside it."""
    import fcntl

    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process compiling: wait for it
        # the compile's own steps, here and in its child processes, must not wait for it
        os.environ[COMPILING] = "1"
        try:
            yield  # the lock is released when the file is closed
        finally:
            os.environ.pop(COMPILING, None)


def await_compile(say: Callable[[str], None] = say_on_stderr) -> None:
    """Return once no process is compiling into the cache (at once when none is): whoever
    would load the kernels next then loads what that compile made. Says so once if it waits."""
    import fcntl

    path = cache_dir() / LOCK
    if os.environ.get(COMPILING) or not path.is_file():
        return  # this is the compile (or a part of it), or nobody has ever compiled here
    try:
        lock = open(path, "a")  # noqa: SIM115 -- closed below, whatever happens
    except OSError:
        return  # a cache this process cannot write: nothing compiles into it from here
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            _say_once("await", f"waiting for the kernels being compiled into {path.parent}", say)
            fcntl.flock(lock, fcntl.LOCK_SH)


def use_compiled(
    config: Mapping[str, Any] | None, use: str, say: Callable[[str], None] = say_on_stderr
) -> bool:
    """Whether a run of kind ``use`` ("live" or "logs") takes the compiled kernels now;
    under "auto", a cache without them starts their compile in the background (once); under
    "compiled", a compile in progress in another process is waited for, not repeated."""
    settings = KernelsConfig.from_config(config)
    mode = getattr(settings, use)
    if mode == "numpy":
        return False
    folder = cache_dir()
    reason = unwritable(folder)
    if reason is not None:
        _say_once(
            "unwritable",
            f"numba cache {folder} cannot be written ({reason}): running uncompiled (numpy)",
            say,
        )
        return False
    group = USES[use]
    _background[group] = settings.background
    if mode == "compiled":
        if group not in _awaited and not ready(group):
            await_compile(say)  # a compile in progress elsewhere: take what it makes
        _awaited.add(group)
        dropped = drop_unreadable(group)
        if dropped:
            text = f"dropped {dropped} unreadable kernel cache files from {folder}: compiling"
            _say_once(f"dropped-{group}", f"{text} those kernels again", say)
        return True
    if ready(group):
        dropped = drop_unreadable(group)
        if not dropped:
            return True
        load_failed(group, f"{dropped} unreadable files dropped", say)
        return False
    if settings.background:
        text = f"kernels not compiled yet in {folder}: running uncompiled (numpy) while they"
        _say_once(group, f"{text} compile in the background for the next start", say)
        compile_in_background(group, say)
    else:
        _say_once(group, f"kernels not compiled yet in {folder}: running uncompiled", say)
    return False


def load_failed(
    group: str,
    why: str,
    say: Callable[[str], None] = say_on_stderr,
    instead: str = "running uncompiled",
) -> None:
    """The group's compiled kernels cannot be loaded from a stamped cache (``why``): say so
    once, with what the caller does ``instead``, drop the stamp and, as ``[kernels]
    background`` says, start the compile that repairs the cache."""
    text = f"compiled kernels failed to load from {cache_dir()} ({why})"
    _say_once(f"failed-{group}", f"{text}: {instead}", say)
    _said.add(group)  # and not again as "not compiled yet" by a monitor built after this one
    forget(group)
    if _background.get(group, True):
        compile_in_background(group, say)


def raised_by_numba_cache(exc: BaseException) -> bool:
    """Whether ``exc`` was raised while numba loaded compiled code from its cache (a corrupt
    or unreadable file), not by the kernel's own work."""
    tb = exc.__traceback__
    while tb is not None:
        name = tb.tb_frame.f_code.co_filename.replace(os.sep, "/")
        if name.endswith("numba/core/caching.py"):
            return True
        tb = tb.tb_next
    return False


def failing_index(exc: BaseException) -> Path | None:
    """The index file numba's cache loader was reading when ``exc`` was raised (None: not
    raised there), from the loader's own frames."""
    found = None
    tb = exc.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_code.co_filename.replace(os.sep, "/").endswith("numba/core/caching.py"):
            owner = frame.f_locals.get("self")
            owner = getattr(owner, "_cache_file", owner)  # the Cache holds its IndexDataCacheFile
            index = getattr(owner, "_index_path", None)
            found = Path(index) if index else found
        tb = tb.tb_next
    return found


def compile_in_background(group: str, say: Callable[[str], None] = say_on_stderr) -> None:
    """Start ``python -m fdi_service.commands.warm GROUP``, niced, in its own
    session (a replay that ends first leaves it to finish for the next start); its progress
    lines are relayed to ``say`` by a daemon thread while this process lives."""
    if group in _started:
        return
    process = subprocess.Popen(
        [sys.executable, "-m", "fdi_service.commands.warm", group],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        env=dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir())),
    )
    _started[group] = process
    relay = threading.Thread(target=_relay, args=(process, say), daemon=True)
    relay.start()


def _relay(process: subprocess.Popen, say: Callable[[str], None]) -> None:
    assert process.stdout is not None
    for line in process.stdout:
        say(line.rstrip())
    if process.wait():
        say(f"background compile failed (exit {process.returncode}): staying uncompiled")


# ------------------------------------------------------------------ repairing a cache
def numba_folder(source: Path, folder: Path | None = None) -> Path:
    """Where numba caches the kernels of ``source`` under the cache directory ``folder``: a
    subfolder named by the source's folder and the SHA-1 of its absolute path, as numba's
    cache locator for an explicit NUMBA_CACHE_DIR names it."""
    parent = os.path.dirname(os.path.abspath(source))
    name = f"{os.path.basename(parent)}_{hashlib.sha1(parent.encode()).hexdigest()}"
    return (cache_dir() if folder is None else folder) / name


def _readable(
    index: Path, source: Path | None = None, trusted: Mapping[str, Any] | None = None
) -> bool:
    """Whether numba can read the index file and every data file it names (as it unpickles
    them; building the code from them is numba's own, later step). An index of another
    version of ``source`` is not read further: numba ignores it too (it stamps an index with
    the source's SHA-256, older numbas with its time and size). A data file whose size and
    mtime_ns are as ``trusted`` records them (the stamp's, written when it was compiled) is
    not read: only a file changed since can have been broken. Imports numba: the index holds
    its types."""
    import pickle

    set_numba_environment()
    import numba

    try:
        with index.open("rb") as f:
            if pickle.load(f) != numba.__version__:
                return True  # another numba's: numba ignores it and overwrites it
            stamp, overloads = pickle.loads(f.read())
        if source is not None and stamp not in _source_stamps(source):
            return True  # another version of the source's: numba ignores it likewise
        for data in overloads.values():
            if not _unchanged(index.parent / data, trusted or {}):
                pickle.loads((index.parent / data).read_bytes())
    except Exception:  # anything numba would trip over
        return False
    return True


def _source_stamps(source: Path) -> tuple[Any, ...]:
    """What numba stamps an index of ``source`` with, in the forms its versions use."""
    stat = source.stat()
    return hashlib.sha256(source.read_bytes()).digest(), (stat.st_mtime, stat.st_size)


def _unchanged(data: Path, trusted: Mapping[str, Any]) -> bool:
    try:
        stat = data.stat()
    except OSError:
        return False
    return trusted.get(str(data)) == [stat.st_size, stat.st_mtime_ns]


def _drop(indexes: list[tuple[Path, Path | None]], trusted: Mapping[str, Any] | None = None) -> int:
    """Remove the unreadable ones of ``indexes`` (each with its source file, if known; numba
    then compiles those kernels again instead of failing on them); returns how many."""
    dropped = 0
    for index, source in indexes:
        if not _readable(index, source, trusted):
            index.unlink(missing_ok=True)
            dropped += 1
    return dropped


def drop_unreadable(group: str) -> int:
    """:func:`drop_unreadable_indexes` for the group's own source files in the cache only
    (a shared cache holds other installs' kernels too); once per process and cache (numba
    keeps what it has loaded, and a monitor may be built many times)."""
    key = f"{cache_dir()}:{group}"
    if key in _checked:
        return 0
    _checked.add(key)
    indexes = []
    for source in GROUPS[group]:
        indexes += [(i, source) for i in sorted(numba_folder(source).glob(f"{source.stem}.*.nbi"))]
    stamp = _stamp(group)
    trusted = stamp.get(FILES) if ready(group) else None  # a stale stamp's record is not
    return _drop(indexes, trusted if isinstance(trusted, dict) else None)


def drop_unreadable_indexes(folder: Path) -> int:
    """Remove every index file (``*.nbi``) under ``folder`` numba could not read, nor the data
    files it names; returns how many were dropped."""
    return _drop([(index, None) for index in sorted(folder.rglob("*.nbi"))])
