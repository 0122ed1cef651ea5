"""The clock gate: one frame cannot make the filter restart; a real reboot or outage can."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from fdi_service.ingest.clock_gate import ClockGate


@dataclass
class Msg:
    time_boot_ms: int
    name: str = "ATTITUDE"

    def get_type(self) -> str:
        return self.name


def fed(gate: ClockGate, stamps_ms: list[int], now: list[float] | None = None) -> list[int]:
    out = []
    for i, ms in enumerate(stamps_ms):
        out += [m.time_boot_ms for m in gate.feed(Msg(ms), None if now is None else now[i])]
    return out


def test_a_lone_frame_going_back_is_dropped_and_counted():
    gate = ClockGate()
    assert fed(gate, [50_000, 50_100, 0, 50_200, 50_300]) == [50_000, 50_100, 50_200, 50_300]
    assert (gate.refused, gate.confirmed) == (1, 0)


def test_a_reboot_confirmed_by_five_frames_goes_through_in_order():
    gate = ClockGate()
    out = fed(gate, [50_000, 50_100, 0, 100, 200, 300, 400, 500])
    assert out == [50_000, 50_100, 0, 100, 200, 300, 400, 500]
    assert (gate.refused, gate.confirmed) == (0, 1)


def test_a_stamp_far_ahead_waits_but_an_outage_as_long_as_its_silence_does_not():
    gate = ClockGate()
    assert fed(gate, [10_000, 10_100, 4_000_000_000 // 1000, 10_200]) == [10_000, 10_100, 10_200]
    assert gate.refused == 1
    gate = ClockGate()
    # 30 s without frames on the caller's clock, then the stream resumes 30 s later
    assert fed(gate, [10_000, 40_000], now=[0.0, 30.0]) == [10_000, 40_000]


@dataclass
class Servo:
    time_usec: int

    def get_type(self) -> str:
        return "SERVO_OUTPUT_RAW"


def test_the_servo_clock_wrapping_at_32_bits_passes_but_a_real_jump_back_waits():
    wrap_us = 2**32
    gate = ClockGate()
    stamps = [wrap_us - 200_000, wrap_us - 100_000, 1, 100_000, 200_000]  # wraps after the 2nd
    assert [m.time_usec for s in stamps for m in gate.feed(Servo(s))] == stamps
    assert (gate.refused, gate.confirmed) == (0, 0)
    assert gate.feed(Servo(50_000_000)) == []  # 50 s ahead: held
    assert gate.feed(Servo(300_000)) != [] and gate.refused == 1


def test_unwrap_stamp_moves_by_whole_wraps_to_the_nearest():
    from fdi_service.ingest.fields import STAMP_WRAP_S, stamp_wraps, unwrap_stamp

    assert stamp_wraps("SERVO_OUTPUT_RAW") and not stamp_wraps("ATTITUDE")
    assert unwrap_stamp(0.1, STAMP_WRAP_S - 0.1) == pytest.approx(0.1 + STAMP_WRAP_S)
    assert unwrap_stamp(0.1, 3 * STAMP_WRAP_S) == pytest.approx(0.1 + 3 * STAMP_WRAP_S)
    assert unwrap_stamp(STAMP_WRAP_S - 0.1, 0.1) == pytest.approx(-0.1)
    assert unwrap_stamp(12.0, 11.9) == 12.0
