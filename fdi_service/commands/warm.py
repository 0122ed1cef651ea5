"""Compile every kernel into the numba cache, so the daemon's first start does not.

    python -m fdi_service.commands.warm

An install tool, kept beside the commands because it drives the simulator and a replay, which
the estimation (pure numpy and its kernels) does not import.

Run at install time (deploy/install-onboard.sh, deploy/setup-venv.sh) as, or with the cache
directory of, the user the service runs as: the systemd unit points NUMBA_CACHE_DIR at its
CacheDirectory (/var/cache/fdi-service/numba). Without NUMBA_CACHE_DIR the cache goes to the
user's cache directory (``kernel_cache.cache_dir``), never beside a read-only install. Building a
supervisor compiles (or loads) its kernels: their types depend neither on the configuration
nor on the number of runs, so the daemon's single-run supervisor compiles what a Monte Carlo
batch loads; replaying a few seconds of a simulator .tlog compiles the fast log path's
(fdi_service.ingest), and the Monte Carlo's plain OKF (``plain_okf``) is compiled beside it on
two steps of zeros. The supervisor and the rest compile in a process each, one after the other
(``PARTS``; the supervisor in a child process, the rest in this one): numba and LLVM keep what a
process compiled in memory, so apart the peak is the larger part's instead of the sum, and the
second part loads what the first one cached.
"""

from __future__ import annotations

import contextlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.estimation import kernel_cache

kernel_cache.set_numba_environment()  # before anything here imports numba


def _module_names(sources: tuple[Path, ...]) -> tuple[str, ...]:
    """The modules of kernel_cache's source files (estimation's and ingest's)."""
    return tuple(
        f"fdi_service.{'estimation' if p.parent == kernel_cache.HERE else 'ingest'}.{p.stem}"
        for p in sources
        if p.parent in (kernel_cache.HERE, kernel_cache.INGEST)
    )


_SUPERVISOR_MODULES = _module_names(kernel_cache.GROUPS["supervisor"])
# what each part compiles: what the progress lines call it, and the modules its kernels are in
# (the second part's: the plain OKF's and those of kernel_cache's "logs" group beyond the
# supervisor's; the two share a process, which saves a start and numba's import)
PARTS = {
    "supervisor": ("of the supervisor", _SUPERVISOR_MODULES),
    "logs": (
        "of the Monte Carlo's plain OKF and the fast log path",
        (
            "fdi_service.estimation.plain_okf",
            *(
                m
                for m in _module_names(kernel_cache.GROUPS["logs"])
                if m not in _SUPERVISOR_MODULES
            ),
        ),
    ),
}
PART_FLAG = "--part"


class PartFailed(RuntimeError):
    """A part's process ended with an error (its own message is on stderr above)."""


def warm(airframe: str = "zagi") -> float:
    """Compile or load every kernel, each part (``PARTS``) in a process of its own, one after
    the other (the last in this process); returns the seconds it took."""
    started = time.perf_counter()
    # the log path too, whatever [kernels] says
    env = dict(os.environ, **{kernel_cache.ENVIRONMENT: "compiled"})
    *apart, last = PARTS
    for part in apart:
        _part_apart(part, airframe, env)
    # the last part here: one process start fewer, and this process has compiled nothing yet
    try:
        _repairing(lambda: warm_part(last, airframe))
    except Exception as exc:
        raise PartFailed(f"compiling the kernels {PARTS[last][0]} failed: {exc!r}") from exc
    return time.perf_counter() - started


def _part_apart(part: str, airframe: str, env: dict[str, str]) -> None:
    """``warm_part`` in a process of its own."""
    command = [sys.executable, "-m", "fdi_service.commands.warm", PART_FLAG, part, airframe]
    code = subprocess.run(command, env=env).returncode
    if code:
        raise PartFailed(f"compiling the kernels {PARTS[part][0]} failed (exit code {code})")


def warm_part(part: str, airframe: str) -> None:
    """Compile or load the kernels of one part, with progress lines, and say how long it took
    and its peak memory."""
    from fdi_service.estimation.supervisor import BatchSupervisor
    from fdi_service.model import load_model

    started = time.perf_counter()
    os.environ[kernel_cache.ENVIRONMENT] = "compiled"  # the log path too, whatever [kernels] says
    what, modules = PARTS[part]
    with _progress(_dispatchers(list(modules)), what):
        model = load_model(airframe)
        if part == "supervisor":
            BatchSupervisor(model)  # the daemon, replay
            BatchSupervisor(model, runs=2)  # evaluate's batches: the same types, loaded
        else:
            warm_plain_okf(model)
            warm_log_path()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    seconds = time.perf_counter() - started
    _write(f"kernels {what}: {seconds:.1f} s, peak {peak_mb:.0f} MB")


def warm_plain_okf(model) -> None:
    """Two steps of one run of the plain OKF (``evaluate``'s yardstick for the RMSE)."""
    from fdi_service.estimation.plain_okf import plain_okf_estimates

    z, u = np.zeros((2, 1, model.n_measurements)), np.zeros((2, 1, model.n_inputs))
    plain_okf_estimates(z, u, model.A, model.B, model.H, model.R, model.process_noise)


def warm_log_path() -> None:
    """A 3 s simulator flight written as a .tlog and replayed by the batch route."""
    from fdi_service.replay import replay_log
    from sim_bridge.cli import main as sim_main

    with tempfile.TemporaryDirectory() as folder:
        tlog = Path(folder) / "warm.tlog"
        sim_main(
            ["run", "--fast", "--udp", "off", "--quiet", "--duration", "3", "--tlog", str(tlog)]
        )
        replay_log(tlog)


