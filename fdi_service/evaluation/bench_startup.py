"""Start-up benchmark: the real daemon (``fdi-service run``) from process start to its first step.

A simulator log (``sim-bridge run --fast``) is streamed at its own pace to a loopback port,
from before the daemon starts; the daemon is started on that port with ``--out`` to a socket
of ours. Its first FDI_STATUS marks the first supervisor step (FDI_STATUS goes out at once on
the first step and never before one); its first HEARTBEAT, that it is up and listening. Figures,
seconds from ``Popen``: ``listening_s`` and ``first_step_s`` per start, and their medians.
The numba cache is whatever ``NUMBA_CACHE_DIR`` (or the default) holds: warm it first
(``python -m fdi_service.commands.warm``) for the warm figure; ``--empty-cache`` gives each
start a new, empty one (and ``--kernels auto`` or ``compiled`` the daemon's choice of kernels,
``[kernels] live``). Beside the daemon, ``fdi-service replay`` of a simulator .tlog is timed
from ``Popen`` to its first step (the command as it runs, its driver's step callback noting the
time), under ``[kernels] logs`` (``auto``: on an empty cache the numpy path while a background
compile starts, which is stopped by its pid when the replay ends). ``--phases`` gives where a
start's time goes, in one process: imports, configuration, airframe, monitor, rehearsal.
``--memory`` instead streams for a while and reads the daemon's memory (``/proc/PID/status``)
and whether numba's LLVM or pyarrow is loaded (``/proc/PID/maps``), for the ZAGI on a
simulator log and the identified carbonz on an ALFA flight, side by side (``--airframe`` for
one). ``--checkout DIR`` (repeatable) measures another checkout's code in the same run (its
PYTHONPATH), so that two are compared at the same load. A benchmark, not a test:

    python -m fdi_service.evaluation.bench_startup [STARTS] [--empty-cache] [--kernels MODE]
    python -m fdi_service.evaluation.bench_startup --phases
    python -m fdi_service.evaluation.bench_startup --memory [--airframe NAME] [--log TLOG]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

FDI_STATUS_ID = 52100
HEARTBEAT_ID = 0
_STAMP = struct.Struct(">Q")


def tlog_frames(data: bytes) -> list[tuple[float, bytes]]:
    """(stamp s, frame) of every record of a clean .tlog (the simulator's own)."""
    out, pos = [], 0
    while pos + 11 <= len(data):
        stamp = _STAMP.unpack_from(data, pos)[0] * 1e-6
        start = pos + 8
        v2 = data[start] == 0xFD
        length = (12 + data[start + 1] + (13 if data[start + 2] & 1 else 0)) if v2 else (
            8 + data[start + 1])  # fmt: skip
        out.append((stamp, data[start : start + length]))
        pos = start + length
    return out


def stream_frames(frames: list[tuple[float, bytes]], port: int, stop: threading.Event) -> None:
    """Send the frames to 127.0.0.1:port at the log's pace until done or stopped."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        t0, first = time.perf_counter(), frames[0][0]
        for stamp, frame in frames:
            delay = (stamp - first) - (time.perf_counter() - t0)
            if delay > 0 and stop.wait(delay):
                return
            sock.sendto(frame, ("127.0.0.1", port))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def message_id(frame: bytes) -> int | None:
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5] if len(frame) >= 6 and frame[0] == 0xFE else None


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) the process has used: its start-up's cost whatever else
    the machine runs at the time (the wall clock's figure depends on that)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _first_arrivals(
    rx: socket.socket, t0: float, timeout_s: float, pid: int | None = None
) -> dict[str, float]:
    """Seconds from t0 to the first HEARTBEAT and the first FDI_STATUS received on ``rx``,
    and the CPU seconds process ``pid`` had used by the FDI_STATUS."""
    seen: dict[str, float] = {}
    while "first_step_s" not in seen and time.perf_counter() - t0 < timeout_s:
        rx.settimeout(max(0.01, timeout_s - (time.perf_counter() - t0)))
        try:
            data = rx.recv(65536)
        except TimeoutError:
            break
        msg_id, now = message_id(data), time.perf_counter() - t0
        if msg_id == HEARTBEAT_ID:
            seen.setdefault("listening_s", now)
        elif msg_id == FDI_STATUS_ID:
            seen["first_step_s"] = now
            if pid is not None:
                seen["first_step_cpu_s"] = _cpu_s(pid)
    return seen


def daemon_command(port: int, out: str, *extra: str) -> list[str]:
    """``fdi-service run`` on 127.0.0.1:port, sending to ``out``."""
    daemon = Path(sys.executable).parent / "fdi-service"
    return [str(daemon), "run", "--connect", f"udpin:127.0.0.1:{port}", "--out", out, *extra]


@dataclass
class FedDaemon:
    """A daemon started by :func:`fed_daemon`: its process, the socket it sends to, the time it
    was started (``time.perf_counter``), and its stderr once stopped (when captured)."""

    proc: subprocess.Popen
    rx: socket.socket
    t0: float
    stderr: str = ""


@contextlib.contextmanager
def fed_daemon(
    frames: list[tuple[float, bytes]],
    *extra: str,
    env: dict[str, str] | None = None,
    capture_stderr: bool = False,
    stream_first: bool = True,
) -> Iterator[FedDaemon]:
    """``fdi-service run`` on a free 127.0.0.1 port, fed ``frames`` at their own pace (the
    stream started before the daemon, or just after it), sending to a socket of ours; stopped,
    with its stream, on leaving."""
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        out = f"udp:127.0.0.1:{rx.getsockname()[1]}"
        stop = threading.Event()
        sender = threading.Thread(target=stream_frames, args=(frames, port, stop), daemon=True)
        if stream_first:
            sender.start()
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            daemon_command(port, out, "--quiet", *extra),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE if capture_stderr else subprocess.DEVNULL,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        daemon = FedDaemon(proc, rx, t0)
        try:
            if not stream_first:
                sender.start()
            yield daemon
        finally:
            stop.set()
            proc.terminate()
            if capture_stderr:
                daemon.stderr = proc.communicate(timeout=30)[1]
            else:
                proc.wait(30)
            sender.join(5)


def _one_start(
    frames: list[tuple[float, bytes]], timeout_s: float, env: dict[str, str] | None = None
) -> dict[str, float]:
    with fed_daemon(frames, env=env) as daemon:
        seen = _first_arrivals(daemon.rx, daemon.t0, timeout_s, daemon.proc.pid)
    if "first_step_s" not in seen:
        raise RuntimeError(f"fdi-service made no step within {timeout_s:g} s")
    return {k: round(v, 3) for k, v in seen.items()}


def _simulator_log(duration_s: float) -> bytes:
    sim = Path(sys.executable).parent / "sim-bridge"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "startup.tlog"
        subprocess.run(
            [str(sim), "run", "--fast", "--udp", "off", "--duration", str(duration_s),
             "--tlog", str(path), "--quiet"],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
        return path.read_bytes()


CHECKOUT = Path(__file__).resolve().parents[2]  # the code measured unless told another


def _environment(cache: str | None, kernels: str | None, checkout: Path | None) -> dict[str, str]:
    """This process's environment, with the numba cache ``cache`` where given, FDI_SERVICE_KERNELS
    ``kernels`` (none: ``[kernels]`` decides), and the code of ``checkout`` (else this one)
    first on the path. (A ``python -c`` child is started in a folder of no code: its path
    begins there.)"""
    env = dict(os.environ)
    if cache:
        env["NUMBA_CACHE_DIR"] = cache
    env.pop("FDI_SERVICE_KERNELS", None)
    if kernels:
        env["FDI_SERVICE_KERNELS"] = kernels
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(checkout or CHECKOUT), os.environ.get("PYTHONPATH")) if p
    )
    return env


def bench_startup(
    starts: int = 3,
    timeout_s: float = 30.0,
    empty_cache: bool = False,
    kernels: str | None = None,
    checkout: Path | None = None,
) -> dict[str, Any]:
    """Start the daemon ``starts`` times against a streamed simulator log (see above); with
    ``empty_cache`` each start gets a new, empty numba cache; ``kernels`` sets
    FDI_SERVICE_KERNELS for it; ``checkout``, the code run."""
    frames = tlog_frames(_simulator_log(timeout_s + 10.0))
    runs = []
    for _ in range(starts):
        with tempfile.TemporaryDirectory() as cache:
            env = _environment(cache if empty_cache else None, kernels, checkout)
            runs.append(_one_start(frames, timeout_s, env))
    summary = _starts_summary(runs, empty_cache, kernels or "[kernels] live")
    listening = (r.get("listening_s", float("nan")) for r in runs)
    return {**summary, "listening_s_median": statistics.median(listening)}


def _starts_summary(runs: list[dict[str, Any]], empty_cache: bool, kernels: str) -> dict[str, Any]:
    """The starts and their medians, with the load they were measured at."""
    return {
        "empty_cache": empty_cache,
        "kernels": kernels,
        "starts": runs,
        "first_step_s_median": statistics.median(r["first_step_s"] for r in runs),
        "first_step_cpu_s_median": statistics.median(r["first_step_cpu_s"] for r in runs),
        "load_average": os.getloadavg()[0],
    }


# the replay's first step: the command as it runs, its driver's step callback noting the time
_REPLAY = """
import os, sys, time
import fdi_service.cli as cli
import fdi_service.commands.replay as command

started, replay_log = float(os.environ["BENCH_T0"]), command.replay_log

def noting_the_first_step(*args, on_step=None, **kwargs):
    seen = []

    def step(monitor_step):
        if not seen:
            seen.append(time.time() - started)
            print(f"BENCH first_step {seen[0]:.3f} {time.process_time():.3f}", file=sys.stderr)
        if on_step is not None:
            on_step(monitor_step)

    return replay_log(*args, on_step=step, **kwargs)

command.replay_log = noting_the_first_step
code = cli.main(sys.argv[1:])
from fdi_service.estimation import kernel_cache
print("BENCH background", *[p.pid for p in kernel_cache._started.values()], file=sys.stderr)
sys.exit(code)
"""


def _one_replay(tlog: Path, env: dict[str, str], timeout_s: float) -> dict[str, float]:
    """``fdi-service replay TLOG`` once: seconds from Popen to its first step and the CPU
    seconds it had used by then; a background compile it started is stopped by its pid."""
    command = [sys.executable, "-c", _REPLAY, "replay", str(tlog), "--no-progress"]
    env = dict(env, BENCH_T0=repr(time.time()))
    done = subprocess.run(
        command, env=env, capture_output=True, text=True, timeout=timeout_s, check=False,
        cwd=tlog.parent,
    )  # fmt: skip
    figures: dict[str, float] = {}
    for line in done.stderr.splitlines():
        words = line.split()
        if words[:2] == ["BENCH", "first_step"]:
            figures = {"first_step_s": float(words[2]), "first_step_cpu_s": float(words[3])}
        elif words[:2] == ["BENCH", "background"]:
            for pid in words[2:]:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(int(pid), signal.SIGTERM)  # its own session: it and its children
            figures["background_compiles_stopped"] = [int(pid) for pid in words[2:]]
    if done.returncode != 0 or "first_step_s" not in figures:
        raise RuntimeError(f"fdi-service replay failed (exit {done.returncode}): {done.stderr}")
    return figures


def bench_replay_startup(
    starts: int = 3,
    empty_cache: bool = False,
    kernels: str | None = None,
    checkout: Path | None = None,
) -> dict[str, Any]:
    """``fdi-service replay`` of a 20 s simulator .tlog ``starts`` times, to its first step."""
    runs = []
    with tempfile.TemporaryDirectory() as folder:
        tlog = Path(folder) / "replay.tlog"
        tlog.write_bytes(_simulator_log(20.0))
        for _ in range(starts):
            with tempfile.TemporaryDirectory() as cache:
                env = _environment(cache if empty_cache else None, kernels, checkout)
                runs.append(_one_replay(tlog, env, 300.0))
    return _starts_summary(runs, empty_cache, kernels or "[kernels] logs")


# where a start's time goes, in one process (the daemon's steps up to its first real one)
_PHASES = """
import json, sys, time
marks = [("start", time.perf_counter(), time.process_time())]
def mark(name):
    marks.append((name, time.perf_counter(), time.process_time()))
from fdi_service.cli import build_parser
build_parser(("run",))
mark("import the CLI and the run command")
from fdi_service.service import Service
mark("import the service")
import fdi_service
assert fdi_service.__file__.startswith(sys.argv[2]), fdi_service.__file__
from fdi_service.config import load_config, with_airframe
config = with_airframe(load_config(None), sys.argv[1])
mark("configuration")
from fdi_service.airframes import load_airframe
load_airframe(sys.argv[1])
mark("airframe file")
config["link"] = dict(config.get("link", {}), connect="udpin:127.0.0.1:0", out=[])
service = Service(config)
mark("monitor (model, supervisor, kernel choice)")
service.rehearse_fault()
mark("rehearsal of a fault")
print(json.dumps({b[0]: [round(b[1] - a[1], 3), round(b[2] - a[2], 3)]
                  for a, b in zip(marks, marks[1:])}))
"""


def phases(airframe: str = "zagi", checkout: Path | None = None) -> dict[str, Any]:
    """Wall and CPU seconds of each phase of a daemon's start before its links open (an empty
    numba cache; ``[kernels] live``), and the interpreter's own start (``python -c pass``)."""
    with tempfile.TemporaryDirectory() as cache:
        env = _environment(cache, None, checkout)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], env=env, check=True, cwd=cache)
        interpreter = time.perf_counter() - t0
        out = subprocess.run(
            [sys.executable, "-c", _PHASES, airframe, str(checkout or CHECKOUT)],
            env=env, capture_output=True, text=True, check=True, timeout=120, cwd=cache,
        )  # fmt: skip
    figures = {"interpreter start": [round(interpreter, 3), None]}
    figures |= json.loads(out.stdout.strip().splitlines()[-1])
    return {"airframe": airframe, "wall_s, cpu_s": figures, "load_average": os.getloadavg()[0]}


