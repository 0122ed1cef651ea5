"""Which logs a folder offers for scoring: those with a truth file beside them."""

from __future__ import annotations

import json

import pytest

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
    header, row = text.splitlines()[:2]  # a flight without a failure: its "-"s fill the columns
    assert row.rindex("-") == header.index("wrong parts")
    assert (
        "closest per kind of test: redundancy 0.60 (gyro p (step)); response 0.40 (p); "
        "frozen 0.30 (rudder)" in text
    )
    assert "closest_after_failure" not in summary  # no failure flight
    flights[0]["after_failure_approach"] = {"ratio": 0.2, "test": "held", "channel": "rudder",
                                            "time_s": 80.0}  # fmt: skip
    flights[1]["after_failure_approach"] = {"ratio": 0.37, "test": "redundancy",
                                            "channel": "gyro p (step)", "time_s": 77.9}  # fmt: skip
    summary = summarise(flights, 5.0)
    assert summary["closest_after_failure"] == {**flights[1]["after_failure_approach"],
                                                "log": "b.tlog"}  # fmt: skip
    assert (
        "closest approach after a failure of a test that may still name a part: 0.37 "
        "(redundancy test, gyro p (step), 77.9 s into b.tlog)" in format_scores(flights, summary)
    )


def test_truth_files_that_cannot_be_scored_against_are_each_named_with_why(tmp_path):
    from fdi_service.evaluation.scoring import TruthError

    bad = {
        "a": ("{bad", "is not valid JSON"),
        "b": ("[1, 2]", "holds a JSON list, not an object"),
        "c": ('{"failure_start_s": "soon"}', "failure_start_s = 'soon': must be null or a number"),
        "d": ('{"failure_start_s": -1}', "failure_start_s = -1"),
        "e": ('{"failure_start_s": true}', "failure_start_s = True"),
        "f": ('{"failure_start_s": 3, "failure_type": 7}', "failure_type = 7: must be null"),
    }
    for stem, (text, _) in bad.items():
        (tmp_path / f"{stem}.tlog").write_bytes(b"")
        (tmp_path / f"{stem}.truth.json").write_text(text)
    (tmp_path / "g.tlog").write_bytes(b"")  # and a good one beside them
    (tmp_path / "g.truth.json").write_text('{"failure_start_s": 12.5, "failure_type": "engine"}')
    with pytest.raises(TruthError) as info:
        find_flights(tmp_path)
    lines = str(info.value).splitlines()[1:]
    assert [line.split(":")[0].rsplit("/", 1)[-1] for line in lines] == [
        f"{stem}.truth.json" for stem in bad
    ]
    for line, (_, said) in zip(lines, bad.values(), strict=True):
        assert said in line
    for stem in bad:
        (tmp_path / f"{stem}.truth.json").unlink()
    assert [(p.name, t["failure_start_s"]) for p, t in find_flights(tmp_path)] == [("g.tlog", 12.5)]


def test_score_refuses_a_folder_with_a_broken_truth_file_by_name(tmp_path, capsys):
    from fdi_service import cli

    (tmp_path / "a.tlog").write_bytes(b"")
    (tmp_path / "a.truth.json").write_text("{bad")
    assert cli.main(["score", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "a.truth.json: is not valid JSON" in err and "Traceback" not in err


@pytest.mark.parametrize("folder", ["missing", "empty", "no truth"])
def test_score_and_the_injection_study_say_a_folder_offers_nothing_to_score(
    tmp_path, capsys, folder
):
    from fdi_service import cli
    from fdi_service.evaluation import injection

    target = tmp_path / "flights"
    if folder != "missing":
        target.mkdir()
    if folder == "no truth":
        (target / "a.tlog").write_bytes(b"")
    why = "no such folder" if folder == "missing" else "no log with a .truth.json beside it"
    assert cli.main(["score", str(target)]) == 2
    assert capsys.readouterr().err == f"fdi-service score: {target}: {why}\n"
    assert injection.main([str(target)]) == 2
    assert capsys.readouterr().err == f"injection: {target}: {why}\n"
