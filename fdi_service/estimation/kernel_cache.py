"""Whether to run the compiled kernels, and compiling them without making anyone wait.

The compiled kernels (numba) make the same decisions as the numpy path with steps 8 to 25 times
cheaper (by the supervisor's state), but numba and LLVM cost a process more memory than the
whole numpy daemon, and on an empty cache the first use compiles for minutes. So this module,
which never imports numba, decides per process (``[kernels]`` in the configuration, or
``FDI_SERVICE_KERNELS``):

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
cache whose files cannot be read is repaired by the background compile (the unreadable index
files are dropped, so numba compiles those kernels again).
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
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from fdi_service.config import ConfigError, section_to_dataclass

MODES = ("numpy", "auto", "compiled")
ENVIRONMENT = "FDI_SERVICE_KERNELS"  # overrides [kernels] live and logs
HERE = Path(__file__).resolve().parent
INGEST = HERE.parent / "ingest"
# the modules whose kernels each group compiles (numba keys its cache by each source file)
SUPERVISOR_SOURCES = ("kernels.py", "step_kernels.py", "bank_kernels.py", "held_arguments.py")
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


def cache_dir() -> Path:
    """Where compiled kernels are cached (NUMBA_CACHE_DIR wins)."""
    explicit = os.environ.get("NUMBA_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fdi-service" / "numba"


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
    try:
        stamp = json.loads(stamp_path(group).read_text())
    except (OSError, ValueError):
        return False
    return stamp == fingerprint(group)


def mark_ready(groups: tuple[str, ...] = tuple(GROUPS)) -> None:
    """Stamp the groups as compiled into the cache (after compiling them all)."""
    for group in groups:
        path = stamp_path(group)
        temporary = path.with_suffix(".tmp")
        temporary.write_text(json.dumps(fingerprint(group)))
        temporary.replace(path)


def forget(group: str) -> None:
    """The group's kernels failed to load: drop its stamp (and of the groups holding it), so
    the next compile repairs the cache instead of trusting it."""
    for name, sources in GROUPS.items():
        if set(GROUPS[group]) <= set(sources):
            stamp_path(name).unlink(missing_ok=True)


def say_on_stderr(text: str) -> None:
    print(f"fdi-service: {text}", file=sys.stderr, flush=True)


_said: set[str] = set()  # what this process has said already (a monitor may be rebuilt)
_started: dict[str, subprocess.Popen] = {}  # background compiles this process started


def _say_once(key: str, text: str, say: Callable[[str], None]) -> None:
    if key not in _said:
        _said.add(key)
        say(text)


def use_compiled(
    config: Mapping[str, Any] | None, use: str, say: Callable[[str], None] = say_on_stderr
) -> bool:
    """Whether a run of kind ``use`` ("live" or "logs") takes the compiled kernels now;
    under "auto", a cache without them starts their compile in the background (once)."""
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
    if mode == "compiled" or ready(group):
        return True
    if settings.background:
        text = f"kernels not compiled yet in {folder}: running uncompiled (numpy) while they"
        _say_once(group, f"{text} compile in the background for the next start", say)
        compile_in_background(group, say)
    else:
        _say_once(group, f"kernels not compiled yet in {folder}: running uncompiled", say)
    return False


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
def drop_unreadable_indexes(folder: Path) -> int:
    """Remove the index files (``*.nbi``) numba could not read, nor the data files they name:
    numba then compiles those kernels again instead of failing on them. Needs numba (the
    indexes hold its types); returns how many were dropped."""
    import pickle

    import numba  # noqa: F401 -- the indexes' keys are numba types

    dropped = 0
    for index in folder.rglob("*.nbi"):
        try:
            with index.open("rb") as f:
                pickle.load(f)  # numba's version
                _, overloads = pickle.loads(f.read())
            for data in overloads.values():
                pickle.loads((index.parent / data).read_bytes())
        except Exception:  # anything numba would trip over
            index.unlink(missing_ok=True)
            dropped += 1
    return dropped
