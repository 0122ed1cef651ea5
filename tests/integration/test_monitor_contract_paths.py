"""The replay, the Rerun recording, the report and the daemon run the ZAGI's RAKF and an
identified airframe (the ALFA Carbon Z) through the same code, asking neither its type: every
series the monitor's layout names has a row per step, and the daemon's FDI_STATUS counts the
monitor's own channels."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from _replay_support import real_data_dir, shared_recorded_replay, shared_sim_log

from fdi_service.config import load_config, with_airframe
from fdi_service.monitor import make_monitor

RERUN = Path(sys.executable).parent / "rerun"
FLIGHT = real_data_dir() / "alfa" / "carbonZ_2018-09-11-17-55-30_1_right_aileron_failure.tlog"
CHUNK = re.compile(r"with (\d+) rows .*? - (/\S+) - data columns: \[(.*)\]")


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    # the flight test_rerun_rrd replays too
    fault = ("--fault", "bias:theta:0.3@10-20")
    sim, _ = shared_sim_log(tmp_path_factory, "fault", *fault, duration=30.0)
    return {"zagi": sim, "carbonz": FLIGHT}


@pytest.mark.parametrize(("airframe", "named"), [("zagi", "theta"), ("carbonz", "aileron_right")])
def test_replay_records_every_series_of_the_monitors_layout(
    logs, airframe, named, tmp_path_factory
):
    if not logs[airframe].is_file():
        pytest.skip(f"ALFA flight not in {logs[airframe].parent}")
    if not RERUN.exists():
        pytest.skip("the rerun CLI of rerun-sdk is not installed in this environment")
    # the carbonz recording is test_rerun_identified's too
    rrd, report = shared_recorded_replay(tmp_path_factory, logs[airframe], airframe)
    printed = subprocess.run(
        [str(RERUN), "rrd", "print", "-v", str(rrd)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    rows: Counter[str] = Counter()
    for count, entity, columns in CHUNK.findall(printed):
        if "Scalars:scalars" in columns:
            rows[entity] += int(count)
    layout = make_monitor(with_airframe(load_config(), airframe)).plot_layout
    steps = report["stats"]["steps"]
    assert steps > 250
    for lines in layout.lines:
        assert rows[f"/{lines.entity}"] == steps, lines.entity
    assert set(rows) == {f"/{lines.entity}" for lines in layout.lines}
    isolated = [e["channel"] for e in report["events"] if e["type"] == "isolated"]
    assert isolated[:1] == [named]


def test_the_daemon_runs_an_identified_airframe_and_masks_its_own_channels():
    """The ALFA flight's frames, as the autopilot sent them, into the daemon with carbonz:
    steps and the failure come out, and FDI_STATUS's missing mask is built on its signals."""
    from pymavlink import mavutil

    from fdi_service.mavlink import dialect
    from fdi_service.service import Service

    if not FLIGHT.is_file():
        pytest.skip(f"ALFA flight not in {FLIGHT.parent}")
    config = with_airframe(load_config(), "carbonz")
    config["link"].update(connect="udpin:127.0.0.1:0")  # never opened: fed directly
    config["outputs"]["print_alerts"] = False
    clock = [0.0]
    module = dialect.load()
    service = Service(config, module=module, clock=lambda: clock[0])
    monitor = service.monitor
    assert service.alerts.measurement_names == monitor.channel_names
    log = mavutil.mavlink_connection(str(FLIGHT))
    first = None
    while (msg := log.recv_match()) is not None:
        if msg.get_type() == "BAD_DATA":
            continue
        first = msg._timestamp if first is None else first
        clock[0] = msg._timestamp - first
        service._from_autopilot(bytes(msg.get_msgbuf()))
    service._finish()
    summary = service.summary()
    assert summary["internal_errors"] == 0, summary["errors"]
    assert summary["monitor"]["steps"] > 1000
    assert summary["monitor"]["events"].get("isolated", 0) >= 1
    status = service.alerts.fdi_status(_with_missing(service, "airspeed"), 0.0)
    assert status.missing_mask == 1 << monitor.channel_names.index("airspeed")


def _with_missing(service, channel: str):
    from dataclasses import replace

    return replace(service.alerts.latest, missing=(channel,))
