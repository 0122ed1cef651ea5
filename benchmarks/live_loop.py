"""The live service's per-datagram cost without sleeping, and what a sleep adds to any code.

    python benchmarks/live_loop.py [--duration 60] [--repeats 2]

1. Writes a simulator .tlog (the paper's pitch-attitude bias, `sim-bridge run --fast`) and
   feeds its frames, one datagram each as the simulator sends them, to a real ``Service``
   (its UDP link open on 127.0.0.1, nothing sent) on a clock that follows the log: the CPU per
   datagram and per second of flight, and the slowest datagrams with their log times (the
   alarm at 30 s and the naming of the fault after it among them). No socket waits and no
   sleeps: this is the code's cost with warm caches.
2. Times the same small piece of plain Python (300 calls, 100 small allocations) in a loop and
   after sleeps of 1, 10 and 100 ms: on a virtual machine a process that slept finds its caches
   cold, and live, the service sleeps about 100 ms between the simulator's bursts.

Compare (1) with ``python -m fdi_service.evaluation.bench_live``, the same service live.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

from fdi_service.config import load_config
from fdi_service.service import Service
from sim_bridge.cli import main as sim_main


def _frames(tlog: Path) -> list[tuple[float, bytes]]:
    log = mavutil.mavlink_connection(str(tlog))
    frames = []
    while (msg := log.recv_match()) is not None:
        frames.append((log.timestamp, bytes(msg.get_msgbuf())))
    return frames


async def _feed(frames: list[tuple[float, bytes]]) -> tuple[float, list[tuple[float, float]]]:
    config = load_config()
    config["link"].update(connect="udpin:127.0.0.1:0", out=[], send_on_connect=False)
    config["outputs"]["print_alerts"] = False
    now = [0.0]
    service = Service(config, clock=lambda: now[0])
    await service.source.start()
    start = frames[0][0]
    slowest = []
    cpu = time.process_time()
    for stamp, data in frames:
        now[0] = stamp - start
        began = time.perf_counter()
        service._from_autopilot(data)
        slowest.append((time.perf_counter() - began, stamp - start))
    cpu = time.process_time() - cpu
    await service.source.close()
    return cpu, sorted(slowest, reverse=True)[:6]


def _piece() -> int:
    def step(value: int) -> int:
        return value + 1

    total = 0
    for _ in range(300):
        total = step(total)
    kept = {i: [i] for i in range(100)}
    return total + len(kept)


def _after_sleep(sleep_s: float, samples: int = 30) -> float:
    times = []
    for _ in range(samples):
        if sleep_s:
            time.sleep(sleep_s)
        began = time.perf_counter()
        _piece()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        tlog = Path(folder) / "live.tlog"
        sim_main(
            ["run", "--fast", "--udp", "off", "--quiet", "--scenario", "paper_bias",
             "--duration", str(args.duration), "--tlog", str(tlog)]
        )  # fmt: skip
        frames = _frames(tlog)
    for repeat in range(args.repeats):
        cpu, slowest = asyncio.run(_feed(frames))
        print(
            f"pass {repeat + 1}: {len(frames)} datagrams, {1e6 * cpu / len(frames):.1f} us each, "
            f"{1e3 * cpu / args.duration:.2f} ms of CPU per second of flight; slowest (ms @ s): "
            + ", ".join(f"{1e3 * wall:.2f} @ {at:.1f}" for wall, at in slowest)
        )
    for sleep_s in (0.0, 0.001, 0.01, 0.1):
        median_us = 1e6 * _after_sleep(sleep_s)
        print(f"plain Python piece after a {sleep_s * 1e3:g} ms sleep: {median_us:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
