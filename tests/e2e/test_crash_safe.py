"""SIGKILL the live service mid-flight: the events it had announced are in REPORT.events.jsonl,
and every Rerun segment but the last passes `rerun rrd verify`.

Real processes on 127.0.0.1: sim-bridge flies paper_bias (theta bias from 30 s) at 10x real
time into `fdi-service run`; Rerun segments are cut every 1.2 s of service time so that a short
run has several. Bounded: the simulator runs 70 s of flight (7 s); the kill comes 2.5 s after
the "fault detected" alert (about 5.5 s in on a quiet machine; later under load, not earlier).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fdi_service.outputs.report import read_journal

pytestmark = [pytest.mark.e2e, pytest.mark.network, pytest.mark.slow]
BIN = Path(sys.executable).parent
KILL_AFTER_ALERT_S = 2.5


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _read_lines(proc: subprocess.Popen, lines: list[tuple[float, str]]) -> None:
    for line in proc.stdout:
        lines.append((time.monotonic(), line.rstrip("\n")))


def test_sigkill_loses_no_announced_event_and_only_the_last_segment(tmp_path):
    env = dict(os.environ, FDI_SERVICE_CACHE=str(tmp_path / "cache"), PYTHONUNBUFFERED="1")
    port = _free_udp_port()
    config, report, rrd = tmp_path / "c.toml", tmp_path / "r.json", tmp_path / "live.rrd"
    config.write_text("[rerun]\nsegment_minutes = 0.02\n")
    service = subprocess.Popen(
        [str(BIN / "fdi-service"), "run", "--connect", f"udpin:127.0.0.1:{port}",
         "--config", str(config), "--report", str(report), "--rerun", f"save:{rrd}"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
    )  # fmt: skip
    lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=_read_lines, args=(service, lines), daemon=True)
    reader.start()
    sim = None
    try:
        deadline = time.monotonic() + 30
        while not any("monitoring" in text for _, text in lines):
            assert time.monotonic() < deadline and service.poll() is None, lines
            time.sleep(0.05)
        sim = subprocess.Popen(
            [str(BIN / "sim-bridge"), "run", "--scenario", "paper_bias", "--duration", "70",
             "--speed", "10", "--udp", f"127.0.0.1:{port}", "--quiet"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        deadline = time.monotonic() + 40
        while not any("fault detected" in text for _, text in lines):
            assert time.monotonic() < deadline and service.poll() is None, lines
            time.sleep(0.05)
        time.sleep(KILL_AFTER_ALERT_S)
        killed_at = time.monotonic()
        service.send_signal(signal.SIGKILL)
        service.wait(10)
    finally:
        for proc in (sim, service):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
    reader.join(5)
    announced = [text for t, text in lines if t <= killed_at - 1.0 and "] FDI: " in text]
    assert any("fault detected" in text for text in announced), lines  # the run got that far
    header, events = read_journal(tmp_path / "r.json.events.jsonl")
    assert header is not None and header["airframe"] == "zagi"  # written before any event
    types = [e["type"] for e in events]
    assert types.count("detected") >= sum("fault detected" in t for t in announced)
    assert types.count("isolated") >= sum("sensor fault" in t for t in announced)
    assert not report.exists()  # the summary is written at exit only, and atomically

    segments = [rrd, *sorted(tmp_path.glob("live.[0-9][0-9][0-9].rrd"))]  # in order
    assert rrd.exists() and len(segments) >= 3, segments
    rerun = BIN / "rerun"
    for segment in segments[:-1]:
        result = subprocess.run(
            [str(rerun), "rrd", "verify", str(segment)], capture_output=True, text=True, timeout=60
        )
        assert result.returncode == 0, (segment, result.stderr)
