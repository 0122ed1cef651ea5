"""The start-up benchmark's own parts (bench_startup): the phases of a start, the replay's first
step on an empty cache with its background compile stopped after, the ALFA flight found from
a worktree. What they measure is the benchmark's to print; here only that they measure it."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from fdi_service.evaluation import bench_startup


def test_the_phases_of_a_start_are_all_measured():
    figures = bench_startup.phases("zagi")
    phases = figures["wall_s, cpu_s"]
    assert next(iter(phases)) == "interpreter start" and "rehearsal of a fault" in phases
    assert all(wall >= 0 for wall, _ in phases.values())
    assert phases["import the service"][1] > 0  # CPU seconds, beside the wall's


def _gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in status  # stopped, waiting for its parent to read its code


def test_the_replay_on_an_empty_cache_reaches_a_step_and_its_compile_is_stopped():
    figures = bench_startup.bench_replay_startup(1, empty_cache=True)
    (start,) = figures["starts"]
    assert start["first_step_s"] > 0 and start["first_step_cpu_s"] > 0
    stopped = start["background_compiles_stopped"]
    assert len(stopped) == 1  # [kernels] logs = "auto" on an empty cache started one
    deadline = time.monotonic() + 10.0
    while not _gone(stopped[0]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _gone(stopped[0])


def test_the_alfa_flight_is_found_from_this_checkout(monkeypatch):
    monkeypatch.delenv("FDI_REAL_DATA", raising=False)
    path = bench_startup.alfa_log()
    if not path.is_file():
        pytest.skip("the shared ALFA logs are absent")
    assert path.name == Path(bench_startup.ALFA).name
