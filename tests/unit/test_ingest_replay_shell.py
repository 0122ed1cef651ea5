"""The replay command's small shell pieces: log kind, pacing, progress bar, summary."""

from __future__ import annotations

import io

import pytest

from fdi_service import replay as replay_cmd
from fdi_service.ingest.readers import log_kind
from fdi_service.outputs.report import summary


def test_log_kind_by_suffix_then_by_content(tmp_path):
    bin_like = tmp_path / "flight.dat"
    bin_like.write_bytes(b"\xa3\x95\x80" + bytes(20))
    tlog_like = tmp_path / "flight.raw"
    tlog_like.write_bytes(bytes(8) + b"\xfd")
    assert log_kind(tmp_path / "x.tlog") == "tlog"
    assert log_kind(tmp_path / "x.BIN") == "dataflash"
    assert log_kind(bin_like) == "dataflash"
    assert log_kind(tlog_like) == "tlog"


def test_pacer_sleeps_the_log_time_minus_the_time_already_spent(monkeypatch):
    clock = {"now": 100.0}
    slept = []
    monkeypatch.setattr(replay_cmd.time, "monotonic", lambda: clock["now"])

    def sleep(seconds):
        slept.append(seconds)
        clock["now"] += seconds

    monkeypatch.setattr(replay_cmd.time, "sleep", sleep)
    pacer = replay_cmd.Pacer()
    pacer.wait(5000.0)  # first message: sets the origin
    clock["now"] += 0.25
    pacer.wait(5001.0)  # one log second later, 0.25 s already gone
    pacer.wait(5000.5)  # earlier in log time than the clock already is: no sleep
    assert slept == [pytest.approx(0.75)]


def test_progress_bar_draws_and_clears():
    stream = io.StringIO()
    bar = replay_cmd.ProgressBar(stream, width=10)
    bar.last = -1.0
    bar.update(0.5)
    assert "[#####-----]  50.0%" in stream.getvalue()
    bar.close()
    assert stream.getvalue().endswith("\r")


def test_missing_log_is_a_clear_error(tmp_path):
    with pytest.raises(replay_cmd.ReplayError, match="no such file"):
        replay_cmd.replay_log(tmp_path / "nope.tlog")


def test_summary_lists_problems_and_events():
    report = {
        "events": [
            {
                "time_s": 31.0,
                "step": 310,
                "type": "isolated",
                "fault_class": "sensor",
                "channel": "theta",
                "nqi": 40.0,
            }
        ],
        "stats": {
            "frames": 10,
            "bad_frames": 2,
            "messages_used": 8,
            "steps": 4,
            "rejected_steps": 1,
            "duplicates": 3,
            "missing_steps": {"h": 2},
            "dropouts": {"GLOBAL_POSITION_INT": 1},
            "refused": {"non_finite:ATTITUDE.pitch": 1},
            "log_duration_s": 0.4,
            "wall_time_s": 0.1,
        },
    }
    text = summary(report, "x.tlog")
    assert "bad 2" in text and "duplicates 3" in text and "h 50%" in text
    assert "GLOBAL_POSITION_INT x1" in text and "non_finite:ATTITUDE.pitch 1" in text
    assert "isolated sensor theta (pitch attitude)  NQI 40.0" in text
    # an event with its own account (the test and its statistic) gives that instead
    report["events"][0]["detail"] = "elevator: held test 12.0 >= 12.0"
    assert "(pitch attitude)  (elevator: held test 12.0 >= 12.0)" in summary(report, "x.tlog")
