"""Replay benchmark: an hour-long simulator .tlog through `fdi-service replay` (full RAKF) beside
`mavlogdump.py --types <the same messages>` on the same file, in the same run.

Both run as child processes from a cold start, one after the other, ``repeats`` times; the
figures are the best of the repeats. CPU seconds (user + system of the child) are reported
beside wall seconds because the machine may be shared. Target: the replay at least 3
times faster than mavlogdump in CPU time (``speedup_cpu >= 3``). Decoding alone is timed in
this process too: our compiled scan beside pymavlink's reader on the same file and types. With
``breakdown`` the replay is also timed stage by stage, by the batch and the reference route.

A benchmark, not a test: it prints figures (``python -m fdi_service.evaluation.bench_replay``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SPEEDUP_TARGET = 3.0  # mavlogdump CPU / replay CPU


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


def _cpu() -> float:
    return time.process_time()  # this process's CPU seconds: the machine may be shared


def decode_only(path: Path, types: list[str]) -> dict[str, Any]:
    """CPU seconds to read the wanted messages of ``path``, three ways in this process: our
    compiled scan into columns (read_frames), pymavlink's own tlog reader (mavutil's
    ``recv_match(type=...)``, what mavlogdump.py runs) and TlogReader (ids before pymavlink's
    decode, the reference route)."""
    from pymavlink import mavutil

    from fdi_service.ingest.tlog import TlogReader
    from fdi_service.ingest.tlog_fast import read_frames
    from fdi_service.mavlink import dialect

    module = dialect.load()
    ids = dialect.wanted_ids(module, frozenset(types))
    data = path.read_bytes()
    t0 = _cpu()
    read_frames(data[:65536], module, ids)  # loads the compiled code (compiles if not cached)
    t1 = _cpu()
    ours = len(read_frames(data, module, ids))
    t2 = _cpu()
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    theirs = 0
    while log.recv_match(type=types) is not None:
        theirs += 1
    t3 = _cpu()
    reference = sum(1 for _ in TlogReader(data, module.MAVLink(None), ids))
    t4 = _cpu()
    return {
        "ours_cpu_s": round(t2 - t1, 3),
        "ours_compiled_load_cpu_s": round(t1 - t0, 3),
        "pymavlink_recv_match_cpu_s": round(t3 - t2, 3),
        "tlogreader_pymavlink_decode_cpu_s": round(t4 - t3, 3),
        "speedup_vs_pymavlink": round((t3 - t2) / max(1e-9, t2 - t1), 1),
        "messages": {"ours": ours, "pymavlink": theirs, "tlogreader": reference},
    }


def breakdown(path: Path) -> dict[str, Any]:
    """In-process CPU seconds per stage of the replay of ``path``, by both routes."""
    from fdi_service.config import load_config
    from fdi_service.ingest.batch import assemble_frames
    from fdi_service.ingest.tlog import TlogReader
    from fdi_service.ingest.tlog_fast import read_frames
    from fdi_service.mavlink import dialect
    from fdi_service.monitor import Monitor
    from fdi_service.replay import START_RECORDS
    from fdi_service.replay_batch import log_times

    module = dialect.load()
    data = path.read_bytes()
    monitor = Monitor(load_config())
    ids = dialect.wanted_ids(module, monitor.wanted_messages)
    read_frames(data[:65536], module, ids)  # load the compiled code before timing
    t0 = _cpu()
    frames = read_frames(data, module, ids)
    t1 = _cpu()
    times, _ = log_times(frames, 1.0, START_RECORDS)
    t2 = _cpu()
    samples, _ = assemble_frames(monitor.assembler, frames, times)
    t3 = _cpu()
    reference = Monitor(load_config())
    messages = list(TlogReader(data, module.MAVLink(None), ids))
    t4 = _cpu()
    fed = [s for time_s, msg in messages for s in reference.assembler.feed(msg, time_s)]
    fed.extend(reference.assembler.flush())
    t5 = _cpu()
    for sample in samples:
        monitor.feed_sample(sample)
    t6 = _cpu()
    n_msg, n_step = max(1, len(messages)), max(1, len(samples))
    return {
        "batch_read_decode_s": round(t1 - t0, 3),
        "batch_log_clock_s": round(t2 - t1, 3),
        "batch_assemble_s": round(t3 - t2, 3),
        "reference_read_decode_s": round(t4 - t3, 3),
        "reference_assemble_s": round(t5 - t4, 3),
        "supervisor_s": round(t6 - t5, 3),
        "batch_us_per_message": round((t3 - t0) / n_msg * 1e6, 2),
        "reference_us_per_message": round((t5 - t3) / n_msg * 1e6, 2),
        "supervisor_us_per_step": round((t6 - t5) / n_step * 1e6, 1),
        "same_samples": len(fed) == len(samples),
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
        # the target: the replay at least 3 times faster than mavlogdump, CPU time
        result["speedup_cpu"] = round(result["mavlogdump_cpu_s"] / result["replay_cpu_s"], 2)
        result["target_met"] = result["speedup_cpu"] >= SPEEDUP_TARGET
        result["decode_only"] = decode_only(path, types)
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
