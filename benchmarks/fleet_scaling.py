"""Fleet throughput: 1 vs 2 local workers, and a Dask LocalCluster (loopback) vs local processes.

    python benchmarks/fleet_scaling.py LOG_DIR [--logs N] [--workers 2] [--skip-single]

Prints, side by side, the wall time of the same `fleet` run on one in-process worker, on N local
processes and on a Dask LocalCluster of N single-threaded worker processes on 127.0.0.1; the
speed-up, the Dask/local ratio, the cluster path's extra wall time per log, a no-op task's
round trip through the scheduler, and whether the tables are identical. Figures on a shared
machine are noisy: run it when nothing else is running.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from fdi_service.config import load_config
from fdi_service.fleet.discover import find_logs
from fdi_service.fleet.runner import FleetRun, run_fleet


def _noop(x: int) -> int:
    return x


def timed_run(logs: list[Path], out: Path, **kwargs) -> tuple[FleetRun, float]:
    started = time.perf_counter()
    run = run_fleet(logs, out, load_config(), **kwargs)
    wall = time.perf_counter() - started
    failed = [r.row for r in run.results if r.row["error"]]
    if failed:  # a figure over failed replays would be meaningless
        first = failed[0]
        raise SystemExit(f"{len(failed)} logs failed, e.g. {first['name']}: {first['error']}")
    return run, wall


def line(label: str, run: FleetRun, wall: float, base: float | None) -> str:
    flown = sum(r.row["duration_s"] or 0.0 for r in run.results)
    busy = sum(r.wall_s for r in run.results)
    speedup = f"{base / wall:5.2f}x" if base else "   - "
    return (
        f"{label:28s} {wall:8.1f} s  {len(run.results) / wall:6.2f} logs/s  "
        f"{flown / wall:7.0f}x real time  {flown / max(busy, 1e-9):6.0f}x per busy core  {speedup}"
    )


def noop_round_trip(address: str, tasks: int = 400) -> float:
    from distributed import Client

    with Client(address, set_as_default=False) as client:
        started = time.perf_counter()
        client.gather(client.map(_noop, range(tasks), pure=False))
        return (time.perf_counter() - started) / tasks


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("logs", type=Path)
    parser.add_argument("--logs", dest="count", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--skip-single", action="store_true")
    args = parser.parse_args()
    from distributed import LocalCluster

    logs = find_logs([args.logs])[: args.count]
    scratch = Path(tempfile.mkdtemp(prefix="fleet-bench-"))
    try:
        print(f"{len(logs)} logs from {args.logs}; {args.workers} workers")
        base = None
        if not args.skip_single:
            run, base = timed_run(logs, scratch / "one", workers=1)
            print(line("local, 1 worker (inline)", run, base, None), flush=True)
        run, local = timed_run(logs, scratch / "local", workers=args.workers)
        print(line(f"local, {args.workers} processes", run, local, base), flush=True)
        with LocalCluster(
            n_workers=args.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None,
        ) as cluster:  # fmt: skip
            run, dask = timed_run(logs, scratch / "dask", dask_address=cluster.scheduler_address)
            print(line(f"dask LocalCluster, {args.workers}", run, dask, base), flush=True)
            noop = noop_round_trip(cluster.scheduler_address)
        same = all(
            pq.read_table(scratch / "local" / name).equals(pq.read_table(scratch / "dask" / name))
            for name in ("flights.parquet", "events.parquet")
        )
        print(f"dask / local wall time: {dask / local:.3f}")
        print(f"cluster path extra wall time per log: {1000 * (dask - local) / len(logs):.1f} ms")
        print(f"no-op task round trip through the scheduler: {1000 * noop:.2f} ms")
        print(f"local and dask tables identical: {same}")
    finally:
        shutil.rmtree(scratch)


if __name__ == "__main__":
    main()
