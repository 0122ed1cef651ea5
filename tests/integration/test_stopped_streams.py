"""The stopped-streams study on one real flight (skipped when the ALFA logs are absent): its
command prints, per message stopped, the flights whose findings stayed the same."""

from __future__ import annotations

import pytest
from _replay_support import linked_flights, real_data_dir

from fdi_service.evaluation import stopped_streams
from tests._cli import in_process

ALFA = real_data_dir() / "alfa"
FLIGHT = "carbonZ_2018-10-05-14-37-22_3_left_aileron_failure"


def test_a_stopped_imu_vfr_hud_or_demand_leaves_the_left_aileron_found_and_says_its_dropouts(
    tmp_path, capfd
):
    """The left aileron of 10-05-14-37 (72.4 s) with IMU 2, VFR_HUD or the loop's demands
    (NAV_CONTROLLER_OUTPUT) stopped from 36.2 s: found and named as in the whole log (without
    the demands by the aileron pair: the other aileron still moves); each stream's signals said
    to drop out."""
    if not (ALFA / f"{FLIGHT}.tlog").is_file():
        pytest.skip(f"ALFA flights not in {ALFA}")
    linked_flights(tmp_path, FLIGHT)  # the folder the study reads: this flight alone
    messages = ("SCALED_IMU2", "VFR_HUD", "NAV_CONTROLLER_OUTPUT")
    rows = stopped_streams.measure(tmp_path, "carbonz", messages)
    assert [(r["message"], r["from_s"], r["same"]) for r in rows] == [
        ("SCALED_IMU2", 36.2, True),
        ("VFR_HUD", 36.2, True),
        ("NAV_CONTROLLER_OUTPUT", 36.2, True),
    ]
    assert [(t, c) for t, c, _ in rows[0]["whole"]] == [
        ("detected", "aileron_left"),
        ("isolated", "aileron_left"),
    ]
    assert rows[0]["dropouts"] == [] and rows[1]["dropouts"] == ["airspeed", "groundspeed"]
    assert rows[2]["dropouts"] == ["alt_error", "aspd_error", "nav_pitch", "nav_roll"]
    argv = [str(tmp_path), "--messages", "SCALED_IMU2,NO_SUCH_MESSAGE"]
    result = in_process(stopped_streams.main, argv, capfd)
    assert result.returncode == 2
    assert result.stderr.strip() == "stopped_streams: NO_SUCH_MESSAGE: no such MAVLink message"
