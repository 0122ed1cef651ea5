"""Answers a user can act on: a replay that monitored nothing fails with the reason and the
counts, output paths are checked before any work, errors go to stderr with the field named,
and a closed pipe is not a traceback. The answers are read from the command run in this process
(tests/_cli.py) where the test is about the answer; a good replay, DataFlash's chatter on file
descriptor 2 and a closed pipe are about the process, and run as one."""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from _replay_support import ROOT, in_mode, make_sim_log, real_data_dir

from fdi_service import cli
from fdi_service.config import load_config
from fdi_service.replay import replay_problem
from tests._cli import in_process

FDI = [sys.executable, "-m", "fdi_service.cli"]


def fdi(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*FDI, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    tlog, _ = make_sim_log(tmp_path_factory.mktemp("sim"), "ok", duration=10.0)
    return tlog


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"", "no MAVLink frame found (0 bytes skipped as not MAVLink)"),
        (b"hello\n", "(0 bytes skipped as not MAVLink, 6 at the end too short for a record)"),
        (bytes(range(256)) * 20, "no MAVLink frame found"),
        (b"this is a text file, not a log\n" * 50, "no MAVLink frame found"),
    ],
)
def test_a_file_without_mavlink_fails_with_the_reason(tmp_path, capfd, content, needle):
    path = tmp_path / "x.tlog"
    path.write_bytes(content)
    result = in_process(cli.main, ["replay", str(path), "--no-progress"], capfd)
    assert result.returncode == 1
    assert needle in result.stderr and "Traceback" not in result.stderr


FOREIGN = (
    "messages of the kinds the monitor reads came from another system or component than the one "
    "it follows: set [ingest] system_id and component_id to the autopilot's"
)


@pytest.mark.parametrize("airframe", ["zagi", "carbonz"])
def test_a_log_of_another_system_id_than_the_one_followed_says_so(
    tmp_path, capfd, sim_log, airframe
):
    """The monitor follows [ingest] system_id 1; a vehicle that is system 7 (or a log of
    one) gives it nothing: said as that, not as a log without the messages it reads."""
    log = sim_log
    if airframe == "carbonz":
        log = real_data_dir() / "alfa" / "carbonZ_2018-10-05-14-34-20_1_no_failure.tlog"
        if not log.is_file():
            pytest.skip(f"{log} not present")
    config = tmp_path / "system7.toml"
    config.write_text("[ingest]\nsystem_id = 7\n")
    argv = ["replay", str(log), "--airframe", airframe, "--config", str(config), "--no-progress"]
    result = in_process(cli.main, argv, capfd)
    assert result.returncode == 1
    assert FOREIGN in result.stderr and "Traceback" not in result.stderr


def test_a_log_whose_steps_are_refused_fails_with_the_counts():
    stats = {"frames": 2836, "messages_used": 2375, "steps": 995, "rejected_steps": 994,
             "rejected_reasons": {"control input not finite": 994}}  # fmt: skip
    assert replay_problem(stats) == (
        "the monitor could not run: 994 of 995 steps rejected (control input not finite)"
    )
    assert replay_problem({**stats, "rejected_steps": 10}) is None


def test_a_good_log_still_exits_0(sim_log):
    result = fdi("replay", str(sim_log), "--no-progress")
    assert result.returncode == 0, result.stderr


def test_dataflash_reader_complaints_are_counted_not_printed(tmp_path):
    source = real_data_dir() / "flightcoach_pilot_0004.BIN"
    if not source.is_file():
        pytest.skip(f"{source} not present")
    data = bytearray(source.read_bytes())
    rng = random.Random(1)
    for _ in range(200):  # 200 bit flips: DFReader meets corrupt record headers
        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    path, report = tmp_path / "flipped.bin", tmp_path / "r.json"
    path.write_bytes(bytes(data))
    result = fdi("replay", str(path), "--no-progress", "--report", str(report))
    assert "bad header" not in result.stderr and "Skipped" not in result.stderr
    assert len(result.stderr.splitlines()) <= 2
    complaints = json.loads(report.read_text())["stats"]["reader"]["reader_complaints"]
    assert complaints > 0
    assert f"{complaints} lines of complaints" in result.stdout


@pytest.mark.parametrize("option", ["--report", "--rrd"])
def test_replay_output_into_a_missing_folder_is_refused_first(tmp_path, capfd, sim_log, option):
    target = tmp_path / "no" / "such" / "out.x"
    argv = ["replay", str(sim_log), "--no-progress", option, str(target)]
    result = in_process(cli.main, argv, capfd)
    assert result.returncode == 2
    assert result.stderr.strip() == (
        f"fdi-service: {option} {target}: folder {target.parent} does not exist"
    )
    assert result.stdout == ""  # refused before the replay ran


NO_FILES = Path("/proc")  # a folder every check of os.access passes (as root) but takes no file


