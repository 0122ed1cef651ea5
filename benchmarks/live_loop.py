"""The live service's per-datagram cost without sleeping, and what a sleep adds to any code.

    python benchmarks/live_loop.py [--duration 60] [--repeats 2]

1. Writes a simulator .tlog (the paper's pitch-attitude bias, `sim-bridge run --fast`) and
   feeds its frames, one datagram each as the simulator sends them, to a real ``Service``
   (its UDP link open on 127.0.0.1, nothing sent) on a clock that follows the log: the CPU per
   datagram and per second of flight, and the slowest datagrams with their log times (the
   alarm at 30 s and the naming of the fault after it among them). No socket waits and no
   sleeps: this is the code's cost with warm caches.
2. Feeds the same frames burst by burst (one step's frames, as the simulator sends them), with
   a 0.1 s sleep before each burst as live: the CPU per burst, and the median time of a datagram
   by its place in the burst. The first one is the first code the process runs after its
   sleep; the one that completes the step (the servo frame) runs the supervisor's step and the
   alerts. Then the same again with each part of the path timed (its wall time a burst: the
   codec, the clock gate, the sample assembler, the supervisor and its compiled kernel's call,
   the step's handling), and the Python function calls per step (``sys.setprofile``).
3. Times the same small piece of plain Python (300 calls, 100 small allocations) in a loop and
   after sleeps of 1, 10 and 100 ms: on a virtual machine a process that slept finds its caches
   cold, and live, the service sleeps about 100 ms between the simulator's bursts. And a numba
   call that reads one number of each array it is given, with 1 and with 70 arrays (the steady
   kernel takes 70), after the same sleeps.

4. The steps that send a STATUSTEXT (the alarm at 30 s, the naming of the fault, the clearing
   when the log is long enough), each after 0.1 s sleeps before its burst and the four before
   it, as live, over five passes: the latency the service measures for each (the datagram
   that completes the step to all it sends handed on), the figure of the 2 ms target.

Compare (1) with ``python -m fdi_service.evaluation.bench_live``, the same service live.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from fdi_service.config import load_config
from fdi_service.estimation import compiled_step, supervisor
from fdi_service.ingest.assembler import SampleAssembler
from fdi_service.ingest.clock_gate import ClockGate
from fdi_service.mavlink.codec import Codec
from fdi_service.service import Service
from sim_bridge.cli import main as sim_main


def _frames(tlog: Path) -> list[tuple[float, bytes]]:
    log = mavutil.mavlink_connection(str(tlog))
    frames = []
    while (msg := log.recv_match()) is not None:
        frames.append((log.timestamp, bytes(msg.get_msgbuf())))
    return frames


async def _service() -> tuple[Service, list[float]]:
    """A real Service as it starts (its fault rehearsed), its UDP link open on 127.0.0.1,
    sending nothing, on a clock the caller sets (``now[0]``: the log's time)."""
    config = load_config()
    config["link"].update(connect="udpin:127.0.0.1:0", out=[], send_on_connect=False)
    config["outputs"]["print_alerts"] = False
    now = [0.0]
    service = Service(config, clock=lambda: now[0])
    service.rehearse_fault()  # as Service.run does before it opens the links
    await service.source.start()
    return service, now


async def _feed(frames: list[tuple[float, bytes]]) -> tuple[float, list[tuple[float, float]]]:
    service, now = await _service()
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


def _bursts(frames: list[tuple[float, bytes]]) -> list[list[tuple[float, bytes]]]:
    """The frames grouped as the simulator sends them: one step's frames in one burst."""
    start, grouped = frames[0][0], {}
    for stamp, data in frames:
        grouped.setdefault(round((stamp - start) * 10), []).append((stamp, data))
    return [grouped[k] for k in sorted(grouped)]


async def _feed_bursts(
    frames: list[tuple[float, bytes]],
    skip_s: float = 5.0,
    after_burst: Callable[[int, bool, Service], None] | None = None,
    sleep_before: frozenset[int] | None = None,
) -> dict:
    """Each burst after a 0.1 s sleep, as live (or only the bursts of index in
    ``sleep_before``): CPU per burst, and the median wall time of a datagram by its place in the
    burst (the one that completes the step runs the supervisor). ``after_burst(index, counted,
    service)``: called after each, counted once its data are ``skip_s`` in."""
    service, now = await _service()
    start = frames[0][0]
    cpu, by_place = [], {}
    for index, burst in enumerate(_bursts(frames)):
        if sleep_before is None or index in sleep_before:
            time.sleep(0.1)
        began_cpu = time.thread_time()
        for place, (stamp, data) in enumerate(burst):
            now[0] = stamp - start
            began = time.perf_counter()
            service._from_autopilot(data)
            if now[0] >= skip_s:
                by_place.setdefault(place, []).append(time.perf_counter() - began)
        if now[0] >= skip_s:
            cpu.append(time.thread_time() - began_cpu)
        if after_burst is not None:
            after_burst(index, now[0] >= skip_s, service)
    await service.source.close()
    return {
        "cpu": statistics.mean(cpu),
        "bursts": len(cpu),
        "places": [statistics.median(by_place[p]) for p in sorted(by_place)],
    }


# the parts of the live path timed in the bursts: (label, owner, attribute)
_PARTS = (
    ("codec", Codec, "feed"),
    ("clock gate", ClockGate, "feed"),
    ("sample assembler (its steps' closing included)", SampleAssembler, "feed"),
    ("supervisor", supervisor.Supervisor, "step"),
    ("of it the steady kernel's call", compiled_step, "run_steady"),
    ("step handling (alerts, sending)", Service, "_handle_step"),
)


async def _parts_in_bursts(frames: list[tuple[float, bytes]]) -> dict:
    """The bursts after their 0.1 s sleeps again (``_feed_bursts``), each part of the path
    timed: the mean wall time a burst of each (the kernel's call is a part of the
    supervisor's step)."""
    spent = dict.fromkeys([label for label, _, _ in _PARTS], 0.0)
    originals = [(owner, name, getattr(owner, name)) for _, owner, name in _PARTS]

    def timed(label: str, function):
        def call(*args, **kwargs):
            began = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[label] += time.perf_counter() - began

        return call

    def forget_uncounted(index: int, counted: bool, service: Service) -> None:
        if not counted:
            spent.update(dict.fromkeys(spent, 0.0))

    for (label, owner, name), (_, _, function) in zip(_PARTS, originals, strict=True):
        setattr(owner, name, timed(label, function))
    try:
        bursts = await _feed_bursts(frames, after_burst=forget_uncounted)
    finally:
        for owner, name, function in originals:
            setattr(owner, name, function)
    return {label: total / max(1, bursts["bursts"]) for label, total in spent.items()}


async def _calls_per_step(frames: list[tuple[float, bytes]], skip_s: float = 10.0) -> float:
    """Python function calls per supervisor step on the live path (sys.setprofile)."""
    service, now = await _service()
    start, calls, steps = frames[0][0], [0], 0

    def count(frame: object, event: str, arg: object) -> None:
        calls[0] += event == "call"

    for stamp, data in frames:
        now[0] = stamp - start
        counting = now[0] >= skip_s
        before = service.monitor.counts["steps"]
        if counting:
            sys.setprofile(count)
        service._from_autopilot(data)
        sys.setprofile(None)
        steps += (service.monitor.counts["steps"] - before) if counting else 0
    await service.source.close()
    return calls[0] / max(1, steps)


async def _statustext_latencies(
    frames: list[tuple[float, bytes]], sleep_before: frozenset[int]
) -> dict[int, float]:
    """The bursts fed by ``_feed_bursts``, a 0.1 s sleep before those in ``sleep_before``: the
    latency of each burst whose step sent a STATUSTEXT, by the burst's index."""
    latencies, seen = {}, [0]

    def note(index: int, counted: bool, service: Service) -> None:
        if len(service.latencies_s) > seen[0]:
            latencies[index] = service.latencies_s[-1]
        seen[0] = len(service.latencies_s)

    await _feed_bursts(frames, after_burst=note, sleep_before=sleep_before)
    return latencies


async def _statustext_steps(frames: list[tuple[float, bytes]], passes: int = 5) -> dict:
    """Each STATUSTEXT step's latencies over ``passes``, after sleeps before it and the four
    bursts before it (found by a first pass without sleeps), by its burst's log time."""
    events = sorted(await _statustext_latencies(frames, frozenset()))
    sleeps = frozenset(k for event in events for k in range(event - 4, event + 1))
    runs = [await _statustext_latencies(frames, sleeps) for _ in range(passes)]
    bursts = _bursts(frames)
    start = bursts[0][0][0]
    return {bursts[k][0][0] - start: [run[k] for run in runs if k in run] for k in events}


def _piece() -> int:
    def step(value: int) -> int:
        return value + 1

    total = 0
    for _ in range(300):
        total = step(total)
    kept = {i: [i] for i in range(100)}
    return total + len(kept)


def _after_sleep(sleep_s: float, call: Callable[[], object], samples: int = 30) -> float:
    """The median wall time of ``call()`` after a sleep of ``sleep_s`` (0: in a loop)."""
    times = []
    for _ in range(samples):
        if sleep_s:
            time.sleep(sleep_s)
        began = time.perf_counter()
        call()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def _numba_calls() -> dict[int, object]:
    """Compiled functions that read one number of each of their 1 or 70 arrays."""
    from numba import njit

    functions = {}
    for count in (1, 70):
        names = [f"a{i}" for i in range(count)]
        total = " + ".join(f"{name}[0]" for name in names)
        source = f"def read({', '.join(names)}):\n    return {total}\n"
        scope: dict = {}
        exec(source, scope)  # a benchmark's throw-away function, never cached
        functions[count] = njit(scope["read"])
    return functions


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
    bursts = asyncio.run(_feed_bursts(frames))
    places = ", ".join(f"{1e6 * t:.0f}" for t in bursts["places"][:8])
    print(
        f"in bursts after a 0.1 s sleep: {1e6 * bursts['cpu']:.0f} us of CPU a burst "
        f"({1e3 * bursts['cpu'] * 10:.1f} ms a second of flight); a datagram by its place in the "
        f"burst, median us: {places}"
    )
    parts = asyncio.run(_parts_in_bursts(frames))
    print("the same, by part, wall time a burst (us): " + ", ".join(
        f"{label} {1e6 * spent:.0f}" for label, spent in parts.items()
    ))  # fmt: skip
    print(f"Python calls per step: {asyncio.run(_calls_per_step(frames)):.1f}")
    for at, latencies in asyncio.run(_statustext_steps(frames)).items():
        print(
            f"the STATUSTEXT step at {at:.1f} s after 0.1 s sleeps: median "
            f"{1e3 * statistics.median(latencies):.2f} ms, all "
            + ", ".join(f"{1e3 * latency:.2f}" for latency in latencies)
        )
    functions = _numba_calls()
    arrays = {count: [np.zeros(9) for _ in range(count)] for count in functions}
    for count, function in functions.items():
        function(*arrays[count])  # compiled before the timing
    for sleep_s in (0.0, 0.001, 0.01, 0.1):
        median_us = 1e6 * _after_sleep(sleep_s, _piece)
        calls = ", ".join(
            f"with {count} array{'s' * (count > 1)} "
            f"{1e6 * _after_sleep(sleep_s, partial(function, *arrays[count])):.1f} us"
            for count, function in functions.items()
        )
        print(
            f"after a {sleep_s * 1e3:g} ms sleep: plain Python piece {median_us:.1f} us; "
            f"numba call {calls}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
