"""The replay, the Rerun recording, the report and the daemon run the ZAGI's RAKF and an
identified airframe (the ALFA Carbon Z) through the same code, asking neither its type: every
series the monitor's layout names has a row per step, and the daemon's FDI_STATUS counts the
monitor's own channels."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from _replay_support import in_mode, real_data_dir, shared_recorded_replay, shared_sim_log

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


def _daemon_fed(
    every_servo: int = 1,
    servo_from_s: float = 0.0,
    silent_at_s: float = math.inf,
    silence_s: float = 0.0,
    flight: Path = FLIGHT,
):
    """The ALFA flight's frames, as the autopilot sent them, fed to the daemon with carbonz
    (one SERVO_OUTPUT_RAW in ``every_servo`` kept, none before ``servo_from_s``; from
    ``silent_at_s`` on each frame arrives ``silence_s`` later, as after a link down that long);
    the service and its summary."""
    from pymavlink import mavutil

    from fdi_service.mavlink import dialect
    from fdi_service.service import Service

    if not FLIGHT.is_file():
        pytest.skip(f"ALFA flight not in {FLIGHT.parent}")
    config = with_airframe(load_config(), "carbonz")
    config["link"].update(connect="udpin:127.0.0.1:0")  # never opened: fed directly
    config["outputs"]["print_alerts"] = False
    clock = [0.0]
    service = Service(config, module=dialect.load(), clock=lambda: clock[0])
    log = mavutil.mavlink_connection(str(flight))
    first, servo = None, 0
    while (msg := log.recv_match()) is not None:
        if msg.get_type() == "BAD_DATA":
            continue
        first = msg._timestamp if first is None else first
        if msg.get_type() == "SERVO_OUTPUT_RAW":
            servo += 1
            if servo % every_servo or msg._timestamp - first < servo_from_s:
                continue
        clock[0] = msg._timestamp - first
        clock[0] += silence_s if clock[0] >= silent_at_s else 0.0
        service._from_autopilot(bytes(msg.get_msgbuf()))
    service._finish()
    return service, service.summary()


def test_the_daemon_runs_an_identified_airframe_and_masks_its_own_channels(capsys):
    """Steps and the failure come out, FDI_STATUS's missing mask is built on the airframe's
    signals, and the stream fits the airframe (the stop line says nothing of it)."""
    from fdi_service.commands import run

    service, summary = _daemon_fed()
    monitor = service.monitor
    assert service.alerts.measurement_names == monitor.channel_names
    assert summary["internal_errors"] == 0, summary["errors"]
    assert summary["monitor"]["steps"] > 1000
    assert summary["monitor"]["events"].get("isolated", 0) >= 1
    status = service.alerts.fdi_status(_with_missing(service, "airspeed"), 0.0)
    assert status.missing_mask == 1 << monitor.channel_names.index("airspeed")
    assert summary["monitor"]["airframe_problems"] == []
    assert not [a for a in service.alerts.sent_alerts if "does not fit" in a.text]
    run._print_summary(summary)
    assert "does not fit" not in capsys.readouterr().err


def test_the_daemon_says_at_its_stop_that_a_stream_does_not_fit_the_airframe(capsys):
    """Half the servo outputs (1.5 Hz against the 3 Hz identified): a STATUSTEXT WARNING says
    so once, as soon as the rate is judged (30 s of stream), and the stop line is followed by
    the problem on stderr, as replay says it."""
    from fdi_service.commands import run
    from fdi_service.outputs.alerts import WARNING

    service, summary = _daemon_fed(every_servo=2)
    (problem,) = summary["monitor"]["airframe_problems"]
    assert problem.startswith("servo outputs arrive at 1.5 Hz")
    said = [a for a in service.alerts.sent_alerts if "does not fit" in a.text]
    assert [(a.severity, a.text) for a in said] == [
        (WARNING, f"FDI: the stream does not fit the airframe: {problem}")
    ]
    run._print_summary(summary)
    err = capsys.readouterr().err
    assert f"fdi-service: the stream does not fit the airframe: {problem}" in err


@pytest.mark.parametrize("silence_s", [5.0, 15.0])
def test_the_daemon_starts_an_identified_airframes_tests_again_after_a_long_data_gap(silence_s):
    """No data for 15 s, 40 s into the flight (longer than the tests' 10 s start-up): one
    NOTICE says the tests started again (as the RAKF's "filter restarted after data gap"); for
    5 s (over [ingest] max_gap_s, 2 s, but shorter than the start-up) the tests bridge it.
    The failure later in the flight is found either way."""
    from fdi_service.outputs.alerts import NOTICE

    service, summary = _daemon_fed(silent_at_s=40.0, silence_s=silence_s)
    said = [(a.severity, a.text) for a in service.alerts.sent_alerts if "restarted" in a.text]
    assert service.monitor.restart_gap_s == 10.0  # the command path's and the pairs' start-up
    restarted = silence_s > 10.0
    assert said == ([(NOTICE, "FDI: filter restarted after data gap")] if restarted else [])
    assert (summary["monitor"]["restarts"], summary["monitor"]["gaps"]) == (int(restarted), 1)
    assert summary["monitor"]["events"].get("isolated", 0) >= 1


def test_the_daemon_says_once_that_a_mode_it_was_not_identified_in_is_not_tested(tmp_path):
    """The same flight with every autopilot heartbeat saying AUTO (custom_mode 10; carbonz was
    identified in GUIDED, 15): 30 s into the flight a STATUSTEXT WARNING says that nothing is
    tested in that mode, once, and the stop says the command path was never observable."""
    if not FLIGHT.is_file():
        pytest.skip(f"ALFA flight not in {FLIGHT.parent}")
    service, summary = _daemon_fed(flight=in_mode(FLIGHT, tmp_path / "auto.tlog", 10))
    said = [a.text for a in service.alerts.sent_alerts if "does not fit" in a.text]
    assert said == [
        "FDI: the stream does not fit the airframe: the autopilot flies in mode 10 "
        "(HEARTBEAT.custom_mode), not in one the airframe was identified in (15): nothing is "
        "tested in it"
    ]
    (problem,) = summary["monitor"]["airframe_problems"]
    assert problem.startswith("the command path was never observable on this log: the autopilot")
    assert summary["monitor"]["events"] == {}


def _with_missing(service, channel: str):
    from dataclasses import replace

    return replace(service.alerts.latest, missing=(channel,))


def test_a_servo_stream_that_starts_late_is_said_once_and_the_report_judges_the_whole_run():
    """No servo outputs for the first 35 s of the 133 s flight (a ground station that asked for
    them late): the WARNING at 30 s says so, once; over the whole run the rate fits."""
    service, summary = _daemon_fed(servo_from_s=35.0)
    said = [a.text for a in service.alerts.sent_alerts if "does not fit" in a.text]
    assert said == [
        "FDI: the stream does not fit the airframe: no servo outputs (SERVO_OUTPUT_RAW) in 30 s: "
        "the tests cannot run"
    ]
    assert summary["monitor"]["airframe_problems"] == []
