"""The live service on a PX4 stream over 127.0.0.1: with no profile in the config the first
HEARTBEAT (MAV_AUTOPILOT_PX4) chooses the px4 profile, whose ACTUATOR_OUTPUT_STATUS carries
the servo outputs; the monitor isolates the pitch-attitude bias. A profile named in the config
is kept."""

from __future__ import annotations

import asyncio
import json
import socket
from pathlib import Path

import pytest
from _replay_support import as_px4, records, shared_sim_log

from fdi_service.config import load_config, merge
from fdi_service.mavlink import dialect
from fdi_service.service import EventReport, Service

pytestmark = [pytest.mark.network]


@pytest.fixture(scope="module")
def px4_frames(tmp_path_factory: pytest.TempPathFactory) -> list[bytes]:
    """A 40 s simulator flight, pitch bias from 20 s, as PX4 sends it (no AOA_SSA)."""
    folder = tmp_path_factory.mktemp("px4")
    tlog, _ = shared_sim_log(  # test_px4_profile's flight too (tests/_shared.py)
        tmp_path_factory, "sim", "--fault", "bias:theta:0.2@20-", "--rate", "AOA_SSA=0",
        "--rate", "LOCAL_POSITION_NED=0", duration=40.0,
    )  # fmt: skip
    px4 = folder / "px4.tlog"
    as_px4(tlog, px4, actuator_status=True)
    data = px4.read_bytes()
    return [data[offset + 8 : offset + length] for offset, length in records(data)]


async def _serve(frames: list[bytes], config: dict, report: Path) -> dict:
    """Send ``frames`` to a Service on 127.0.0.1 as fast as it reads them; its summary."""
    config["link"].update(connect="udpin:127.0.0.1:0", send_on_connect=False)
    config["outputs"]["print_alerts"] = False
    service = Service(config, module=dialect.load())
    service.sinks.append(EventReport(report, service.summary))
    stop = asyncio.Event()
    task = asyncio.create_task(service.run(stop))
    await asyncio.wait_for(service.started.wait(), 10)
    loop = asyncio.get_running_loop()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot:
        for i, frame in enumerate(frames):
            autopilot.sendto(frame, service.source.local_address)
            deadline = loop.time() + 5  # UDP drops what overflows the buffer: let it catch up
            while i % 10 == 9 and service.source.stats.reads <= i and loop.time() < deadline:
                await asyncio.sleep(0.0005)
        await asyncio.sleep(0.3)
    stop.set()
    return await asyncio.wait_for(task, 10)


def test_px4_heartbeat_switches_the_live_profile(px4_frames, tmp_path: Path, capsys) -> None:
    summary = asyncio.run(_serve(px4_frames, load_config(), tmp_path / "report.json"))
    assert summary["profile"] == "px4"
    # said on stderr: stdout carries the alerts and what `bench --live --json` prints
    said = capsys.readouterr()
    assert "profile px4" in said.err and "profile" not in said.out
    monitor = summary["monitor"]
    assert summary["autopilot_frames"] == len(px4_frames) == monitor["frames"]
    # the frames nobody reads (SYS_STATUS, NAV_CONTROLLER_OUTPUT, ...) were counted, not built
    assert summary["codec"]["unbuilt"] == len(px4_frames) - monitor["messages"] > 0
    assert monitor["steps"] == 401 and monitor["rejected_steps"] == 0
    assert monitor["control_unknown_steps"] == 0  # every step has its ACTUATOR_OUTPUT_STATUS
    events = json.loads((tmp_path / "report.json").read_text())["events"]
    isolated = [e for e in events if e["type"] == "isolated"]
    assert isolated and isolated[0]["channel"] == "theta"


def test_a_profile_in_the_config_is_kept(px4_frames, tmp_path: Path) -> None:
    config = merge(load_config(), {"ingest": {"profile": "ardupilot"}})
    summary = asyncio.run(_serve(px4_frames, config, tmp_path / "report.json"))
    assert summary["profile"] == "ardupilot"
    # ArduPilot's sources have no ACTUATOR_OUTPUT_STATUS: no servo command reaches the monitor
    monitor = summary["monitor"]
    assert monitor["control_unknown_steps"] == monitor["steps"] == 401
