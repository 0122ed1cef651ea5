"""`fdi-service run --airframe carbonz` live: a real ALFA flight (rudder stuck right at 55.5 s)
streamed over loopback UDP at four times its own pace (the identified monitor's grid runs at
the autopilot's pace, so a faster stream is the same flight to it, as from a simulator run
faster than real time); the ground station gets the STATUSTEXT that names the rudder, the
service stops cleanly on SIGTERM once the whole stretch is in, and the report has the event.
Skipped when the shared ALFA flights are absent."""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fdi_service.mavlink import dialect
from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.statustext import StatusTextAssembler
from tests.integration._replay_support import real_data_dir, records

# no_kernels: the identified airframe's daemon is numpy, so the flight runs during the compile
pytestmark = [pytest.mark.e2e, pytest.mark.network, pytest.mark.slow, pytest.mark.no_kernels]
BIN = Path(sys.executable).parent
LOG = real_data_dir() / "alfa" / "carbonZ_2018-09-11-15-06-34_1_rudder_right_failure.tlog"
# 12.5 s of nominal flight, then the failure: the command path's 10 s start-up ends 2.5 s
# before it (from 46 s on, the response test alarms first, on no channel, before the rudder)
START_S, END_S = 43.0, 62.0
RUDDER = "actuator fault rudder"
PACE = 4.0  # flight seconds per second of the stream
SETTLE_S = 1.0  # after the last frame (and the rudder's text): the last datagrams are read


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(not LOG.exists(), reason=f"{LOG} not present")
def test_live_identified_airframe_names_the_stuck_rudder(tmp_path):
    data = LOG.read_bytes()
    frames = []
    for offset, length in records(data):
        stamp = int.from_bytes(data[offset : offset + 8], "big") * 1e-6
        frames.append((stamp, data[offset + 8 : offset + length]))
    first = frames[0][0]
    frames = [(t - first, f) for t, f in frames if START_S <= t - first <= END_S]
    service_port, gcs = _free_port(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    report, recording = tmp_path / "live.json", tmp_path / "live.rrd"
    service = subprocess.Popen(
        [
            str(BIN / "fdi-service"),
            "run",
            "--airframe",
            "carbonz",
            "--connect",
            f"udpin:127.0.0.1:{service_port}",
            "--out",
            f"udp:127.0.0.1:{gcs.getsockname()[1]}",
            "--report",
            str(report),
            "--rerun",
            f"save:{recording}",
            "--duration",  # a bound only: the test stops it once the stretch is in
            str(END_S - START_S + 40),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    codec, assembler = Codec(dialect.load()), StatusTextAssembler()
    texts: list[str] = []
    try:
        deadline = time.monotonic() + 20
        seen_heartbeat = False
        while not seen_heartbeat:  # the service is up when its heartbeat arrives
            assert time.monotonic() < deadline, "no heartbeat from fdi-service"
            assert service.poll() is None, service.communicate()[1]
            with contextlib.suppress(TimeoutError):
                seen_heartbeat = any(
                    m.get_type() == "HEARTBEAT" for m in codec.feed(gcs.recv(65536))
                )
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        origin = time.monotonic() - START_S / PACE
        for stamp, frame in frames:  # at PACE times the flight's own pace
            delay = origin + stamp / PACE - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sender.sendto(frame, ("127.0.0.1", service_port))
        sender.close()
        sent = time.monotonic()
        while time.monotonic() < sent + SETTLE_S or not any(RUDDER in t for t in texts):
            if time.monotonic() > sent + 20:
                break  # the assertions below say what is missing
            with contextlib.suppress(TimeoutError):
                for msg in codec.feed(gcs.recv(65536)):
                    if msg.get_type() == "STATUSTEXT" and (text := assembler.add(msg)):
                        texts.append(text[1])
        service.send_signal(signal.SIGTERM)  # a clean stop: the open step, report, recording
        _out, err = service.communicate(timeout=30)
    finally:
        if service.poll() is None:
            service.kill()
        gcs.close()
    assert service.returncode == 0, err
    rudder = [t for t in texts if RUDDER in t]
    assert rudder, texts
    assert "using AKF" in rudder[0]  # the response model's AKF goes on after an actuator fault
    document = json.loads(report.read_text())
    assert document["stats"]["monitor"]["stream_pace"] == pytest.approx(PACE, rel=0.05)  # 4x
    events = document["events"]
    isolated = [e for e in events if e["type"] == "isolated"]
    assert isolated and isolated[0]["channel"] == "rudder"
    assert not [e for e in events if e["type"] == "detected" and e["channel"] != "rudder"]
    verified = subprocess.run(
        [str(BIN / "rerun"), "rrd", "print", "-vvv", str(recording)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert verified.returncode == 0, verified.stderr
    assert "/servos/rudder" in verified.stdout
    assert "isolated: actuator fault rudder" in verified.stdout
