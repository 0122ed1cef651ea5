"""The signal grid: values held for a signal's own interval (a lost heartbeat does not make the
mode absent), absent after that, fresh only in the step their message arrived."""

from __future__ import annotations

import math

from fdi_service.identification.signals import SignalGrid
from tests.unit._grid_support import Message

SIGNALS = {"mode": ("HEARTBEAT.custom_mode",), "roll": ("ATTITUDE.roll",)}


def _values(lost_heartbeats: set[int], lost_attitude: frozenset[int] = frozenset()):
    """Heartbeats at 1 Hz and ATTITUDE at 10 Hz for 12 s, each at t = tick/10 + 0.05 (tick k
    falls in step k, which closes at (k + 1)/10 + 0.05); the grid's rows by step."""
    grid = SignalGrid(SIGNALS, servos=(), dt=0.1, stale_s=1.0)
    rows = {}
    for tick in range(120):
        t = tick * 0.1 + 0.05
        messages = []
        if tick % 10 == 0 and tick // 10 not in lost_heartbeats:
            messages.append(Message("HEARTBEAT", custom_mode=15, autopilot=3))
        if tick not in lost_attitude:
            messages.append(Message("ATTITUDE", roll=0.1))
        for msg in messages:
            for step in grid.feed(msg, t):
                rows[step.index] = dict(zip(grid.names, step.values, strict=True))
    return rows


def test_a_slow_signal_is_held_over_one_lost_sample():
    rows = _values(lost_heartbeats={6})  # the heartbeat of t = 6 s never came
    assert all(rows[k]["mode"] == 15 for k in range(10, 80))  # up to 2 s since a heartbeat


def test_a_signal_missing_for_three_of_its_intervals_is_absent():
    rows = _values(lost_heartbeats={5, 6, 7})
    assert rows[68]["mode"] == 15  # 2.9 s since the last heartbeat (t = 4.05 s)
    assert math.isnan(rows[79]["mode"])  # 4.0 s: absent
    assert rows[80]["mode"] == 15  # and back with the next one


def test_a_fast_signal_is_absent_after_the_stale_time():
    rows = _values(lost_heartbeats=set(), lost_attitude=frozenset(range(50, 62)))
    assert rows[55]["roll"] == 0.1  # 0.7 s since the last sample: held
    assert math.isnan(rows[60]["roll"])  # 1.2 s: absent (the 1 s stale time)
    assert rows[62]["roll"] == 0.1


def test_a_servo_sample_lost_in_transit_is_flagged_from_the_autopilots_time_stamps():
    """SERVO_OUTPUT_RAW every 0.33 s by the autopilot's clock, one lost: the step of the sample
    after it says so (``lost_servo_sample``), the others do not, jitter of the arrival aside."""
    grid = SignalGrid(SIGNALS, servos=(3,), dt=0.1, stale_s=1.0)
    flagged = {}
    for k in range(30):
        if k == 12:
            continue  # lost on the link
        stamp_us = 330_000 * k + (40_000 if k % 3 == 0 else 0)  # uneven, as ALFA's
        msg = Message("SERVO_OUTPUT_RAW", time_usec=stamp_us, servo3_raw=1412, port=0)
        for step in grid.feed(msg, 0.33 * k + 0.01):
            flagged[step.index] = dict(zip(grid.names, step.values, strict=True))
    lost_steps = [i for i, row in flagged.items() if row["lost_servo_sample"] == 1.0]
    assert lost_steps == [math.floor((0.33 * 13 + 0.01 - 0.01) / 0.1)]


def test_a_repeat_across_a_lost_sample_neither_counts_in_a_frozen_run_nor_ends_it():
    """The command path's frozen test (3 samples): the same 1412 us before and after a lost
    sample (which may have been 1428) is not a repeat; the next real repeat goes on the run."""
    import numpy as np

    from fdi_service.estimation.command_path import (
        ChannelModel,
        CommandPathDetector,
        CommandPathModel,
    )

    channel = ChannelModel("throttle", np.array([1500.0]), 4.0, 0.5, "low", 1e9, 1.0)
    model = CommandPathModel(dt=0.1, regressors=("bias",), channels=(channel,), frozen_samples=3,
                             startup_s=0.0)  # fmt: skip

    def first_frozen(lost_at: int | None) -> int:
        detector = CommandPathDetector(model)
        for k, pwm in enumerate([1500, 1412, 1412, 1412, 1412]):
            signals = {"lost_servo_sample": 1.0 if k == lost_at else 0.0}
            step = detector.step(signals, {"throttle": float(pwm)}, {"throttle": True})
            if step.frozen_stat[0] > 0.0:
                return k
        return -1

    assert first_frozen(None) == 3  # 1412 three times
    assert first_frozen(2) == 4  # the repeat after the lost sample does not count...
    assert first_frozen(1) == 3  # ...and a new value after one is an ordinary start


