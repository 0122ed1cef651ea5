"""Bad input at the assembler: each case is counted, the good samples around it are kept."""

from __future__ import annotations

import math

import pytest
from _ingest_support import (
    CH,
    TRIM,
    assembler,
    attitude,
    dataflash,
    feed_all,
    global_position,
    gps_raw,
    scaled_imu,
)


def run(asm, messages):
    return feed_all(asm, messages, flush=True)


def theta(sample):
    return sample.measurement[CH["theta"]] + TRIM.alpha


def test_other_system_and_component_ids_are_ignored_and_counted():
    asm = assembler(system_id=1, component_id=1)
    out = run(
        asm,
        [
            (1.0, attitude(1000, pitch=0.1)),
            (1.0, attitude(1000, pitch=0.9, system=2)),  # another vehicle
            (1.0, global_position(1000, 500.0, component=190)),  # a GCS echo
            (1.1, attitude(1100, pitch=0.1)),
        ],
    )
    assert [round(theta(s), 6) for s in out] == [0.1, 0.1]
    assert all(math.isnan(s.measurement[CH["h"]]) for s in out)
    assert asm.stats()["foreign_ids"] == 2


def test_any_id_when_configured_zero():
    asm = assembler(system_id=0, component_id=0)
    out = run(asm, [(1.0, attitude(1000, pitch=0.2, system=7, component=3))])
    assert theta(out[0]) == pytest.approx(0.2)


def test_duplicate_timestamps_are_dropped_and_counted():
    asm = assembler()
    out = run(
        asm,
        [
            (1.0, attitude(1000, pitch=0.1)),
            (1.0, attitude(1000, pitch=0.7)),  # same stream, same stamp: a repeat
            (1.1, attitude(1100, pitch=0.2)),
        ],
    )
    assert [round(theta(s), 6) for s in out] == [0.1, 0.2]
    assert asm.stats()["duplicates"] == 1


def test_out_of_order_samples_are_kept_while_their_step_is_open_late_ones_counted():
    asm = assembler()
    out = run(
        asm,
        [
            (1.0, attitude(1010, pitch=0.1)),
            (1.0, attitude(980, pitch=0.3)),  # earlier stamp, same (open) step: kept
            (1.1, attitude(1100, pitch=0.2)),  # closes step 10
            (1.1, attitude(1000, pitch=0.5)),  # step 10 is closed: late
            (1.2, attitude(1200, pitch=0.4)),
        ],
    )
    assert [s.index for s in out] == [10, 11, 12]
    assert theta(out[0]) == pytest.approx(0.1)  # nearest to the grid time (10 ms vs 20 ms)
    stats = asm.stats()
    assert stats["out_of_order"] == 2 and stats["late"] == 1
    assert stats["messages_used"] == 4


@pytest.mark.parametrize("bad", [math.nan, math.inf, 4.0])
def test_nan_and_out_of_range_fields_are_refused_other_fields_kept(bad):
    asm = assembler()
    out = run(asm, [(1.0, attitude(1000, roll=0.2, pitch=bad)), (1.1, attitude(1100, pitch=0.1))])
    assert math.isnan(out[0].measurement[CH["theta"]])
    assert out[0].measurement[CH["phi"]] == pytest.approx(0.2)  # same message, good field
    assert theta(out[1]) == pytest.approx(0.1)
    refused = asm.stats()["refused"]
    reason = "out_of_range" if math.isfinite(bad) else "non_finite"
    assert refused == {f"{reason}:ATTITUDE.pitch": 1}


def test_gyro_spike_beyond_the_configured_limit_is_refused():
    asm = assembler(limits={"q": [-8.7, 8.7]})  # a 500 deg/s gyro
    out = run(asm, [(1.0, scaled_imu(1000, 0, 12000, 0)), (1.1, scaled_imu(1100, 0, 100, 0))])
    assert math.isnan(out[0].measurement[CH["q"]])
    assert out[1].measurement[CH["q"]] == pytest.approx(0.1)
    assert asm.stats()["refused"] == {"out_of_range:SCALED_IMU.ygyro": 1}


def test_reboot_time_going_back_restarts_and_keeps_every_sample():
    asm = assembler()
    before = [(k / 10, attitude(600_000 + k * 100, pitch=0.1)) for k in range(5)]
    after = [(100 + k / 10, attitude(500 + k * 100, pitch=0.2)) for k in range(5)]
    out = run(asm, before + after)
    assert len(out) == 10
    assert [s.restart for s in out] == [None] * 5 + ["reboot"] + [None] * 4
    assert [round(theta(s), 6) for s in out] == [0.1] * 5 + [0.2] * 5
    assert [s.index for s in out[5:]] == [5, 6, 7, 8, 9]
    assert asm.stats()["reboots"] == 1


def test_a_long_gap_starts_a_new_segment():
    asm = assembler(max_gap_s=1.0)
    messages = [(k / 10, attitude(k * 100)) for k in range(10, 13)]
    messages += [(k / 10, attitude(k * 100)) for k in range(100, 103)]  # 8.8 s later
    out = run(asm, messages)
    assert [s.index for s in out] == [10, 11, 12, 100, 101, 102]
    assert out[3].restart == "gap"
    assert asm.stats()["gaps"] == 1 and asm.stats()["empty_steps"] == 0


def test_gps_altitude_is_ignored_until_a_fix():
    asm = assembler()
    out = run(
        asm,
        [
            (1.0, gps_raw(1_000_000, 1, 17000.0)),  # no fix: altitude garbage
            (1.0, global_position(1000, 17000.0)),
            (1.1, gps_raw(1_100_000, 3, 100.0)),  # 3D fix
            (1.1, global_position(1100, 101.0)),
        ],
    )
    assert math.isnan(out[0].measurement[CH["h"]])
    assert out[1].measurement[CH["h"]] == pytest.approx(1.0)
    assert asm.stats()["refused"] == {"no_gps_fix:GLOBAL_POSITION_INT.alt": 1}


def test_dataflash_gps_altitude_waits_for_status_3():
    """The flightcoach log: GPS Alt jumps before the fix (Status 1)."""
    asm = assembler(sources={"altitude": ["GPS.Alt"]}, limits={"altitude": [-1000.0, 30000.0]})
    out = run(
        asm,
        [
            (1.0, dataflash("GPS", TimeUS=1_000_000, Status=1, Alt=17000.0)),
            (1.1, dataflash("GPS", TimeUS=1_100_000, Status=3, Alt=102.0)),
        ],
    )
    assert math.isnan(out[0].measurement[CH["h"]])
    assert out[1].measurement[CH["h"]] == pytest.approx(2.0)


def test_messages_before_any_autopilot_time_are_counted_not_guessed():
    from _ingest_support import vfr_hud

    asm = assembler()
    out = run(asm, [(0.9, vfr_hud(12.0)), (1.0, attitude(1000, pitch=0.1))])
    assert len(out) == 1 and asm.stats()["unstamped"] == 1
