"""The late-start study's pieces: a .tlog cut to begin later, the cut times, the truth shifted."""

from __future__ import annotations

import pytest

from fdi_service.evaluation.late_start import cut_from, cuts, main, shifted_truth
from fdi_service.ingest.tlog import tlog_bytes, tlog_records
from fdi_service.mavlink import dialect
from tests._cli import in_process

MODULE = dialect.load()


def _heartbeat(seq: int) -> bytes:
    sender = MODULE.MAVLink(None, 1, 1)
    sender.seq = seq
    msg = MODULE.MAVLink_heartbeat_message(1, 3, 0, 15, 4, 3)
    return bytes(msg.pack(sender))


def _log(seconds: list[float]) -> bytes:
    start_us = 1_536_000_000_000_000
    return tlog_bytes((start_us + round(s * 1e6), _heartbeat(k)) for k, s in enumerate(seconds))


def test_a_cut_keeps_every_record_from_its_time_as_it_was_and_says_its_offset():
    data = _log([0.0, 0.4, 9.9, 10.0, 10.3, 25.0])
    cut, offset = cut_from(data, 10.0)
    assert offset == pytest.approx(10.0)
    kept = tlog_records(cut)
    assert kept == tlog_records(data)[3:]  # stamps and frames, byte for byte
    assert cut_from(data, 0.0) == (data, 0.0)


def test_a_cut_after_the_last_record_is_empty():
    assert cut_from(_log([0.0, 1.0]), 5.0) == (b"", 0.0)
    assert cut_from(b"", 5.0) == (b"", 0.0)


def test_the_cuts_stop_short_of_the_onset_or_the_end_by_the_margin():
    assert cuts(133.0, 111.9, 10.0, 10.0) == [10.0 * k for k in range(1, 11)]  # to 101.9 s
    assert cuts(30.3, None, 10.0, 10.0) == [10.0, 20.0]
    assert cuts(30.3, 15.0, 10.0, 10.0) == []  # under a margin of flight after any cut
    assert cuts(60.0, None, 25.0, 0.0) == [25.0, 50.0]


def test_the_truth_of_a_cut_copy_has_its_onset_from_the_copys_first_record():
    truth = {"failure_type": "engine", "failure_start_s": 116.269}
    assert shifted_truth(truth, 30.0)["failure_start_s"] == pytest.approx(86.269)
    assert truth["failure_start_s"] == 116.269  # the original is left as it was
    nominal = {"failure_type": None, "failure_start_s": None}
    assert shifted_truth(nominal, 30.0) == nominal


def test_bad_arguments_are_refused_with_what_was_wrong(tmp_path, capfd):
    missing = in_process(main, [str(tmp_path / "nowhere")], capfd)
    assert missing.returncode == 2
    assert "nowhere: no such folder" in missing.stderr
    result = in_process(main, [str(tmp_path), "--every", "0"], capfd)
    assert result.returncode == 2
    assert "--every must be > 0 s" in result.stderr
    before = in_process(main, [str(tmp_path), "--before", "5,soon"], capfd)
    assert before.returncode == 2
    assert "--before '5,soon': expected seconds" in before.stderr
    empty = in_process(main, [str(tmp_path)], capfd)
    assert empty.returncode == 2
    assert "need at least two .tlog files with a .truth.json beside them" in empty.stderr


def test_cuts_before_the_onset_are_for_failure_flights_and_inside_the_log():
    assert cuts(133.0, 111.9, 10.0, 10.0, (12.0, 8.0, 5.0)) == pytest.approx([99.9, 103.9, 106.9])
    assert cuts(133.0, 6.0, 10.0, 10.0, (12.0, 8.0, 5.0)) == [1.0]
    assert cuts(30.3, None, 10.0, 10.0, (5.0,)) == []
