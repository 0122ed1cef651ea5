"""Start-up benchmark: the real daemon (``fdi-service run``) from process start to its first step.

A simulator log (``sim-bridge run --fast``) is streamed at its own pace to a loopback port,
from before the daemon starts; the daemon is started on that port with ``--out`` to a socket
of ours. Its first FDI_STATUS marks the first supervisor step (FDI_STATUS goes out at once on
the first step and never before one); its first HEARTBEAT, that it is up and listening. Figures,
seconds from ``Popen``: ``listening_s`` and ``first_step_s`` per start, and their medians.
The numba cache is whatever ``NUMBA_CACHE_DIR`` (or the default) holds: warm it first
(``python -m fdi_service.commands.warm``) for the warm figure; ``--empty-cache`` gives each
start a new, empty one (and ``--kernels auto`` or ``compiled`` the daemon's choice of kernels,
``[kernels] live``). ``--memory`` instead streams for a while and reads the daemon's memory
(``/proc/PID/status``) and whether numba's LLVM or pyarrow is loaded (``/proc/PID/maps``), for
the ZAGI on a simulator log or ``--airframe carbonz`` on an ALFA flight. A benchmark, not a
test:

    python -m fdi_service.evaluation.bench_startup [STARTS] [--empty-cache] [--kernels MODE]
    python -m fdi_service.evaluation.bench_startup --memory [--airframe carbonz [--log TLOG]]
"""

from __future__ import annotations

import argparse
import contextlib
import os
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


def bench_startup(
    starts: int = 3, timeout_s: float = 30.0, empty_cache: bool = False, kernels: str | None = None
) -> dict[str, Any]:
    """Start the daemon ``starts`` times against a streamed simulator log (see above); with
    ``empty_cache`` each start gets a new, empty numba cache; ``kernels`` sets
    FDI_SERVICE_KERNELS for it."""
    frames = tlog_frames(_simulator_log(timeout_s + 10.0))
    runs = []
    for _ in range(starts):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ)
            if empty_cache:
                env["NUMBA_CACHE_DIR"] = cache
            if kernels:
                env["FDI_SERVICE_KERNELS"] = kernels
            runs.append(_one_start(frames, timeout_s, env))
    return {
        "empty_cache": empty_cache,
        "kernels": kernels or "[kernels] live",
        "starts": runs,
        "first_step_s_median": statistics.median(r["first_step_s"] for r in runs),
        "first_step_cpu_s_median": statistics.median(r["first_step_cpu_s"] for r in runs),
        "load_average": os.getloadavg()[0],
        "listening_s_median": statistics.median(r.get("listening_s", float("nan")) for r in runs),
    }


ALFA = "alfa/carbonZ_2018-09-11-15-06-34_1_rudder_right_failure.tlog"  # in FDI_REAL_DATA


def alfa_log() -> Path:
    """The ALFA flight streamed for an identified airframe: under FDI_REAL_DATA, else the
    shared data beside the checkout (as the tests find it)."""
    root = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
    return Path(os.environ.get("FDI_REAL_DATA") or root) / ALFA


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


def daemon_memory(airframe: str = "zagi", seconds: float = 20.0, log: Path | None = None) -> dict:
    """The daemon's memory after ``seconds`` on a stream at its own pace: a simulator log
    for the ZAGI, the ALFA flight ``log`` for an identified airframe (carbonz)."""
    if airframe == "zagi":
        frames = tlog_frames(_simulator_log(seconds + 10.0))
    else:
        frames = tlog_frames((log or alfa_log()).read_bytes())
        start = frames[0][0] + 30.0  # in the air
        frames = [(t, f) for t, f in frames if t >= start]
    with fed_daemon(frames, "--airframe", airframe, stream_first=False) as daemon:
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


def main(argv: list[str] | None = None) -> int:
    import json

    parser = argparse.ArgumentParser(description="the daemon's start-up and memory")
    parser.add_argument("starts", nargs="?", type=int, default=3)
    parser.add_argument("--empty-cache", action="store_true")
    parser.add_argument("--kernels", choices=("numpy", "auto", "compiled"))
    parser.add_argument("--memory", action="store_true")
    parser.add_argument("--airframe", default="zagi")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--log", type=Path, help="the .tlog streamed for an identified airframe")
    args = parser.parse_args(argv)
    if args.memory:
        print(json.dumps(daemon_memory(args.airframe, args.seconds, args.log), indent=2))
    else:
        figures = bench_startup(args.starts, 30.0, args.empty_cache, args.kernels)
        print(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
