"""The daemon on an empty numba cache monitors from its first step: a simulator log streamed at
its own pace over loopback UDP, `fdi-service run` started on a new, empty NUMBA_CACHE_DIR
(and on one that cannot be written), its first FDI_STATUS received on a socket of ours.

The bound is generous, not a timing target: ``python -m fdi_service.evaluation.bench_startup
--empty-cache`` measures the figure. Every process is stopped in a finally block by its pid.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from fdi_service.evaluation.bench_startup import (
    FDI_STATUS_ID,
    fed_daemon,
    message_id,
    tlog_frames,
)
from tests.integration._replay_support import make_sim_log

pytestmark = [pytest.mark.e2e, pytest.mark.network]
BOUND_S = 60.0  # far above the measured first step (see the module docstring)


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> list[tuple[float, bytes]]:
    tlog, _ = make_sim_log(tmp_path_factory.mktemp("sim"), "stream", duration=80.0)
    return tlog_frames(tlog.read_bytes())


def _first_status(frames, env: dict[str, str], *extra: str) -> tuple[float | None, str, bool]:
    """Seconds to the first FDI_STATUS (None: none within BOUND_S), the daemon's stderr, and
    whether numba's LLVM was loaded in it when the FDI_STATUS came."""
    first, llvm = None, False
    with fed_daemon(frames, *extra, env=env, capture_stderr=True) as daemon:
        proc, rx = daemon.proc, daemon.rx
        while first is None and time.perf_counter() - daemon.t0 < BOUND_S:
            assert proc.poll() is None, proc.communicate()[1]
            rx.settimeout(0.5)
            try:
                data = rx.recv(65536)
            except TimeoutError:
                continue
            if message_id(data) == FDI_STATUS_ID:
                first = time.perf_counter() - daemon.t0
                llvm = "libllvmlite" in Path(f"/proc/{proc.pid}/maps").read_text()
    return first, daemon.stderr, llvm


def _env(cache: Path, kernels: str | None = None) -> dict[str, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONUNBUFFERED="1")
    env.pop("FDI_SERVICE_KERNELS", None)
    if kernels:
        env["FDI_SERVICE_KERNELS"] = kernels
    return env


def test_the_daemon_on_an_empty_cache_monitors_without_numba(frames, tmp_path):
    first, err, llvm = _first_status(frames, _env(tmp_path / "numba"))
    assert first is not None, f"no FDI_STATUS within {BOUND_S} s: {err}"
    assert not llvm  # the default daemon ([kernels] live = "numpy") never loads numba
    assert "compiling" not in err


def test_the_daemon_under_auto_on_an_empty_cache_does_not_wait_for_a_compile(frames, tmp_path):
    config = tmp_path / "no-background.toml"
    config.write_text('[kernels]\nlive = "auto"\nbackground = false\n')
    first, err, llvm = _first_status(frames, _env(tmp_path / "numba"), "--config", str(config))
    assert first is not None, f"no FDI_STATUS within {BOUND_S} s: {err}"
    assert not llvm
    assert err.count("kernels not compiled yet") == 1 and "running uncompiled" in err


def test_the_daemon_on_a_cache_that_cannot_be_written_runs_uncompiled(frames, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("a file, so nothing can be made under it")
    first, err, llvm = _first_status(frames, _env(blocker / "numba", kernels="compiled"))
    assert first is not None, f"no FDI_STATUS within {BOUND_S} s: {err}"
    assert not llvm
    assert err.count("cannot be written") == 1 and "uncompiled" in err