def test_the_source_read_is_the_best_one_the_log_has_sent_and_names_its_unit():
    from fdi_service.command_monitor import _SOURCE_UNIT

    grid = SignalGrid({"q": ("SCALED_IMU2.ygyro*0.001", "SCALED_IMU.ygyro*0.001")}, (), 0.1)
    assert grid.source_read("q") is None
    grid.feed(Message("SCALED_IMU", ygyro=10.0), 0.0)
    assert grid.source_read("q") is None  # the first second is held while its pace is measured
    grid.feed(Message("SCALED_IMU", ygyro=10.0), 1.0)
    assert grid.source_read("q") == "SCALED_IMU.ygyro*0.001"
    assert _SOURCE_UNIT[grid.source_read("q")] == "IMU 1"
    grid.feed(Message("SCALED_IMU2", ygyro=12.0), 1.05)  # a better source: read from now on
    assert _SOURCE_UNIT[grid.source_read("q")] == "IMU 2"
    grid.feed(Message("SCALED_IMU", ygyro=10.0), 1.08)
    assert grid.source_read("q") == "SCALED_IMU2.ygyro*0.001"
    assert _SOURCE_UNIT["IMU.GyrY"] == "IMU 1"  # a DataFlash log's first IMU
    assert _SOURCE_UNIT["IMU[1].GyrY"] == "IMU 2"


def test_a_better_source_that_stops_leaves_the_signal_to_the_next_until_it_sends_again():
    """IMU 2 drops out from 3 s to 6 s while IMU 1 goes on: q is held for the stale time, then
    read from IMU 1, not absent (before, the grid kept waiting for IMU 2 and the rates, and with
    them the command path, were absent to the end of a flight), and from IMU 2 once it is back."""
    grid = SignalGrid({"q": ("SCALED_IMU2.ygyro*0.001", "SCALED_IMU.ygyro*0.001")}, (), 0.1)
    rows, read = {}, {}
    for tick in range(100):
        t = tick * 0.1 + 0.05
        messages = [Message("SCALED_IMU", ygyro=10.0)]
        if not 30 <= tick < 60:
            messages.insert(0, Message("SCALED_IMU2", ygyro=20.0))
        for msg in messages:
            for step in grid.feed(msg, t):
                rows[step.index] = dict(zip(grid.names, step.values, strict=True))["q"]
        read[tick] = grid.source_read("q")
    assert rows[25] == 0.020 and read[25] == "SCALED_IMU2.ygyro*0.001"
    assert rows[35] == 0.020  # within the stale time: IMU 2's last value held
    assert all(rows[k] == 0.010 for k in range(42, 59))  # then IMU 1's
    assert read[50] == "SCALED_IMU.ygyro*0.001"
    assert all(rows[k] == 0.020 for k in range(61, 99))  # IMU 2's again once it sends
    assert read[70] == "SCALED_IMU2.ygyro*0.001"
    # absent for the one step between IMU 2's lapse and IMU 1's next sample (a gap the tests
    # pause over), not for the rest of the dropout
    assert [k for k, v in rows.items() if k >= 10 and math.isnan(v)] == [39]


def test_the_first_step_after_a_gap_or_a_reboot_says_so_and_no_other():
    """ATTITUDE at 10 Hz with its boot stamp: 3 s of silence (over [ingest] max_gap_s, 2 s),
    then the stamps going back 50 s (a reboot, more than reboot_backstep_s): each marks the
    first step after it ("gap", "reboot"), for the monitor to start its tests again."""
    grid = SignalGrid(SIGNALS, servos=(), dt=0.1, stale_s=1.0)
    arrivals = [k * 0.1 + 0.05 for k in range(40)] + [7.05 + k * 0.1 for k in range(40)]
    stamps = [60.0 + t for t in arrivals[:60]] + [10.0 + t for t in arrivals[60:]]
    steps = []
    for t, stamp in zip(arrivals, stamps, strict=True):
        steps += grid.feed(Message("ATTITUDE", roll=0.1, time_boot_ms=stamp * 1000), t)
    steps += grid.flush()
    marked = [(s.restart, round(s.time_s, 2)) for s in steps if s.restart is not None]
    assert marked == [("gap", 7.15), ("reboot", 9.15)]  # each step closes at its end
    assert (grid.counts["gaps"], grid.counts["reboots"]) == (1, 1)
