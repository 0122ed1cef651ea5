"""Fleet throughput: 1 vs 2 local workers, and a Dask LocalCluster (loopback) vs local processes.

    python benchmarks/fleet_scaling.py LOG_DIR [--logs N] [--workers 2] [--skip-single]

Prints, side by side, the wall time of the same `fleet` run on one in-process worker, on N local
processes and on Dask LocalClusters of N single-threaded worker processes on 127.0.0.1, one with
Dask's default settings and one with the fleet's (fdi_service.fleet.cluster.QUIET); the CPU
seconds each run took in this process and its children (the cluster's workers; for a
LocalCluster this process also holds the scheduler and the nannies), the speed-up, the
Dask/local ratios, the cluster path's extra wall time per log, a no-op task's round trip through
the scheduler, what each cluster burns while idle, and whether the tables are identical. Wall
times on a shared machine are noisy (the CPU seconds much less so): run it when nothing else is
running.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from fdi_service.config import load_config
from fdi_service.fleet.cluster import QUIET, local_cluster
from fdi_service.fleet.discover import find_logs
from fdi_service.fleet.runner import FleetRun, run_fleet


def _noop(x: int) -> int:
    return x


def cpu_seconds() -> float:
    """CPU time of this process, its reaped children and its live ones (cluster workers)."""
    import psutil

    used = sum(resource.getrusage(who).ru_utime + resource.getrusage(who).ru_stime
               for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))  # fmt: skip
    for child in psutil.Process().children(recursive=True):
        try:
            times = child.cpu_times()
        except psutil.NoSuchProcess:
            continue
        used += times.user + times.system
    return used


def timed_run(logs: list[Path], out: Path, **kwargs) -> tuple[FleetRun, float, float]:
    cpu, started = cpu_seconds(), time.perf_counter()
    run = run_fleet(logs, out, load_config(), **kwargs)
    wall, cpu = time.perf_counter() - started, cpu_seconds() - cpu
    failed = [r.row for r in run.results if r.row["error"]]
    if failed:  # a figure over failed replays would be meaningless
        first = failed[0]
        raise SystemExit(f"{len(failed)} logs failed, e.g. {first['name']}: {first['error']}")
    return run, wall, cpu


def line(label: str, run: FleetRun, wall: float, cpu: float, base: float | None) -> str:
    flown = sum(r.row["duration_s"] or 0.0 for r in run.results)
    busy = sum(r.wall_s for r in run.results)
    speedup = f"{base / wall:5.2f}x" if base else "   - "
    return (
        f"{label:32s} {wall:8.1f} s  {cpu:7.1f} CPU s  {len(run.results) / wall:6.2f} logs/s  "
        f"{flown / wall:7.0f}x real time  {flown / max(busy, 1e-9):6.0f}x per busy core  {speedup}"
    )


def idle_share(seconds: float) -> tuple[float, float]:
    """Share of one core (this process, the cluster's workers) a cluster burns doing nothing."""
    import psutil

    workers = psutil.Process().children(recursive=True)
    before = time.process_time(), cpu_seconds() - time.process_time()
    time.sleep(seconds)
    after = time.process_time(), cpu_seconds() - time.process_time()
    assert workers, "no worker processes"
    return (after[0] - before[0]) / seconds, (after[1] - before[1]) / seconds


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
    parser.add_argument("--idle", type=float, default=20.0, help="s to watch an idle cluster")
    args = parser.parse_args()
    logs = find_logs([args.logs])[: args.count]
    scratch = Path(tempfile.mkdtemp(prefix="fleet-bench-"))
    try:
        print(f"{len(logs)} logs from {args.logs}; {args.workers} workers")
        base = None
        if not args.skip_single:
            run, base, cpu = timed_run(logs, scratch / "one", workers=1)
            print(line("local, 1 worker (inline)", run, base, cpu, None), flush=True)
        run, local, local_cpu = timed_run(logs, scratch / "local", workers=args.workers)
        print(line(f"local, {args.workers} processes", run, local, local_cpu, base), flush=True)
        dask: dict[str, tuple[float, float]] = {}
        for name, settings in (("Dask defaults", {}), ("fleet settings", QUIET)):
            with local_cluster(args.workers, settings) as cluster:
                here, workers = idle_share(args.idle)
                print(f"  idle, share of one core: this process (scheduler, nannies, client) "
                      f"{100 * here:.1f} %, workers {100 * workers:.1f} %")  # fmt: skip
                out = scratch / name.split()[0]
                run, wall, cpu = timed_run(logs, out, dask_address=cluster.scheduler_address)
                print(line(f"dask LocalCluster, {name}", run, wall, cpu, base), flush=True)
                dask[name] = wall, cpu
                noop = noop_round_trip(cluster.scheduler_address)
            print(f"  no-op task round trip through the scheduler: {1000 * noop:.2f} ms")
        for name, (wall, cpu) in dask.items():
            print(f"dask ({name}) / local: wall {wall / local:.3f}, CPU {cpu / local_cpu:.3f}, "
                  f"extra wall per log {1000 * (wall - local) / len(logs):.0f} ms")  # fmt: skip
        same = all(
            pq.read_table(scratch / "local" / name).equals(pq.read_table(scratch / out / name))
            for out in ("Dask", "fleet")
            for name in ("flights.parquet", "events.parquet")
        )
        print(f"local and dask tables identical: {same}")
    finally:
        shutil.rmtree(scratch)


if __name__ == "__main__":
    main()
