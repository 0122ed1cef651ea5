"""End to end on loopback: sim-bridge -> fdi-service -> a pymavlink receiver and MAVProxy.

Real processes, real UDP sockets on 127.0.0.1, the bundled paper_bias scenario (pitch-attitude
bias from 30 s to 60 s) at 20x real time, the demo's pace: the ZAGI monitor steps on the
autopilot's clock (751 steps at either pace), so the pace changes nothing it decides. Every wait
is bounded; every process is stopped in a finally block by its pid.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fdi_service import cli
from fdi_service.mavlink import dialect
from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.statustext import StatusTextAssembler
from tests._cli import in_process

pytestmark = [pytest.mark.e2e, pytest.mark.network, pytest.mark.slow]
BIN = Path(sys.executable).parent
SPEED = 20.0
ISOLATION_TEXT = "FDI: sensor fault theta (pitch attitude) - using RKF"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _wait_for_lines(path: Path, needles: list[str], timeout: float = 5.0) -> None:
    """Until each of ``needles`` is in the file ``path`` (MAVProxy's console), for at most
    ``timeout`` s: the assertions below say which is missing."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = path.read_text(errors="replace")
        if all(needle in text for needle in needles):
            return
        time.sleep(0.05)


def _service_cmd(*args: str) -> list[str]:
    return [str(BIN / "fdi-service"), "run", *args]


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return dialect.load(tmp_path_factory.mktemp("cache"))


def test_simulator_service_pymavlink_and_mavproxy(tmp_path, fdi):
    env = dict(os.environ, FDI_SERVICE_CACHE=str(tmp_path / "cache"), PYTHONUNBUFFERED="1")
    service_port, gcs_port, mavproxy_port = (_free_udp_port() for _ in range(3))
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", gcs_port))
    gcs.settimeout(0.2)
    report = tmp_path / "report.json"
    rrd = tmp_path / "live.rrd"
    key = tmp_path / "signing.key"
    key.write_text("zagi field test passphrase\n")  # hashed with SHA-256, as MAVProxy does
    mp_out = open(tmp_path / "mavproxy.out", "w+")  # noqa: SIM115 - closed in finally
    procs: list[subprocess.Popen] = []
    try:
        mavproxy = subprocess.Popen(
            [
                str(BIN / "mavproxy.py"),
                f"--master=udpin:127.0.0.1:{mavproxy_port}",
                "--non-interactive",
                "--nowait",
                "--no-state",
            ],
            stdout=mp_out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=tmp_path,
            env=env,
        )
        procs.append(mavproxy)
        service = subprocess.Popen(
            _service_cmd(
                "--connect",
                f"udpin:127.0.0.1:{service_port}",
                "--out",
                f"udp:127.0.0.1:{gcs_port}",
                "--out",
                f"udp:127.0.0.1:{mavproxy_port}",
                "--report",
                str(report),
                "--rerun",
                f"save:{rrd}",
                "--summary-json",
                "--signing-key",
                str(key),
                "--require-signing",  # the whole run is signed: the simulator signs too
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        procs.append(service)
        # the service is up when its heartbeat reaches the ground station
        codec, assembler = Codec(fdi), StatusTextAssembler()
        msgs: list = []
        deadline = time.monotonic() + 20
        while not any(m.get_type() == "HEARTBEAT" for m in msgs):
            assert time.monotonic() < deadline, "no heartbeat from fdi-service"
            assert service.poll() is None, service.communicate()[1]
            with contextlib.suppress(TimeoutError):
                msgs += codec.feed(gcs.recv(65536))
        sim = subprocess.Popen(
            [
                str(BIN / "sim-bridge"),
                "run",
                "--udp",
                f"127.0.0.1:{service_port}",
                "--scenario",
                "paper_bias",
                "--duration",
                "75",
                "--speed",
                str(SPEED),
                "--signing-key",
                str(key),
                "--quiet",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        procs.append(sim)
        texts: list[tuple[int, str]] = []
        deadline = time.monotonic() + 75 / SPEED + 20
        while time.monotonic() < deadline:
            try:
                new = codec.feed(gcs.recv(65536))
            except TimeoutError:
                new = []
            msgs += new
            texts += [
                t for t in (assembler.add(m) for m in new if m.get_type() == "STATUSTEXT") if t
            ]
            if sim.poll() is not None and any("cleared" in t for _, t in texts):
                break
        assert sim.wait(10) == 0, sim.communicate()[1]
        _wait_for_lines(tmp_path / "mavproxy.out", ["AP: FDI: fault detected", ISOLATION_TEXT])
        _stop(service)
        out, err = service.communicate(timeout=10)
        assert service.returncode == 0, err
    finally:
        for proc in reversed(procs):
            _stop(proc, signal.SIGINT if proc is procs[0] else signal.SIGTERM)
        gcs.close()
        mp_out.flush()
        mp_out.seek(0)
        mavproxy_text = mp_out.read()
        mp_out.close()

    # pymavlink receiver: alert texts in order, with their severities
    severities = {text: sev for sev, text in texts}
    isolation = [t for t in severities if t.startswith(ISOLATION_TEXT)]
    assert isolation, texts
    assert severities[isolation[0]] == 2  # CRITICAL
    detected = [t for _, t in texts if t.startswith("FDI: fault detected")]
    assert detected and severities[detected[0]] == 4  # WARNING
    cleared = [t for _, t in texts if t.startswith("FDI: fault cleared (sensor theta)")]
    assert cleared and severities[cleared[0]] == 5  # NOTICE
    assert texts.index((2, isolation[0])) > texts.index((4, detected[0]))
    # FDI_STATUS decodes and shows the isolated sensor fault at some point
    status = [m for m in msgs if m.get_type() == "FDI_STATUS"]
    assert status and any(
        m.state == fdi.FDI_STATE_SENSOR_FAULT and m.channel_name == "theta" for m in status
    )
    assert all(len(m.scale_factors) == 9 and len(m.fading_factors) == 9 for m in status)
    assert {m.get_type() for m in msgs} <= {
        "HEARTBEAT",
        "STATUSTEXT",
        "FDI_STATUS",
        "NAMED_VALUE_FLOAT",
    }
    assert {m.get_srcComponent() for m in msgs} == {191}
    assert any(m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "FDI_NQI" for m in msgs)
    # MAVProxy, a real ground station, printed the reassembled (chunked) isolation text
    assert f"AP: {isolation[0]}" in mavproxy_text, mavproxy_text[-2000:]
    assert "AP: FDI: fault detected" in mavproxy_text
    # SIGTERM: clean stop, summary and report written
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["codec"]["frames"] > 1000 and summary["codec"]["bad_crc"] == 0
    assert summary["require_signing"] and summary["codec"]["unsigned_refused"] == 0
    assert summary["codec"]["bad_signature"] == 0
    assert summary["monitor"]["steps"] > 600
    events = json.loads(report.read_text())["events"]
    assert [e["type"] for e in events][:3] == ["detected", "isolated", "cleared"]
    assert events[1]["channel"] == "theta" and events[1]["fault_class"] == "sensor"
    # and the Rerun recording was closed complete: the bundled CLI reads the series back
    printed = subprocess.run(
        [str(BIN / "rerun"), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60
    )
    assert printed.returncode == 0, printed.stderr[-500:]
    assert "detector/nqi" in printed.stdout and "channels/theta" in printed.stdout


def test_bad_config_is_refused_before_anything_opens(tmp_path, capfd, monkeypatch):
    """Read from the command run in this process (tests/_cli.py): the answer, not the process."""
    monkeypatch.setenv("FDI_SERVICE_CACHE", str(tmp_path / "cache"))
    bad = tmp_path / "bad.toml"
    bad.write_text('[outputs]\nstatus_rate_hz = 500\n[link]\nconnect = "udpin:0.0.0.0:14550"\n')
    proc = in_process(cli.main, ["run", "--config", str(bad)], capfd)
    assert proc.returncode == 2
    assert "outputs.status_rate_hz = 500.0" in proc.stderr and "between 0" in proc.stderr
    proc = in_process(cli.main, ["run", "--connect", "udp:127.0.0.1:notaport"], capfd)
    assert proc.returncode == 2
    assert "link.connect = 'udp:127.0.0.1:notaport'" in proc.stderr