ALFA = "alfa/carbonZ_2018-09-11-15-06-34_1_rudder_right_failure.tlog"  # in FDI_REAL_DATA


def alfa_log() -> Path:
    """The ALFA flight streamed for an identified airframe: under FDI_REAL_DATA, else in the
    shared data beside the checkout or beside a folder holding it (a worktree's)."""
    if os.environ.get("FDI_REAL_DATA"):
        return Path(os.environ["FDI_REAL_DATA"]) / ALFA
    here = Path(__file__).resolve().parents[2]
    for folder in here.parents:
        candidate = folder / "shared" / "data" / "real" / ALFA
        if candidate.is_file():
            return candidate
    return here.parent / "shared" / "data" / "real" / ALFA


def _status(pid: int) -> dict[str, int]:
    """The memory figures of /proc/PID/status, kB."""
    keys = ("VmRSS", "VmHWM", "RssAnon", "RssFile")
    figures = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in keys:
            figures[key] = int(value.split()[0])
    return figures


def _mapped(pid: int) -> dict[str, bool]:
    """Whether numba's LLVM and pyarrow are loaded in the process."""
    maps = Path(f"/proc/{pid}/maps").read_text()
    return {"llvmlite": "libllvmlite" in maps, "pyarrow": "libarrow" in maps}


