"""`fdi-service demo [--scenario NAME] [--speed X] [--out DIR]`: the end-to-end loopback demo.

Starts the monitor listening on 127.0.0.1, then the bundled ZAGI simulator sending MAVLink to
it with a fault scenario; the monitor's alerts appear on this terminal (and the simulator shows
what it received back), the monitor writes a Rerun recording and a JSON report, and both stop
by themselves. Exit 0 only if the expected alert arrived.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

# What each bundled paper scenario must make the monitor say.
EXPECTED = {
    "paper_bias": "sensor fault theta",
    "paper_noise": "sensor fault theta",
    "paper_actuator": "actuator fault elevator",
}


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="end-to-end demo on loopback: simulator -> monitor -> alerts, .rrd, report",
        description="Run the bundled simulator and the monitor on 127.0.0.1 with a fault "
        "scenario; print the alerts; write a Rerun recording and a JSON report.",
    )
    parser.add_argument("--scenario", default="paper_bias", help="bundled scenario name")
    parser.add_argument("--speed", type=float, default=10.0, help="time scale (default 10x)")
    parser.add_argument("--out", type=Path, default=Path("out"), help="folder for the outputs")
    parser.set_defaults(func=run)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


READY_LINE = "fdi-service: monitoring "  # printed once the link is bound and the monitor built


_TERMINAL = threading.Lock()  # the two relays' lines, one whole line at a time


def _relay(stream, prefix: str, ready: threading.Event | None = None) -> None:
    for line in iter(stream.readline, ""):
        with _TERMINAL:  # print writes a line and its newline apart: the other relay's came between
            print(f"{prefix} {line.rstrip()}", flush=True)
        if ready is not None and line.startswith(READY_LINE):
            ready.set()


def _start(
    command: list[str], prefix: str, ready: threading.Event | None = None
) -> tuple[subprocess.Popen, threading.Thread]:
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    relay = threading.Thread(target=_relay, args=(process.stdout, prefix, ready), daemon=True)
    relay.start()
    return process, relay


def _stop(process: subprocess.Popen, timeout: float = 15.0) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)
    return process.returncode


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    rrd, report = out / "demo.rrd", out / "demo-report.json"
    port = _free_udp_port()
    expected = EXPECTED.get(args.scenario, "FDI")
    service_cmd = [sys.executable, "-m", "fdi_service.cli", "run"]
    service_cmd += ["--connect", f"udpin:127.0.0.1:{port}", "--rerun", f"save:{rrd}"]
    service_cmd += ["--report", str(report)]
    sim_cmd = [sys.executable, "-m", "sim_bridge.cli", "run", "--scenario", args.scenario]
    sim_cmd += ["--udp", f"127.0.0.1:{port}", "--speed", str(args.speed)]
    sim_cmd += ["--expect", expected]
    print(f"demo: monitor on udpin:127.0.0.1:{port}; simulator: {args.scenario} at {args.speed}x")
    ready = threading.Event()
    deadline = time.monotonic() + 60.0
    service, service_relay = _start(service_cmd, "[fdi-service]", ready)
    simulator = None
    try:
        # the first datagram waits for the monitor (start-up loads the compiled kernels)
        while not ready.wait(0.1) and service.poll() is None and time.monotonic() < deadline:
            pass
        if service.poll() is not None or not ready.is_set():
            print("demo: the monitor did not start", file=sys.stderr)
            return 1
        simulator, sim_relay = _start(sim_cmd, "[sim-bridge] ")
        sim_code = simulator.wait(timeout=600)
        sim_relay.join(5)
    finally:
        if simulator is not None and simulator.poll() is None:
            _stop(simulator)
        service_code = _stop(service)
        service_relay.join(5)
    return _summarise(report, rrd, expected, sim_code, service_code)


def _summarise(report: Path, rrd: Path, expected: str, sim_code: int, service_code: int) -> int:
    print()
    if report.exists():
        events = json.loads(report.read_text()).get("events", [])
        print(f"demo: {len(events)} events in {report}:")
        for event in events:
            label = " ".join(str(event.get(k) or "") for k in ("fault_class", "channel")).strip()
            # autopilot (simulated) time; time_s is the monitor's wall clock, 10x slower here
            print(f"  flight t={event['boot_time_s']:6.1f} s  {event['type']:<9} {label}")
    if rrd.exists():
        print(f"demo: Rerun recording {rrd} ({rrd.stat().st_size} bytes); open it with:")
        print(f"  .venv/bin/rerun {rrd}")
    ok = sim_code == 0 and service_code == 0
    verdict = "arrived" if sim_code == 0 else "did NOT arrive"
    print(f"demo: expected alert '{expected}' {verdict}; monitor exit code {service_code}")
    return 0 if ok else 1
