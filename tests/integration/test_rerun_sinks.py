"""Rerun sinks on loopback: push to a running receiver (connect) and serve over gRPC (serve).

The receiver is the bundled `rerun` CLI with --save (no window); what it saved is read back.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _replay_support import make_sim_log, replay, zagi_layout

from fdi_service.outputs.rerun_log import RerunConfig, RerunLogger

pytestmark = pytest.mark.network
RERUN = Path(sys.executable).parent / "rerun"


def start(cmd: list[str]) -> subprocess.Popen:
    """The `rerun` entry point runs the viewer binary as a child: give both one process group."""
    return subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )


def stop(proc: subprocess.Popen) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            continue


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


def rows(path: Path, entity: str) -> int:
    out = subprocess.run(
        [str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, timeout=60
    ).stdout
    found = re.findall(r"with (\d+) rows .*? - (/\S+) - data columns: \[(.*)\]", out)
    return sum(int(n) for n, e, cols in found if e == entity and "Scalars:scalars" in cols)


@pytest.fixture(scope="module")
def steps(tmp_path_factory):
    if not RERUN.exists():
        pytest.skip("the rerun CLI of rerun-sdk is not installed")
    tlog, _ = make_sim_log(tmp_path_factory.mktemp("sinks"), "short", duration=5.0)
    _, collected = replay(tlog)
    return collected


def test_connect_pushes_to_a_running_receiver(tmp_path, steps):
    port = free_port()
    saved = tmp_path / "received.rrd"
    receiver = start([str(RERUN), "--port", str(port), "--save", str(saved)])
    try:
        wait_listening(port)
        logger = RerunLogger(layout=zagi_layout(), connect=f"rerun+http://127.0.0.1:{port}/proxy")
        for step in steps:
            logger.log_step(step)
        logger.close()
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and rows(saved, "/detector/nqi") < len(steps):
            time.sleep(0.3)
    finally:
        stop(receiver)
    assert rows(saved, "/detector/nqi") == len(steps) == 51


def test_serve_keeps_the_recording_for_a_late_viewer(tmp_path, steps):
    port, viewer_port = free_port(), free_port()
    saved = tmp_path / "served.rrd"
    config = RerunConfig(serve_port=port, server_memory_limit="16MiB")
    logger = RerunLogger(config, layout=zagi_layout(), serve=True)
    assert logger.serve_url == f"rerun+http://127.0.0.1:{port}/proxy"
    for step in steps:
        logger.log_step(step)
    logger.flush()
    client = start([str(RERUN), logger.serve_url, "--port", str(viewer_port), "--save", str(saved)])
    try:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and rows(saved, "/detector/nqi") < len(steps):
            time.sleep(0.3)
    finally:
        logger.close()
        stop(client)
    assert rows(saved, "/detector/nqi") == len(steps)
    assert rows(saved, "/channels/theta") == len(steps)


def test_no_sink_and_bad_settings_are_refused():
    from fdi_service.config import ConfigError

    with pytest.raises(ValueError, match="at least one"):
        RerunLogger(layout=zagi_layout())
    with pytest.raises(ConfigError) as info:
        RerunLogger.from_config({"server_memory_limit": "lots"}, layout=zagi_layout(), save="x.rrd")
    assert info.value.key == "rerun.server_memory_limit"
