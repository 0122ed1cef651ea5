"""Map the replay of many logs over local processes or a Dask cluster; collect the rows.

The work item is :func:`fdi_service.fleet.flight.replay_flight` (a log path and the
configuration in, a :class:`FlightResult` out). Locally it runs in this process (one worker)
or in a process pool; with ``dask_address`` the same function is submitted to an existing
``dask.distributed`` scheduler, whose workers need this package installed (the scheduler needs
nothing of ours) and the logs at the same paths. Largest logs go first, so no worker is left
with a long log at the end.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdi_service.fleet.discover import FleetError, find_logs
from fdi_service.fleet.flight import FlightResult, empty_row, replay_flight, sha256_of
from fdi_service.fleet.tables import events_table, flights_table, read_previous, write_tables
from fdi_service.provenance import for_config
from fdi_service.threads import SINGLE_THREADED  # one worker, one core (Dask's nanny does too)

Progress = Callable[[int, int], None]


@dataclass
class FleetRun:
    """What one ``fleet`` run did: the new results, what it skipped, and how long it took."""

    logs: list[Path]
    results: list[FlightResult] = field(default_factory=list)
    skipped: int = 0
    wall_s: float = 0.0
    executor: str = "local"
    workers: int = 1
    total_rows: int = 0


def _pending(
    logs: list[Path], out: Path, resume: bool, made_by: Mapping[str, Any]
) -> tuple[list[Path], list, list, int]:
    """Logs still to replay, and the previous rows kept (--resume: logs hashed already in DIR
    without an error, by this version with this airframe file, are skipped; a failed one, or
    one replayed by another version or airframe, is replayed again)."""
    if not resume:
        return logs, [], [], 0
    old_flights, old_events = read_previous(out)
    same = ("version", "airframe_sha256")
    done = {
        r["sha256"]
        for r in old_flights
        if r["sha256"] and not r["error"] and all(r[k] == made_by[k] for k in same)
    }
    todo = [log for log in logs if sha256_of(log) not in done]
    keep = {r["sha256"] for r in old_flights if r["sha256"] in done}
    kept_flights = [r for r in old_flights if r["sha256"] in keep]
    kept_events = [e for e in old_events if e["sha256"] in keep]
    return todo, kept_flights, kept_events, len(logs) - len(todo)


def _failed(path: Path, exc: BaseException, config: dict[str, Any]) -> FlightResult:
    row = empty_row(path, None)
    row.update(for_config(config).as_dict())
    row["error"] = f"{type(exc).__name__}: {exc} (the worker running this log failed)"
    return FlightResult(row)


def _run_inline(logs: list[Path], config: dict[str, Any]) -> Iterator[FlightResult]:
    for log in logs:
        yield replay_flight(log, config)


@contextlib.contextmanager
def _environment(values: Mapping[str, str]) -> Iterator[None]:
    """``values`` in os.environ for what starts meanwhile (keys already set are left alone)."""
    added = {k: v for k, v in values.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for key in added:
            os.environ.pop(key, None)


def _run_pool(logs: list[Path], config: dict[str, Any], workers: int) -> Iterator[FlightResult]:
    spawn = multiprocessing.get_context("spawn")  # fresh workers read SINGLE_THREADED at start
    with ProcessPoolExecutor(max_workers=workers, mp_context=spawn) as pool:
        with _environment(SINGLE_THREADED):  # the workers start on the first submissions
            futures: dict[Future, Path] = {
                pool.submit(replay_flight, log, config): log for log in logs
            }
        for future in as_completed(futures):
            exc = future.exception()
            yield _failed(futures[future], exc, config) if exc else future.result()


def _run_dask(logs: list[Path], config: dict[str, Any], address: str) -> Iterator[FlightResult]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:
        raise FleetError("--dask needs dask.distributed: pip install 'zagi-fdi[fleet]'") from exc
    try:
        client = Client(address, timeout=10, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise FleetError(f"--dask {address}: cannot reach the scheduler ({exc})") from exc
    with client:
        futures = client.map(replay_flight, logs, config=config, pure=False, retries=1)
        where = dict(zip(futures, logs, strict=True))
        for future in dask_completed(futures, loop=client.loop):
            try:
                yield future.result()
            except Exception as exc:  # a worker died or the task could not run there
                yield _failed(where[future], exc, config)


def writable_folder(out: Path) -> None:
    """``out`` made if it is not there, and checked to take files: FleetError saying why not."""
    import tempfile

    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except FileExistsError:
        raise FleetError(f"--out {out}: is a file, not a folder") from None
    except OSError as exc:
        raise FleetError(f"--out {out}: cannot write there ({exc.strerror})") from exc


def run_fleet(
    paths: list[str | Path],
    out: Path,
    config: dict[str, Any],
    workers: int = 1,
    dask_address: str | None = None,
    resume: bool = False,
    progress: Progress | None = None,
) -> FleetRun:
    """Replay every log under ``paths`` and write ``out``/flights.parquet and events.parquet."""
    if workers < 1:
        raise FleetError(f"--workers {workers}: must be >= 1")
    logs = find_logs(paths)
    if not logs:
        raise FleetError(f"no .tlog, .bin or .ulg file under {', '.join(map(str, paths))}")
    writable_folder(out)  # before any replay: none of that work is lost at the end
    started = time.perf_counter()
    todo, flights, events, skipped = _pending(logs, out, resume, for_config(config).as_dict())
    todo.sort(key=lambda p: p.stat().st_size, reverse=True)
    if dask_address:
        source, executor = _run_dask(todo, config, dask_address), f"dask {dask_address}"
    elif workers == 1:
        source, executor = _run_inline(todo, config), "local"
    else:
        source, executor = _run_pool(todo, config, workers), "local"
    run = FleetRun(logs, skipped=skipped, executor=executor, workers=workers)
    for result in source:
        run.results.append(result)
        if progress is not None:
            progress(len(run.results), len(todo))
    flights += [r.row for r in run.results]
    events += [e for r in run.results for e in r.events]
    write_tables(out, flights_table(flights), events_table(events))
    run.total_rows = len(flights)
    run.wall_s = time.perf_counter() - started
    return run
