"""`fdi-service bench [--json] [--mc-runs N] [--replay] [--live]`: benchmark figures.

Always: the supervisor step beside filterpy's KalmanFilter step on the same model, and the
Monte Carlo throughput. With --replay: an hour-long simulator tlog replayed beside mavlogdump.py.
With --live: service CPU and datagram-to-alert latency against the simulator on loopback, and
the daemon's start to its first step (evaluation/bench_startup.py).
Figures are printed, never asserted: the machines are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from fdi_service.evaluation.bench_core import bench_core


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="speed benchmarks, with peers measured in the same run",
        description="Time the supervisor step beside filterpy, the Monte Carlo throughput and, "
        "optionally, log replay beside mavlogdump.py and the live service on loopback.",
    )
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--mc-runs", type=int, default=1000, help="Monte Carlo runs to time")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--replay", action="store_true", help="also time log replay")
    parser.add_argument(
        "--replay-duration", type=float, default=3600.0, help="simulated log length, s"
    )
    parser.add_argument("--live", action="store_true", help="also time the live service")
    parser.add_argument(
        "--live-duration",
        type=float,
        default=70.0,
        help="length of the service's live run and of each of its four peers' after it, s "
        "(default 70, as bench_live's: about 6 minutes in all)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    figures: dict[str, Any] = bench_core(mc_runs=args.mc_runs, workers=args.workers)
    if args.replay:
        from fdi_service.evaluation.bench_replay import bench_replay

        figures["replay"] = bench_replay(duration_s=args.replay_duration)
    if args.live:
        from fdi_service.evaluation.bench_live import bench_live
        from fdi_service.evaluation.bench_startup import bench_startup

        figures["live"] = bench_live(duration_s=args.live_duration)
        figures["startup"] = bench_startup()
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for key, value in figures.items():
            print(f"{key}: {json.dumps(value)}")
    return 0