def daemon_memory(
    airframe: str = "zagi",
    seconds: float = 20.0,
    log: Path | None = None,
    checkout: Path | None = None,
) -> dict:
    """The daemon's memory after ``seconds`` on a stream at its own pace: a simulator log
    for the ZAGI, the ALFA flight ``log`` for an identified airframe (carbonz); ``checkout``,
    the code run."""
    if airframe == "zagi":
        frames = tlog_frames(_simulator_log(seconds + 10.0))
    else:
        frames = tlog_frames((log or alfa_log()).read_bytes())
        start = frames[0][0] + 30.0  # in the air
        frames = [(t, f) for t, f in frames if t >= start]
    env = _environment(None, None, checkout)
    with fed_daemon(frames, "--airframe", airframe, env=env, stream_first=False) as daemon:
        rx, deadline, steps = daemon.rx, time.monotonic() + seconds, 0
        while time.monotonic() < deadline:  # drain what it sends, count its steps
            rx.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                steps += message_id(rx.recv(65536)) == FDI_STATUS_ID
            except TimeoutError:
                break
        figures = {"airframe": airframe, "seconds": seconds, "fdi_status_received": steps}
        figures |= _status(daemon.proc.pid) | _mapped(daemon.proc.pid)
    return figures


def memory_side_by_side(
    airframes: list[str], seconds: float, log: Path | None, checkouts: list[Path | None]
) -> dict[str, Any]:
    """:func:`daemon_memory` of each airframe for each checkout, and a table of RSS in MB
    (rows: checkouts; columns: airframes), with the load average beside it."""
    runs, table = [], {}
    for checkout in checkouts:
        row = {}
        for airframe in airframes:
            figures = daemon_memory(airframe, seconds, log, checkout)
            figures["checkout"] = str(checkout or "this one")
            runs.append(figures)
            row[airframe] = round(figures["VmRSS"] / 1024, 1)
        table[str(checkout or "this one")] = row
    return {"rss_mb": table, "load_average": os.getloadavg()[0], "runs": runs}