@pytest.mark.skipif(not NO_FILES.is_dir(), reason="no /proc here")
@pytest.mark.parametrize("option", ["--report", "--rrd"])
def test_replay_output_into_a_folder_that_takes_no_file_is_refused_first(capfd, sim_log, option):
    target = NO_FILES / "fdi-out.x"
    argv = ["replay", str(sim_log), "--no-progress", option, str(target)]
    result = in_process(cli.main, argv, capfd)
    assert result.returncode == 2
    # as root every os.access passes, and only the attempt tells; as a user the folder's mode
    why = "cannot be written (No such file or directory)"
    if not os.access(NO_FILES, os.W_OK):
        why = f"folder {NO_FILES} is not writable"
    assert result.stderr.strip() == f"fdi-service: {option} {target}: {why}"
    assert result.stdout == "" and not target.exists()


@pytest.mark.parametrize("where", ["missing", "no files"])
def test_identify_refuses_an_airframe_it_could_not_write_before_identifying(tmp_path, capfd, where):
    if where == "no files" and not NO_FILES.is_dir():
        pytest.skip("no /proc here")
    target = tmp_path / "no" / "carbonz.toml" if where == "missing" else NO_FILES / "cz.toml"
    argv = ["identify", str(tmp_path / "not-read.tlog"), "--out", str(target)]
    result = in_process(cli.main, argv, capfd)
    why = f"folder {target.parent} does not exist"
    if where == "no files":
        why = "cannot be written (No such file or directory)"
        if not os.access(NO_FILES, os.W_OK):
            why = f"folder {NO_FILES} is not writable"
    assert result.returncode == 2
    assert result.stderr.strip() == f"fdi-service: --out {target}: {why}"  # not the log's


@pytest.mark.skipif(not NO_FILES.is_dir(), reason="no /proc here")
def test_reproduce_plots_into_a_folder_that_takes_none_is_refused_first(capfd):
    target = NO_FILES / "fdi-plots"
    result = in_process(cli.main, ["reproduce", "--plots", str(target)], capfd)
    why = "cannot be made (No such file or directory)"
    if not os.access(NO_FILES, os.W_OK):
        why = f"folder {NO_FILES} is not writable"
    assert result.returncode == 2
    assert result.stderr.strip() == f"fdi-service: --plots {target}: {why}"


@pytest.mark.skipif(not NO_FILES.is_dir(), reason="no /proc here")
def test_a_recording_that_cannot_be_created_names_its_option():
    from fdi_service.monitor import make_monitor
    from fdi_service.outputs.paths import OutputPathError
    from fdi_service.outputs.rerun_factory import rerun_logger_for

    monitor = make_monitor(load_config())
    with pytest.raises(OutputPathError) as info:  # past the checks: Rerun's own error, named
        rerun_logger_for(monitor, None, save=NO_FILES / "fdi.rrd", save_option="--rrd")
    assert str(info.value).startswith(f"--rrd {NO_FILES / 'fdi.rrd'}: cannot be written (")


def test_run_rerun_save_into_a_missing_folder_is_refused_first(tmp_path, capfd):
    target = tmp_path / "missing" / "live.rrd"
    argv = ["run", "--connect", "udpin:127.0.0.1:0", "--duration", "5",
            "--rerun", f"save:{target}"]  # fmt: skip
    result = in_process(cli.main, argv, capfd)
    assert result.returncode == 2
    assert f"--rerun save:{target}: folder {target.parent} does not exist" in result.stderr
    assert "Traceback" not in result.stderr and "monitoring" not in result.stdout


def test_reproduce_plots_onto_a_file_is_refused_first(tmp_path, capfd):
    target = tmp_path / "figures.png"
    target.write_text("not a folder")
    result = in_process(cli.main, ["reproduce", "--plots", str(target)], capfd)
    assert result.returncode == 2
    assert result.stderr.strip() == f"fdi-service: --plots {target}: exists and is not a folder"


def test_evaluate_errors_go_to_stderr(capfd):
    result = in_process(cli.main, ["evaluate", "--runs", "0"], capfd)
    assert result.returncode == 2
    assert result.stdout == "" and "--runs 0: must be >= 1" in result.stderr


