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


def test_the_leave_one_out_summary_gives_each_tests_closest_approach():
    from fdi_service.evaluation.scoring import format_scores, score_flight, summarise

    def flight(log: str, approaches: list[tuple[str, str, float]]) -> dict:
        scored = score_flight({"events": [], "stats": {"duration_s": 100.0}},
                              {"failure_start_s": None}, 5.0)  # fmt: skip
        each = [{"ratio": r, "test": t, "channel": c, "time_s": 1.0} for t, c, r in approaches]
        each.sort(key=lambda a: -a["ratio"])
        return {**scored, "log": log, "approaches": each, "closest_approach": each[0]}

    flights = [
        flight("a.tlog", [("response", "p", 0.4), ("redundancy", "gyro p (step)", 0.2)]),
        flight(
            "b.tlog",
            [
                ("response", "p", 0.1),
                ("redundancy", "gyro p (step)", 0.6),
                ("frozen", "rudder", 0.3),
            ],
        ),
    ]
    summary = summarise(flights, 5.0)
    assert summary["closest_approach"]["log"] == "b.tlog"
    assert [
        (a["test"], a["channel"], a["ratio"], a["log"]) for a in summary["closest_by_test"]
    ] == [
        ("redundancy", "gyro p (step)", 0.6, "b.tlog"),
        ("response", "p", 0.4, "a.tlog"),
        ("frozen", "rudder", 0.3, "b.tlog"),
    ]
    text = format_scores(flights, summary)
    assert (
        "closest per kind of test: redundancy 0.60 (gyro p (step)); response 0.40 (p); "
        "frozen 0.30 (rudder)" in text
    )
