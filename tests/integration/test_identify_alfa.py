"""`fdi-service identify` and `score` on the real ALFA flights (skipped when absent), the
commands of docs/identification.md, and the bad input a user meets: one line naming what is
missing, exit 2, no file written. The commands' answers are read from the command run in this
process (tests/_cli.py): identify and score run as processes in
test_identify_alfa_leave_one_out (the README's commands)."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common

from fdi_service import cli
from tests._cli import in_process
from tests.integration._replay_support import linked_flights, real_data_dir, tlog_bytes

ROOT = Path(__file__).resolve().parents[2]
ALFA = real_data_dir() / "alfa"
SERVOS = "2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right"
pytestmark = pytest.mark.skipif(not ALFA.is_dir(), reason=f"ALFA flights not in {ALFA}")


def fdi(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fdi_service.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def nominal_spec(log: Path) -> str:
    onset = json.loads(log.with_name(log.stem + ".truth.json").read_text())["failure_start_s"]
    return f"{log}:0-{onset}" if onset else str(log)


@pytest.mark.slow  # 8 flights identified, 11 scored: the module starts among the first
def test_identify_on_some_flights_and_score_on_others(tmp_path, capfd):
    logs = sorted(ALFA.glob("*.tlog"))
    train = [log for log in logs if "2018-07" in log.name or "no_failure" in log.name]
    test_dir = tmp_path / "unseen"
    test_dir.mkdir()
    for log in logs:
        if log not in train:  # the scored flights are links into the shared folder, not copies
            (test_dir / log.name).symlink_to(log)
            (test_dir / f"{log.stem}.truth.json").symlink_to(log.with_suffix(".truth.json"))
    airframe = tmp_path / "carbonz_part.toml"
    argv = ["identify", *map(nominal_spec, train), "--servos", SERVOS, "--out", str(airframe)]
    done = in_process(cli.main, argv, capfd)
    assert done.returncode == 0, done.stderr
    assert "heldout" not in done.stdout and "10-step" in done.stdout  # the fit report
    assert "fewer than 7" not in done.stdout  # 8 flights: no warning that they are too few
    doc = tomllib.loads(airframe.read_text())
    assert doc["format"] == "identified" and doc["schema_version"] == 1
    assert {entry["log"] for entry in doc["provenance"]["logs"]} == {t.name for t in train}
    assert all(len(entry["sha256"]) == 64 for entry in doc["provenance"]["logs"])
    scored = in_process(
        cli.main, ["score", str(test_dir), "--airframe", str(airframe), "--json"], capfd
    )
    assert scored.returncode == 0, scored.stderr
    result = json.loads(scored.stdout)
    digest = hashlib.sha256(airframe.read_bytes()).hexdigest()
    assert result["provenance"]["airframe_sha256"] == digest  # the file identified above
    summary = result["summary"]
    # Thresholds for this small split (8 flights identified, 9 failures scored; see
    # docs/identification.md): a real regression shows as a miss or a false alarm. Its 8 flights
    # are mostly of the July IMU installation, so the gyro r pair's coupling prior is July's and
    # is learnt again in flight: measured 8 of 9 within 5 s and no false alarm (two September
    # flights once raised one, withdrawn: docs/sensor-faults-on-real-flights.md, On a split);
    # none names a part that did not fail.
    assert summary["failures"] == 9
    assert summary["recall"] >= 0.75
    assert summary["false_alarms"] <= 2
    assert summary["wrong_parts"] == 0
    assert summary["class_accuracy"] == 1.0
    assert summary["channel_accuracy"] >= 0.85
    flight = result["flights"][0]
    for key in ("log", "failure_type", "failure_start_s", "first_detected_s", "delay_s"):
        assert key in flight
    for key in ("fault_class", "channel", "false_alarms"):
        assert key in flight


def test_replay_with_the_bundled_airframe_names_the_failed_part(tmp_path, capfd):
    log = ALFA / "carbonZ_2018-09-11-15-06-34_1_rudder_right_failure.tlog"
    report = tmp_path / "rudder.json"
    argv = ["replay", str(log), "--airframe", "carbonz", "--report", str(report)]
    done = in_process(cli.main, argv, capfd)  # the replay subprocess: test_honest_answers
    assert done.returncode == 0, done.stderr
    events = json.loads(report.read_text())["events"]
    detected = [e for e in events if e["type"] == "detected"]
    assert detected and detected[0]["channel"] == "rudder"
    assert detected[0]["fault_class"] == "actuator"
    assert 55.5 <= detected[0]["time_s"] <= 60.0  # onset 55.534 s


def test_identify_on_two_flights_warns_that_its_alarms_may_be_false(tmp_path, capfd):
    """Two flights are enough to fit, not to trust (docs/identification.md, Fewer flights)."""
    logs = [ALFA / "carbonZ_2018-07-18-15-53-31_1_engine_failure.tlog",
            ALFA / "carbonZ_2018-07-18-16-22-01_engine_failure_with_emr_traj.tlog"]  # fmt: skip
    out = tmp_path / "two.toml"
    argv = ["identify", *map(nominal_spec, logs), "--servos", SERVOS, "--out", str(out)]
    done = in_process(cli.main, argv, capfd)
    assert done.returncode == 0, done.stderr
    assert "  warning: identified on 2 flight(s), fewer than 7: on ALFA's Carbon Z" in done.stdout
    assert out.is_file()
    # and the response tests are off: measured on 2 flights, under min_state_flights (3)
    for state in ("p", "q", "r", "airspeed"):
        said = f"warning: response {state}: measured on 2 flight(s), 3 wanted: a fit from fewer"
        assert said in done.stdout
    response = tomllib.loads(out.read_text())["response"]
    tested = [s for s, t in zip(response["states"], response["thresholds"], strict=True)
              if math.isfinite(float(t))]  # fmt: skip
    assert set(tested) <= {"roll", "pitch"}, tested  # the attitude's, measured in every flight


def test_score_leave_out_scores_each_flight_a_fold_holds_out_and_names_the_others(tmp_path, capfd):
    """`score --leave-out 2 --folds 1` on three flights: one airframe, identified on the third
    flight, scores the two it left out, each row naming both."""
    names = ("carbonZ_2018-07-18-15-53-31_1_engine_failure", "carbonZ_2018-07-18-16-22-01_engine_"
             "failure_with_emr_traj", "carbonZ_2018-07-30-16-39-00_1_engine_failure")  # fmt: skip
    argv = ["score", str(linked_flights(tmp_path, *names)), "--leave-out", "2", "--folds", "1",
            "--servos", SERVOS]  # fmt: skip
    done = in_process(cli.main, [*argv, "--json"], capfd)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    rows = result["flights"]
    assert len(rows) == 2 and rows[0]["held_out"] == rows[1]["held_out"]
    assert set(rows[0]["held_out"]) == {r["log"] for r in rows}
    assert result["provenance"]["airframe"].startswith("leave-out: ")
    assert all(r["failure_type"] == "engine" for r in rows)
    # a flight the one-flight airframe cannot observe is named, part of what the fold measures
    unfit = [r for r in rows if r["airframe_problems"]]
    assert unfit and all(Path(r["log"]).name in done.stderr for r in unfit)
    assert "the command path was never observable on this log" in done.stderr


def test_score_leave_out_day_holds_out_each_days_flights_together(tmp_path, capfd):
    """`score --leave-out-day` on two flights of 2018-07-18 and one of 2018-07-30: the two of
    the 18th scored against an airframe identified on the 30th's alone, and the 30th's against
    one identified on the two of the 18th; each row names its day, and the flights held out
    with it."""
    july_18 = ("carbonZ_2018-07-18-15-53-31_1_engine_failure",
               "carbonZ_2018-07-18-16-22-01_engine_failure_with_emr_traj")  # fmt: skip
    july_30 = "carbonZ_2018-07-30-17-20-01_engine_failure_with_emr_traj"
    folder = linked_flights(tmp_path, *july_18, july_30)
    argv = ["score", str(folder), "--leave-out-day", "--servos", SERVOS, "--json"]
    done = in_process(cli.main, argv, capfd)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["provenance"]["airframe"].startswith("leave-out-day: ")
    rows = {Path(r["log"]).stem: r for r in result["flights"]}
    assert [rows[n]["day"] for n in (*july_18, july_30)] == ["2018-07-18"] * 2 + ["2018-07-30"]
    assert {Path(p).stem for p in rows[july_18[0]]["held_out"]} == set(july_18)
    assert rows[july_18[1]]["held_out"] == rows[july_18[0]]["held_out"]
    assert "held_out" not in rows[july_30]  # alone on its day
    assert all(r["failure_type"] == "engine" for r in rows.values())


def test_score_leave_out_day_refuses_flights_of_one_day(tmp_path, capfd):
    folder = linked_flights(tmp_path, "carbonZ_2018-07-18-15-53-31_1_engine_failure",
                     "carbonZ_2018-07-18-16-37-39_1_no_failure")  # fmt: skip
    argv = ["score", str(folder), "--leave-out-day", "--servos", SERVOS]
    done = in_process(cli.main, argv, capfd)
    assert done.returncode == 2
    assert done.stderr.strip() == (
        "fdi-service score: --leave-out-day: every flight is of one day (2018-07-18): a day "
        "cannot be held out of it"
    )


# ---------------------------------------------------------------------------- bad input
def _attitude_only_log(path: Path) -> Path:
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    messages = [
        (1000.0 + 0.1 * k, common.MAVLink_attitude_message(100 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        for k in range(200)
    ]
    path.write_bytes(tlog_bytes(messages, mav))
    return path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["{alfa}/carbonZ_2018-09-11-14-16-55_no_failure.tlog:0-500"], "ends after the log"),
        (["{alfa}/carbonZ_2018-09-11-14-16-55_no_failure.tlog:0-20"], "need 60 s"),
        (["{tmp}/attitude.tlog"], "no servo outputs"),
        (["{tmp}/missing.tlog"], "no such file"),
        (["{alfa}/carbonZ_2018-09-11-14-16-55_no_failure.tlog:20-10"], "START < END"),
    ],
)
def test_identify_refuses_bad_input_with_one_line(tmp_path, capfd, args, message):
    _attitude_only_log(tmp_path / "attitude.tlog")
    out = tmp_path / "never.toml"
    args = [a.format(alfa=ALFA, tmp=tmp_path) for a in args]
    done = in_process(cli.main, ["identify", *args, "--servos", SERVOS, "--out", str(out)], capfd)
    assert done.returncode == 2
    assert message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert "Traceback" not in done.stderr
    assert not out.exists()


def test_identify_without_a_servo_map_says_how_to_give_one(tmp_path, capfd):
    out = tmp_path / "never.toml"
    log = ALFA / "carbonZ_2018-09-11-14-16-55_no_failure.tlog"
    done = in_process(cli.main, ["identify", str(log), "--out", str(out)], capfd)
    assert done.returncode == 2
    assert "--servos" in done.stderr and not out.exists()


def test_replay_refuses_an_airframe_whose_servo_map_the_log_does_not_fill(tmp_path, capfd):
    bundled = (ROOT / "fdi_service/airframes/carbonz.toml").read_text()
    moved = bundled.replace('4 = "rudder"', '9 = "rudder"')  # ALFA sends servos 1-8
    assert moved != bundled
    airframe = tmp_path / "moved.toml"
    airframe.write_text(moved)
    log = ALFA / "carbonZ_2018-09-11-14-16-55_no_failure.tlog"
    done = in_process(cli.main, ["replay", str(log), "--airframe", str(airframe)], capfd)
    assert done.returncode == 2
    assert "servo 9 (rudder) never set" in done.stderr
