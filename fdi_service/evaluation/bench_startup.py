"""Start-up benchmark: the real daemon (``fdi-service run``) from process start to its first step.

A simulator log (``sim-bridge run --fast``) is streamed at its own pace to a loopback port,
from before the daemon starts; the daemon is started on that port with ``--out`` to a socket
of ours. Its first FDI_STATUS marks the first supervisor step (FDI_STATUS goes out at once on
the first step and never before one); its first HEARTBEAT, that it is up and listening. Figures,
seconds from ``Popen``: ``listening_s`` and ``first_step_s`` per start, and their medians.
The numba cache is whatever ``NUMBA_CACHE_DIR`` (or the default) holds: warm it first
(``python -m fdi_service.commands.warm``) for the warm figure. A benchmark, not a test.
"""

from __future__ import annotations

import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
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


def _stream(frames: list[tuple[float, bytes]], port: int, stop: threading.Event) -> None:
    """Send the frames to 127.0.0.1:port at the log's pace until done or stopped."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        t0, first = time.perf_counter(), frames[0][0]
        for stamp, frame in frames:
            delay = (stamp - first) - (time.perf_counter() - t0)
            if delay > 0 and stop.wait(delay):
                return
            sock.sendto(frame, ("127.0.0.1", port))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _message_id(frame: bytes) -> int | None:
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5] if len(frame) >= 6 and frame[0] == 0xFE else None


def _first_arrivals(rx: socket.socket, t0: float, timeout_s: float) -> dict[str, float]:
    """Seconds from t0 to the first HEARTBEAT and the first FDI_STATUS received on ``rx``."""
    seen: dict[str, float] = {}
    while "first_step_s" not in seen and time.perf_counter() - t0 < timeout_s:
        rx.settimeout(max(0.01, timeout_s - (time.perf_counter() - t0)))
        try:
            data = rx.recv(65536)
        except TimeoutError:
            break
        msg_id, now = _message_id(data), time.perf_counter() - t0
        if msg_id == HEARTBEAT_ID:
            seen.setdefault("listening_s", now)
        elif msg_id == FDI_STATUS_ID:
            seen["first_step_s"] = now
    return seen


def _one_start(frames: list[tuple[float, bytes]], timeout_s: float) -> dict[str, float]:
    port = _free_port()
    daemon = Path(sys.executable).parent / "fdi-service"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        out = f"udp:127.0.0.1:{rx.getsockname()[1]}"
        stop = threading.Event()
        sender = threading.Thread(target=_stream, args=(frames, port, stop), daemon=True)
        sender.start()
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [str(daemon), "run", "--connect", f"udpin:127.0.0.1:{port}", "--out", out, "--quiet"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            seen = _first_arrivals(rx, t0, timeout_s)
        finally:
            stop.set()
            proc.terminate()
            proc.wait(30)
            sender.join(5)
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


def bench_startup(starts: int = 3, timeout_s: float = 30.0) -> dict[str, Any]:
    """Start the daemon ``starts`` times against a streamed simulator log (see above)."""
    frames = tlog_frames(_simulator_log(timeout_s + 10.0))
    runs = [_one_start(frames, timeout_s) for _ in range(starts)]
    return {
        "starts": runs,
        "first_step_s_median": statistics.median(r["first_step_s"] for r in runs),
        "listening_s_median": statistics.median(r.get("listening_s", float("nan")) for r in runs),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(bench_startup(int(sys.argv[1]) if len(sys.argv) > 1 else 3), indent=2))
