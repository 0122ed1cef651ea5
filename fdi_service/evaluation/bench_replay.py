"""Replay benchmark: an hour-long simulator .tlog through `fdi-service replay` (full RAKF) beside
`mavlogdump.py --types <the same messages>` on the same file, in the same run.

Both run as child processes from a cold start, one after the other, ``repeats`` times; the
figures are the best of the repeats. CPU seconds (user + system of the child) are reported
beside wall seconds because the machine may be shared. Target: the replay not slower than
mavlogdump (``ratio_cpu <= 1``). With ``breakdown`` the replay is also timed in this process
stage by stage (read + decode, assembly, supervisor) to show where the time goes.

A benchmark, not a test: it prints figures (``python -m fdi_service.evaluation.bench_replay``).
"""

from __future__ import annotations

import argparse
import json
import mmap
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(cmd: list[str], stdout: Any = subprocess.DEVNULL) -> tuple[float, float]:
    cpu0, wall0 = _child_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True, stdout=stdout, stderr=subprocess.DEVNULL, timeout=3600)
    return time.perf_counter() - wall0, _child_cpu() - cpu0


def make_log(path: Path, duration_s: float, scenario: str | None, seed: int) -> float:
    """Write a simulator .tlog of ``duration_s`` seconds; returns the seconds it took."""
    sim = Path(sys.executable).parent / "sim-bridge"
    cmd = [str(sim), "run", "--fast", "--udp", "off", "--quiet", "--duration", str(duration_s)]
    cmd += ["--seed", str(seed), "--tlog", str(path)]
    if scenario:
        cmd += ["--scenario", scenario]
    started = time.perf_counter()
    subprocess.run(cmd, check=True, timeout=3600)
    return time.perf_counter() - started


def mavlink_types(wanted: frozenset[str]) -> list[str]:
    """The wanted message names that are MAVLink messages (not DataFlash names)."""
    from fdi_service.mavlink import dialect

    module = dialect.load()
    names = {getattr(cls, "msgname", "") for cls in module.mavlink_map.values()}
    return sorted(wanted & names)


def breakdown(path: Path) -> dict[str, float]:
    """In-process seconds per stage of the replay of ``path``."""
    import numpy as np

    from fdi_service.config import load_config
    from fdi_service.ingest.tlog import TlogReader
    from fdi_service.mavlink import dialect
    from fdi_service.monitor import Monitor
    from fdi_service.replay import wanted_ids

    module = dialect.load()
    monitor = Monitor(load_config())
    with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
        t0 = time.perf_counter()
        reader = TlogReader(data, module.MAVLink(None), wanted_ids(module, monitor.wanted_messages))
        messages = list(reader)
        t1 = time.perf_counter()
    samples = []
    for time_s, msg in messages:
        samples.extend(monitor.assembler.feed(msg, time_s))
    samples.extend(monitor.assembler.flush())
    t2 = time.perf_counter()
    zero = np.zeros(monitor.model.n_inputs)
    previous = zero
    for sample in samples:
        monitor.supervisor.step(sample.measurement, previous)
        previous = sample.control
    t3 = time.perf_counter()
    n_msg, n_step = max(1, len(messages)), max(1, len(samples))
    return {
        "read_decode_s": round(t1 - t0, 3),
        "assemble_s": round(t2 - t1, 3),
        "supervisor_s": round(t3 - t2, 3),
        "read_decode_us_per_message": round((t1 - t0) / n_msg * 1e6, 2),
        "assemble_us_per_message": round((t2 - t1) / n_msg * 1e6, 2),
        "supervisor_us_per_step": round((t3 - t2) / n_step * 1e6, 1),
    }


def bench_replay(
    duration_s: float = 3600.0,
    scenario: str | None = None,
    seed: int = 0,
    repeats: int = 1,
    log: str | Path | None = None,
    with_breakdown: bool = False,
) -> dict[str, Any]:
    """Time the replay beside mavlogdump on one simulator log; returns the figures."""
    from fdi_service.config import load_config
    from fdi_service.monitor import Monitor

    with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
        folder = Path(tmp)
        path = Path(log) if log is not None else folder / "hour.tlog"
        generation_s = None
        if log is None:
            generation_s = round(make_log(path, duration_s, scenario, seed), 2)
        types = mavlink_types(Monitor(load_config()).wanted_messages)
        report = folder / "report.json"
        ours = [sys.executable, "-m", "fdi_service.commands.replay", str(path)]
        ours += ["--report", str(report), "--no-progress"]
        mavlogdump = Path(sys.executable).parent / "mavlogdump.py"
        theirs = [sys.executable, str(mavlogdump), "--dialect", "ardupilotmega"]
        theirs += ["--types", ",".join(types), str(path)]
        runs: dict[str, list[tuple[float, float]]] = {"replay": [], "mavlogdump": []}
        for _ in range(max(1, repeats)):
            runs["replay"].append(_timed(ours))
            runs["mavlogdump"].append(_timed(theirs))
        stats = json.loads(report.read_text())["stats"]
        result: dict[str, Any] = {
            "log_bytes": path.stat().st_size,
            "log_duration_s": stats["log_duration_s"],
            "log_generation_s": generation_s,
            "types": types,
            "frames": stats["frames"],
            "messages_used": stats["messages_used"],
            "steps": stats["steps"],
            "events": len(json.loads(report.read_text())["events"]),
        }
        for name, values in runs.items():
            result[f"{name}_wall_s"] = round(min(v[0] for v in values), 3)
            result[f"{name}_cpu_s"] = round(min(v[1] for v in values), 3)
        result["ratio_wall"] = round(result["replay_wall_s"] / result["mavlogdump_wall_s"], 3)
        result["ratio_cpu"] = round(result["replay_cpu_s"] / result["mavlogdump_cpu_s"], 3)
        result["target_met"] = result["ratio_cpu"] <= 1.0
        result["replay_x_realtime"] = round(stats["log_duration_s"] / result["replay_wall_s"], 1)
        if with_breakdown:
            result["breakdown"] = breakdown(path)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3600.0, help="log length, s")
    parser.add_argument("--scenario", help="simulator scenario for the log (default: no fault)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--log", help="use this .tlog instead of making one")
    parser.add_argument("--breakdown", action="store_true", help="also time each stage")
    args = parser.parse_args(argv)
    os.environ.setdefault("MAVLINK20", "1")
    result = bench_replay(
        args.duration, args.scenario, args.seed, args.repeats, args.log, args.breakdown
    )
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
