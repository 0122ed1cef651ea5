"""The PX4 MAVLink profile end to end: a simulator stream re-stamped as a PX4 autopilot (its
HEARTBEAT says MAV_AUTOPILOT_PX4, no AOA_SSA) chooses the profile and drives the monitor."""

from __future__ import annotations

from pathlib import Path

import pytest
from _replay_support import MAV_AUTOPILOT_PX4, as_px4, shared_sim_log

from fdi_service.config import load_config, merge
from fdi_service.logs.profiles import HeartbeatProfile
from fdi_service.mavlink import dialect
from fdi_service.monitor import Monitor
from fdi_service.replay import replay_log
from sim_bridge.tlog import iter_tlog


def test_px4_heartbeat_selects_the_profile_and_the_monitor_isolates(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    tlog, _ = shared_sim_log(  # test_px4_live's flight too (tests/_shared.py)
        tmp_path_factory, "sim", "--fault", "bias:theta:0.2@20-", "--rate", "AOA_SSA=0",
        "--rate", "LOCAL_POSITION_NED=0", duration=40.0,
    )  # fmt: skip
    px4 = tmp_path / "px4.tlog"
    as_px4(tlog, px4)
    chooser = HeartbeatProfile(system_id=1, component_id=1)
    for _, msg in iter_tlog(px4.read_bytes(), dialect.load()):
        if chooser.feed(msg):
            break
    assert chooser.autopilot == MAV_AUTOPILOT_PX4 and chooser.profile == "px4"
    config = merge(load_config(), {"ingest": {"profile": chooser.profile}})
    monitor = Monitor(config)
    assert "AOA_SSA" not in monitor.wanted_messages and "ALTITUDE" in monitor.wanted_messages
    report = replay_log(px4, config, monitor=monitor).report
    assert report["stats"]["steps"] == 401
    isolated = [e for e in report["events"] if e["type"] == "isolated"]
    assert isolated and isolated[0]["channel"] == "theta" and isolated[0]["time_s"] >= 20.0
    assert report["stats"]["missing_steps"]["beta"] == 401  # PX4 streams no AOA/SSA
