"""Resampling onto the model's dt: step closing, missing channels, staleness, controls."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _ingest_support import (
    CH,
    assembler,
    attitude,
    dataflash,
    feed_all,
    global_position,
    highres_imu,
    mavlink,
    servo,
    small_model,
    vfr_hud,
    wire,
)


def test_a_step_closes_only_when_data_for_a_later_step_arrives():
    asm = assembler()
    assert asm.feed(attitude(1000, pitch=0.1), 1.0) == []
    assert asm.feed(global_position(1000, 100.0), 1.0) == []  # same step: still open
    assert asm.feed(attitude(1040, pitch=0.1), 1.04) == []  # rounds to step 10 as well
    out = asm.feed(attitude(1100), 1.1)
    assert [s.index for s in out] == [10]
    assert out[0].boot_time_s == pytest.approx(1.0)
    assert asm.flush()[0].index == 11


def test_the_sample_nearest_the_grid_time_wins_inside_a_step():
    asm = assembler()
    feed_all(asm, [(0.96, attitude(960, pitch=0.3)), (1.01, attitude(1010, pitch=0.2))])
    (sample,) = asm.flush()
    assert sample.measurement[CH["theta"]] == pytest.approx(0.2 - small_model().trim.alpha)


def test_asynchronous_streams_land_on_their_own_steps():
    """ATTITUDE at 10 Hz, altitude at 5 Hz with a 30 ms phase: h is present every other step."""
    asm = assembler()
    messages = []
    for k in range(10, 20):
        messages.append((k / 10, attitude(k * 100)))
        if k % 2 == 0:
            messages.append((k / 10 + 0.03, global_position(k * 100 + 30, 100.0 + k)))
    out = feed_all(asm, messages) + asm.flush()
    assert [s.index for s in out] == list(range(10, 20))
    for s in out:
        h = s.measurement[CH["h"]]
        if s.index % 2 == 0:
            assert h == pytest.approx(s.index)
        else:
            assert math.isnan(h) and "h" in s.missing  # missing, not held
            assert "h" not in s.stale  # a 5 Hz stream is not a dropped one


def test_a_stream_that_stops_is_missing_then_reported_dropped():
    asm = assembler(stale_timeout_s=0.5)
    messages = []
    for k in range(10, 40):
        t = k * 100
        messages.append((k / 10, attitude(t)))
        if k < 20:  # altitude stops after step 19
            messages.append((k / 10, global_position(t, 100.0)))
    out = feed_all(asm, messages) + asm.flush()
    by_index = {s.index: s for s in out}
    assert all("h" not in by_index[k].missing for k in range(10, 20))
    assert all("h" in by_index[k].missing for k in range(20, 40))
    assert all("h" not in by_index[k].stale for k in range(10, 25))
    assert all("h" in by_index[k].stale for k in range(25, 40))
    assert asm.stats()["dropouts"] == {"GLOBAL_POSITION_INT": 1}
    # the other channels are untouched by the drop
    assert all(not math.isnan(by_index[k].measurement[CH["theta"]]) for k in range(10, 40))


def test_a_failover_source_is_used_only_when_the_preferred_stream_is_dropped():
    asm = assembler(stale_timeout_s=0.35)
    messages = []
    for k in range(10, 30):
        t = k * 100
        messages.append((k / 10, attitude(t, q=0.5)))
        if k < 15 and k % 2 == 0:  # HIGHRES_IMU at 5 Hz, then it stops
            messages.append((k / 10, highres_imu(t * 1000, 0.0, 0.1, 0.0)))
    out = {s.index: s for s in feed_all(asm, messages) + asm.flush()}
    assert out[12].measurement[CH["q"]] == pytest.approx(0.1, abs=1e-6)
    assert math.isnan(out[13].measurement[CH["q"]])  # preferred stream alive: no mixing
    assert out[20].measurement[CH["q"]] == pytest.approx(0.5)  # dropped: ATTITUDE takes over


def test_steps_without_any_data_inside_a_short_gap_are_all_missing():
    asm = assembler()
    feed_all(asm, [(1.0, attitude(1000)), (1.5, attitude(1500))])
    out = asm.flush()
    assert [s.index for s in out] == [15]  # the last data step (10..14 closed on arrival)
    stats = asm.stats()
    assert stats["empty_steps"] == 4 and stats["steps"] == 6


def test_messages_without_a_boot_stamp_are_placed_on_the_autopilot_clock():
    """VFR_HUD has no timestamp: it belongs to the step of the latest autopilot time seen."""
    from _ingest_support import aoa_ssa

    asm = assembler()
    out = feed_all(
        asm,
        [
            (5.00, attitude(1000)),
            (5.00, aoa_ssa(1_000_000, 0.0, 0.0)),
            (5.06, vfr_hud(14.0)),  # after step 10's stamps, however late: step 10
            (5.10, attitude(1100)),
            (5.10, aoa_ssa(1_100_000, 0.0, 0.0)),
            (5.10, vfr_hud(15.0)),  # after step 11's ATTITUDE: step 11
            (5.20, attitude(1200)),
        ],
    )
    assert [s.index for s in out] == [10, 11]
    trim = small_model().trim
    for sample, airspeed in zip(out, (14.0, 15.0), strict=True):
        expected = airspeed * math.cos(-trim.alpha) - trim.airspeed
        assert sample.measurement[CH["u"]] == pytest.approx(expected)
    assert asm.stats()["messages_used"] == 7
    assert out[0].time_s == pytest.approx(5.0)  # caller's clock kept beside the boot clock


def test_receive_time_follows_the_least_delayed_message():
    asm = assembler()
    out = feed_all(
        asm,
        [
            (5.30, attitude(1000)),  # delayed by 0.3 s on the link
            (5.02, attitude(1020)),  # 0.0 s delay: the true offset is 4.0 s
            (5.10, attitude(1100)),
            (5.20, attitude(1200)),
        ],
    )
    assert out[-1].time_s == pytest.approx(5.1, abs=1e-3)


def test_control_is_held_like_the_actuator_then_unknown():
    asm = assembler(control_hold_s=0.3)
    messages = [(1.0, servo(1_000_000, [1600, 1600, 1500]))]
    for k in range(10, 18):
        messages.append((k / 10, attitude(k * 100)))
    out = {s.index: s for s in feed_all(asm, messages) + asm.flush()}
    assert out[10].control_age_s == 0.0
    np.testing.assert_allclose(out[13].control, out[10].control)
    assert out[13].control_age_s == pytest.approx(0.3)
    assert np.all(np.isnan(out[14].control))
    assert asm.stats()["control_unknown_steps"] == 4


def test_servo_time_usec_wrapping_at_32_bits_is_not_a_reboot():
    asm = assembler()
    wrap_ms = 2**32 // 1000  # 4294967 ms
    base = wrap_ms - 200
    messages = []
    for i in range(5):
        t_ms = base + 100 * i
        messages.append((t_ms / 1000, attitude(t_ms)))
        messages.append((t_ms / 1000, servo((t_ms * 1000) % 2**32, [1500, 1500, 1500])))
    out = feed_all(asm, messages) + asm.flush()
    stats = asm.stats()
    assert stats["reboots"] == 0 and stats["late"] == 0
    assert all(s.control_age_s == 0.0 for s in out)


def test_a_stream_is_its_message_and_its_own_instance_field():
    """Two IMUs of one message (RAW_IMU ``id``, a DataFlash ``I``) are two streams: the same
    stamp on each is not a duplicate. A message without such a field is one stream, whatever
    its class carries (every pymavlink class has ``id``, its message id)."""
    asm = assembler()
    messages = []
    for i in range(5):
        t_ms = 1000 + 100 * i
        messages.append((t_ms / 1000, attitude(t_ms)))
        for imu in (0, 1):
            raw = mavlink.MAVLink_raw_imu_message(t_ms * 1000, 0, 0, 0, 0, 0, 0, 0, 0, 0, imu)
            messages.append((t_ms / 1000, wire(raw)))
            messages.append((t_ms / 1000, dataflash("IMU", TimeUS=t_ms * 1000, I=imu)))
    feed_all(asm, messages)
    assert asm.stats()["duplicates"] == 0
    assert asm._stream_key(messages[0][1], "ATTITUDE") == ("ATTITUDE", None)
    assert asm._stream_key(messages[1][1], "RAW_IMU") == ("RAW_IMU", 0)
    assert asm._stream_key(messages[3][1], "RAW_IMU") == ("RAW_IMU", 1)
    assert asm._stream_key(messages[4][1], "IMU") == ("IMU", 1)


def test_tick_keeps_steps_coming_while_the_link_is_silent_then_stops():
    asm = assembler(stale_timeout_s=0.5, max_gap_s=1.0)
    feed_all(asm, [(k / 10, attitude(k * 100)) for k in range(10, 15)])
    assert asm.tick(1.45) == []  # nothing overdue yet
    out = asm.tick(2.0)  # 0.6 s of silence
    assert [s.index for s in out] == [14, 15, 16, 17, 18]
    assert all("theta" in s.missing for s in out[1:])
    assert all(s.stale == () for s in out)  # 0.4 s of silence is not yet a dropped stream
    out = asm.tick(10.0)  # long silence: at most max_gap_s past the last data
    assert [s.index for s in out] == [19, 20, 21, 22, 23, 24]
    assert [("theta" in s.stale) for s in out] == [False] + [True] * 5
    assert asm.stats()["dropouts"] == {"ATTITUDE": 1}
    assert asm.tick(11.0) == []
    back = feed_all(asm, [(20.0, attitude(20_000)), (20.1, attitude(20_100))])
    assert [s.restart for s in back] == ["gap"]
