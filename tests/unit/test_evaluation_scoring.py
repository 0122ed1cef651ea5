"""Which logs a folder offers for scoring: those with a truth file beside them."""

from __future__ import annotations

import json

from fdi_service.evaluation.scoring import find_flights


def test_find_flights_pairs_each_log_with_its_truth_in_name_order(tmp_path):
    for name in ("b.tlog", "a.bin", "c.ulg", "notes.txt", "lonely.tlog"):
        (tmp_path / name).write_bytes(b"")
    for stem, onset in (("b", 12.5), ("a", None), ("c", 3.0), ("notes", 1.0)):
        (tmp_path / f"{stem}.truth.json").write_text(json.dumps({"failure_start_s": onset}))
    flights = find_flights(tmp_path)
    assert [(p.name, t["failure_start_s"]) for p, t in flights] == [
        ("a.bin", None),
        ("b.tlog", 12.5),
        ("c.ulg", 3.0),
    ]