def _airframes(asked: str | None, log: Path | None) -> list[str]:
    if asked:
        return [asked]
    return ["zagi", "carbonz"] if (log or alfa_log()).is_file() else ["zagi"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="the daemon's start-up and memory")
    parser.add_argument("starts", nargs="?", type=int, default=3)
    parser.add_argument("--empty-cache", action="store_true")
    parser.add_argument("--kernels", choices=("numpy", "auto", "compiled"))
    parser.add_argument("--phases", action="store_true", help="where a start's time goes")
    parser.add_argument("--memory", action="store_true")
    parser.add_argument("--airframe", help="one airframe (default: zagi and carbonz)")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--log", type=Path, help="the .tlog streamed for an identified airframe")
    parser.add_argument(
        "--checkout", action="append", type=Path, default=[], metavar="DIR",
        help="also measure the code of this checkout, in the same run (repeatable)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    checkouts: list[Path | None] = [None, *(c.resolve() for c in args.checkout)]
    if args.memory:
        airframes = _airframes(args.airframe, args.log)
        figures = memory_side_by_side(airframes, args.seconds, args.log, checkouts)
    elif args.phases:
        figures = {
            str(c or "this one"): [phases(a, c) for a in _airframes(args.airframe, None)]
            for c in checkouts
        }
    else:
        figures = {
            str(c or "this one"): {
                "daemon": bench_startup(args.starts, 30.0, args.empty_cache, args.kernels, c),
                "replay": bench_replay_startup(args.starts, args.empty_cache, args.kernels, c),
            }
            for c in checkouts
        }
    print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
