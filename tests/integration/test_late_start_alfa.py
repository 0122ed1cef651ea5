"""A real flight whose log begins in the air (skipped when the ALFA logs are absent): the copy
cut 10 s before the right aileron of 09-11-17-55 fails holds every record after the cut byte
for byte, and the bundled airframe's monitor, arming 10 s into it, raises nothing before the
failure and names the right aileron within 5 s of it, as in the whole log."""

from __future__ import annotations

import json

import pytest

from fdi_service.config import load_config, with_airframe
from fdi_service.evaluation.late_start import cut_from, shifted_truth
from fdi_service.evaluation.scoring import score_flight
from fdi_service.ingest.tlog import tlog_records
from fdi_service.replay import replay_log
from tests.integration._replay_support import real_data_dir

FLIGHT = real_data_dir() / "alfa" / "carbonZ_2018-09-11-17-55-30_1_right_aileron_failure"


def test_a_log_cut_to_begin_10_s_before_the_failure_names_it_and_nothing_before(tmp_path):
    if not FLIGHT.with_suffix(".tlog").is_file():
        pytest.skip(f"ALFA flights not in {FLIGHT.parent}")
    truth = json.loads(FLIGHT.with_suffix(".truth.json").read_text())
    data = FLIGHT.with_suffix(".tlog").read_bytes()
    cut, offset = cut_from(data, truth["failure_start_s"] - 10.0)
    records = tlog_records(cut)
    assert records == tlog_records(data)[-len(records) :]  # the tail, as it was
    shifted = shifted_truth(truth, offset)
    assert shifted["failure_start_s"] == pytest.approx(10.0, abs=0.2)
    copy = tmp_path / "late.tlog"
    copy.write_bytes(cut)
    report = replay_log(copy, with_airframe(load_config(), "carbonz")).report
    score = score_flight(report, shifted, 5.0)
    assert score["false_alarms"] == 0
    assert score["detected_in_window"] and score["channel"] == "aileron_right"
    assert score["wrong_parts"] == []