def _write(text: str) -> None:
    """A progress line to whoever started us; once they have gone, compile on in silence."""
    with contextlib.suppress(OSError, ValueError):
        print(text, flush=True)


def _dispatchers(modules: list[str]) -> int:
    """How many kernels the modules define (the progress lines' total)."""
    from numba.core.registry import CPUDispatcher

    total = 0
    for name in modules:
        module = __import__(name, fromlist=["_"])
        total += sum(isinstance(value, CPUDispatcher) for value in vars(module).values())
    return total


@contextlib.contextmanager
def _progress(total: int, what: str) -> Iterator[None]:
    """A line "compiling kernels WHAT (n/total)..." as kernels compile, at most one every
    ``PROGRESS_S`` seconds; a kernel loaded from the cache says nothing."""
    from numba.core import event

    done: set[str] = set()
    last = [time.monotonic()]
    _write(f"compiling kernels {what} (0/{total})...")

    class Progress(event.Listener):
        def on_start(self, ev: Any) -> None:
            pass

        def on_end(self, ev: Any) -> None:
            name = ev.data["dispatcher"].py_func.__qualname__
            if name not in done:
                done.add(name)
                if time.monotonic() - last[0] >= kernel_cache.PROGRESS_S:
                    last[0] = time.monotonic()
                    _write(f"compiling kernels {what} ({min(len(done), total)}/{total})...")

    with event.install_listener("numba:compile", Progress()):
        yield


def _compile(group: str) -> None:
    """Compile (or load) the group's kernels, with progress lines. The log path's group first
    compiles the supervisor's in a process of its own (as ``warm`` does: the peak is then the
    larger part's), then the log path's here."""
    if group == "logs":
        _part_apart("supervisor", "zagi", dict(os.environ))
    modules = list(_module_names(kernel_cache.GROUPS[group]))
    with _progress(_dispatchers(modules), "in the background"):
        from fdi_service.estimation.supervisor import BatchSupervisor
        from fdi_service.model import load_model

        BatchSupervisor(load_model("zagi"))  # the single-run supervisor: daemon, replay
        if group == "logs":
            warm_log_path()


REPAIRS = 20  # kernels whose cache files may each fail to load once in a compile


def _compile_repairing(group: str) -> None:
    """:func:`_compile`, repairing (:func:`_repairing`)."""
    _repairing(lambda: _compile(group))


def _repairing(compile_: Callable[[], None]) -> None:
    """``compile_()``; a kernel whose cache files numba reads but cannot rebuild code from
    (well-formed, but not what it wrote) has its index file dropped, and the compile goes on,
    making that kernel anew."""
    for _ in range(REPAIRS):
        try:
            compile_()
            return
        except Exception as exc:
            index = kernel_cache.failing_index(exc)
            if index is None or not index.exists():
                raise
            index.unlink()
            _write(f"dropped {index.name} (numba could not load it): compiling that kernel anew")
    compile_()


def background_compile(argv: list[str]) -> int:
    """The background compile: one group at a time per cache (a lock), then its stamp."""
    if len(argv) != 1 or argv[0] not in kernel_cache.GROUPS:
        groups = ",".join(kernel_cache.GROUPS)
        print(f"usage: python -m fdi_service.commands.warm [{{{groups}}}]", file=sys.stderr)
        return 2
    group = argv[0]
    os.environ[kernel_cache.ENVIRONMENT] = "compiled"  # the replay that compiles the log path, too
    os.nice(10)
    folder = kernel_cache.cache_dir()
    started = time.perf_counter()
    with kernel_cache.compiling():
        if kernel_cache.ready(group):
            return 0
        dropped = kernel_cache.drop_unreadable(group)  # this install's files only
        if dropped:
            _write(f"dropped {dropped} unreadable kernel cache files from {folder}")
        _compile_repairing(group)
        kernel_cache.mark_ready(("supervisor", "logs") if group == "logs" else (group,))
    seconds = time.perf_counter() - started
    _write(f"kernels compiled into {folder} in {seconds:.0f} s; the next start uses them")
    return 0


def main(argv: list[str] | None = None) -> int:
    """No argument: compile every kernel. ``GROUP``: the background compile a run under
    ``[kernels] auto`` starts (``kernel_cache.compile_in_background``)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == PART_FLAG:
        if len(argv) != 3 or argv[1] not in PARTS:
            print(f"usage: {PART_FLAG} {{{','.join(PARTS)}}} AIRFRAME", file=sys.stderr)
            return 2
        _repairing(lambda: warm_part(argv[1], argv[2]))
        return 0
    if argv:
        return background_compile(argv)
    folder = kernel_cache.cache_dir()
    reason = kernel_cache.unwritable(folder)
    if reason is not None:
        print(
            f"numba cache {folder} cannot be written ({reason}): nothing compiled",
            file=sys.stderr,
        )
        return 1
    with kernel_cache.compiling():  # taken before the first line: see deploy/test.sh
        try:
            seconds = warm()
        except PartFailed as exc:
            print(exc, file=sys.stderr)
            return 1
        kernel_cache.mark_ready()  # a run under [kernels] "auto" takes them from now on
    print(f"numba cache {kernel_cache.cache_dir()} ready ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
