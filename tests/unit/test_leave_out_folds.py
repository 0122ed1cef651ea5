"""The folds of `score --leave-out K`: k flights held out of each, every flight about as often
as any other, the same for a seed; leaving one out is each flight once, in order. The folds of
`--leave-out-day`: a day's flights held out together, the day by the UTC date of the log's
start. What cannot be done is refused with a message naming it."""

from __future__ import annotations

import json
import math
from collections import Counter

import numpy as np
import pytest

from fdi_service import cli
from fdi_service.identification.command_path import FlightArrays
from fdi_service.identification.leave_one_out import (
    choose_folds,
    days_of,
    fold_of_each,
    folds_by_day,
)
from tests._cli import in_process


def test_leaving_one_out_is_each_flight_once_in_order():
    assert choose_folds(5, 1, 99) == [(0,), (1,), (2,), (3,), (4,)]


def test_each_fold_holds_k_distinct_flights_and_each_flight_is_held_about_as_often():
    folds = choose_folds(17, 4, 12, seed=1)
    assert len(folds) == 12
    assert all(len(set(fold)) == 4 and list(fold) == sorted(fold) for fold in folds)
    held = Counter(i for fold in folds for i in fold)
    assert set(held) == set(range(17))  # 48 held out: every flight at least twice
    assert max(held.values()) - min(held.values()) <= 2


def test_the_folds_are_the_same_for_a_seed_and_differ_between_seeds():
    assert choose_folds(17, 8, 6, seed=3) == choose_folds(17, 8, 6, seed=3)
    assert choose_folds(17, 8, 6, seed=3) != choose_folds(17, 8, 6, seed=4)


@pytest.mark.parametrize(
    ("flights", "leave_out", "folds", "message"),
    [
        (5, 5, 3, "leave out 1 to 4 of 5 flights, not 5"),
        (5, 0, 3, "leave out 1 to 4 of 5 flights, not 0"),
        (5, 2, 0, "folds must be at least 1, got 0"),
    ],
)
def test_what_cannot_be_drawn_is_refused(flights, leave_out, folds, message):
    with pytest.raises(ValueError, match=message):
        choose_folds(flights, leave_out, folds)


def _started(name: str, start_s: float) -> FlightArrays:
    empty = np.zeros(0)
    return FlightArrays(name, empty, {}, {}, {}, empty.astype(bool), start_s=start_s)


def test_a_day_is_the_utc_date_of_the_logs_start_and_its_flights_are_held_out_together():
    # 2018-07-18 23:59:59 UTC, 2018-07-19 00:00:01 UTC, then 2018-07-18 again, 2018-07-30
    starts = [1531958399.0, 1531958401.0, 1531950000.0, 1532980000.0]
    days = days_of([_started(f"f{i}", s) for i, s in enumerate(starts)])
    assert days == ["2018-07-18", "2018-07-19", "2018-07-18", "2018-07-30"]
    assert folds_by_day(days) == [(0, 2), (1,), (3,)]  # in the order each day first comes


def test_each_flight_is_held_out_alone_or_with_its_days_flights():
    starts = [1531958399.0, 1531958401.0, 1531950000.0, 1532980000.0]
    flights = [_started(f"f{i}", s) for i, s in enumerate(starts)]
    assert fold_of_each(flights, by_day=False) == {0: (0,), 1: (1,), 2: (2,), 3: (3,)}
    assert fold_of_each(flights, by_day=True) == {0: (0, 2), 1: (1,), 2: (0, 2), 3: (3,)}


def test_a_log_stamped_from_boot_has_no_day_and_one_day_cannot_be_held_out():
    flights = [_started("from-boot.bin", 412.5), _started("a.tlog", 1531958399.0),
               _started("unread.tlog", math.nan)]  # fmt: skip
    with pytest.raises(ValueError, match=r"no day, in from-boot.bin, unread.tlog \(stamped"):
        days_of(flights)
    with pytest.raises(ValueError, match="every flight is of one day \\(2018-07-18\\)"):
        folds_by_day(["2018-07-18", "2018-07-18"])


def _truth_folder(tmp_path, flights: int):
    for i in range(flights):
        (tmp_path / f"f{i}.tlog").write_bytes(b"")
        (tmp_path / f"f{i}.truth.json").write_text(json.dumps({"failure_type": None}))
    return tmp_path


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--leave-out", "3"], "leave out 1 to 2 of 3 flights, not 3"),
        (
            ["--leave-out", "1", "--leave-one-out"],
            "--leave-one-out is --leave-out 1: give one of them",
        ),
        (["--folds", "4"], "--folds needs --leave-out K"),
        (
            ["--leave-out-day", "--leave-one-out"],
            "--leave-out-day chooses its own folds: give it alone",
        ),
        (
            ["--leave-out-day", "--leave-out", "2"],
            "--leave-out-day chooses its own folds: give it alone",
        ),
    ],
)
def test_the_command_refuses_folds_it_cannot_draw_before_reading_a_log(
    tmp_path, capfd, argv, message
):
    folder = _truth_folder(tmp_path, 3)
    done = in_process(cli.main, ["score", str(folder), *argv], capfd)
    assert done.returncode == 2
    assert done.stderr.strip() == f"fdi-service score: {message}"