def test_a_closed_pipe_is_not_a_traceback():
    proc = subprocess.Popen(
        [*FDI, "evaluate", "--runs", "2", "--steps", "200"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    proc.stdout.close()  # like `| head -0`: the reader is gone before the first line
    _, err = proc.communicate(timeout=120)
    assert b"Traceback" not in err and b"BrokenPipe" not in err
    assert proc.returncode == 141


def _closed_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when this returns: connections are refused


def test_a_refused_tcp_link_and_no_frames_are_reported(tmp_path, capfd):
    config = tmp_path / "c.toml"
    config.write_text("[link]\nno_frame_warning_s = 0.5\n")
    url = f"tcp:127.0.0.1:{_closed_tcp_port()}"
    argv = ["run", "--connect", url, "--config", str(config), "--duration", "1.5", "--quiet"]
    result = in_process(cli.main, argv, capfd)
    assert result.returncode == 0
    assert f"fdi-service: {url}: cannot connect (Connection refused); retrying" in result.stderr
    assert f"no MAVLink frame from the autopilot on {url} in 0.5 s" in result.stderr


def test_score_refuses_a_truth_whose_failure_starts_after_its_log_ends(tmp_path, capfd, sim_log):
    """A 10 s log whose truth puts the failure at 9999 s: said as the truth file's error, not
    scored as a missed failure and a false alarm."""
    import shutil

    shutil.copy(sim_log, tmp_path / "flight.tlog")
    truth = {"failure_type": "elevator", "failure_start_s": 9999}
    (tmp_path / "flight.truth.json").write_text(json.dumps(truth))
    result = in_process(cli.main, ["score", str(tmp_path)], capfd)
    assert result.returncode == 2
    assert result.stderr.strip().startswith(
        f"fdi-service score: {tmp_path / 'flight.truth.json'}: failure_start_s = 9999 is after "
        "the log's end ("
    )


@pytest.mark.parametrize("command", ["replay", "identify"])
def test_a_gzipped_log_is_said_to_be_compressed(tmp_path, capfd, sim_log, command):
    """Logs are often kept gzipped: read as a log one is all junk ("no MAVLink frame found");
    said as what it is, by the command's own reading of a log (the name as given kept)."""
    import gzip

    path = tmp_path / "flight.tlog"  # as a user renames a .tlog.gz, too
    path.write_bytes(gzip.compress(sim_log.read_bytes()))
    argv = [command, str(path)] + (["--no-progress"] if command == "replay" else [])
    if command == "identify":
        argv += ["--out", str(tmp_path / "x.toml"), "--servos", "1:elevator"]
    result = in_process(cli.main, argv, capfd)
    assert result.returncode == (1 if command == "replay" else 2)
    assert "flight.tlog: gzip-compressed; decompress it first (gunzip)" in result.stderr
    assert "Traceback" not in result.stderr


def test_identify_refuses_a_log_whose_own_servo_functions_contradict_the_map(tmp_path, capfd):
    """A quadplane's real tlog given among a fixed wing's flights with the fixed wing's
    --servos: its PARAM_VALUEs name outputs 3-6 tilt and lift motors, so it is refused by name
    (before, it was fitted as elevator, throttle, rudder and ailerons without a word)."""
    log = real_data_dir() / "uavlogviewer_vtol.tlog"
    if not log.is_file():
        pytest.skip(f"{log} absent")
    servos = "2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right"
    argv = ["identify", str(log), "--servos", servos, "--out", str(tmp_path / "a.toml")]
    result = in_process(cli.main, argv, capfd)
    assert result.returncode == 2
    assert "uavlogviewer_vtol.tlog: its output parameters contradict --servos" in (result.stderr)
    for said in ("servo 3 is tilt motor front left (SERVO3_FUNCTION 75) there, not throttle",
                 "servo 5 is motor 1 (SERVO5_FUNCTION 33) there, not aileron_left"):  # fmt: skip
        assert said in result.stderr
    assert not (tmp_path / "a.toml").exists()


def test_a_replay_says_the_logs_servo_functions_contradict_the_airframe(capfd):
    """The same quadplane log replayed with the Carbon Z's airframe: each output the log's own
    SERVOn_FUNCTION gives to a motor is said, and the replay exits 2 (its alarms are no
    answer about this aircraft)."""
    log = real_data_dir() / "uavlogviewer_vtol.tlog"
    if not log.is_file():
        pytest.skip(f"{log} absent")
    result = in_process(cli.main, ["replay", str(log), "--airframe", "carbonz"], capfd)
    assert result.returncode == 2
    said = [line for line in result.stderr.splitlines() if "does not match the log" in line]
    assert said == [  # as identify says it (servo_map.contradictions)
        "fdi-service replay: uavlogviewer_vtol.tlog: servo map does not match the log: servo "
        f"{servo} is {drives} (SERVO{servo}_FUNCTION {function}) there, not {part}"
        for servo, part, function, drives in (
            (3, "throttle", 75, "tilt motor front left"),
            (4, "rudder", 76, "tilt motor front right"),
            (5, "aileron_left", 33, "motor 1"),
            (6, "aileron_right", 34, "motor 2"),
        )
    ]


def test_a_log_flown_in_a_mode_the_airframe_was_not_identified_in_says_so(tmp_path, capfd):
    """ALFA's flights are flown in GUIDED (custom_mode 15), the one mode carbonz monitors; the
    same flight with every autopilot heartbeat saying AUTO (10) is never tested, and the replay
    says why in the owner's terms (before: "missing: mode", of a mode that never was)."""
    log = real_data_dir() / "alfa" / "carbonZ_2018-07-18-16-37-39_1_no_failure.tlog"
    if not log.is_file():
        pytest.skip(f"{log} absent")
    auto = in_mode(log, tmp_path / "auto.tlog", 10)
    result = in_process(cli.main, ["replay", str(auto), "--airframe", "carbonz"], capfd)
    assert result.returncode == 2
    assert (
        "auto.tlog: the command path was never observable on this log: the autopilot flew in "
        "mode 10 (HEARTBEAT.custom_mode), not in one the airframe was identified in (15): "
        "identify on logs flown in it\n"
    ) in result.stderr
