"""A slow fault found after the 5-s window but while it lasted is scored as found (and named)
while it lasted; one found only after it ended, or after the real failure, is not."""

from __future__ import annotations

from fdi_service.evaluation.log_faults import LogFault, score_replay, summarise

BARO = LogFault("baro_alt", "baro", "drift", 0.5, 40.0, 50.0)


def _event(kind, t, fault_class=None, channel=None):
    return {"type": kind, "time_s": t, "fault_class": fault_class, "channel": channel}


def _found(t, name="baro altitude"):
    return [_event("detected", t), _event("isolated", t, "sensor", name)]


def test_a_drift_found_at_9_s_of_its_10_is_found_and_named_while_it_lasted():
    row = score_replay(BARO, _found(49.0), baseline=[], failure_onset_s=None)
    assert not row["detected_in_5s"] and row["named_as"] is None
    assert row["found_during_fault"] and row["named_during_fault"]


def test_found_after_the_fault_ended_or_named_wrong_is_not():
    after = score_replay(BARO, _found(51.0), baseline=[], failure_onset_s=None)
    assert after["delay_s"] == 11.0 and not after["found_during_fault"]
    wrong = score_replay(BARO, _found(48.0, "GPS altitude"), baseline=[], failure_onset_s=None)
    assert wrong["found_during_fault"] and not wrong["named_during_fault"]


def test_a_real_failure_ends_the_span_and_the_summary_counts_the_rows():
    cut = score_replay(BARO, _found(47.0), baseline=[], failure_onset_s=45.0)
    assert not cut["found_during_fault"] and not cut["named_during_fault"]
    rows = [score_replay(BARO, _found(t), [], None) for t in (47.0, 49.0, 52.0)]
    (line,) = summarise(rows)
    assert (line["found_during_fault"], line["named_during_fault"]) == (2, 2)
    assert line["median_delay_during_fault_s"] == 8.0
    assert line["detected_in_5s"] == 0
