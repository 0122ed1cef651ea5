"""The identified airframe's grid keeps the flight's pace: a stream four times faster than real
time (a simulator run fast, a log streamed fast) is placed on the autopilot's stamps, one sample
to a step as at real time whatever its arrival jitter, a reboot does not break it, and a
real-time stream keeps its arrival times exactly."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from fdi_service.identification.signals import SignalGrid
from tests.unit._grid_support import Message

SIGNALS = {"roll": ("ATTITUDE.roll",), "airspeed": ("VFR_HUD.airspeed",)}


def _flight(seconds: float, boot_s: float = 30.0, stamped: bool = True):
    """(autopilot time, message): at 10 Hz an unstamped VFR_HUD, then half a step later an
    ATTITUDE (stamped, or not) whose roll counts the samples (0.001 each)."""
    out = []
    for k in range(round(seconds * 10)):
        t = boot_s + 0.1 * k
        out.append((t, Message("VFR_HUD", airspeed=15.0 + 0.01 * k)))
        stamp = {"time_boot_ms": round((t + 0.05) * 1000)} if stamped else {}
        out.append((t + 0.05, Message("ATTITUDE", roll=0.001 * k, **stamp)))
    return out


def _arrivals(flight, pace: float, start_s: float, jitter_s: float = 0.02, seed: int = 3):
    """Each message's arrival: the flight's time over ``pace``, with arrival jitter."""
    delays = np.random.default_rng(seed).uniform(0.0, jitter_s, len(flight))
    t0 = flight[0][0]
    return [(start_s + (t - t0 + d) / pace, m) for (t, m), d in zip(flight, delays, strict=True)]


def _grid_steps(fed):
    grid = SignalGrid(SIGNALS, (), dt=0.1)
    steps = [s for time_s, msg in fed for s in grid.feed(msg, time_s)] + grid.flush()
    return grid, steps


def _samples_per_step(steps, after_roll: float) -> list[int]:
    """How many ATTITUDE samples each step took, from the step holding ``after_roll`` on."""
    rolls = [float(s.values[0]) for s in steps]
    first = next(i for i, r in enumerate(rolls) if r >= after_roll - 1e-9)
    return [round((b - a) / 0.001) for a, b in itertools.pairwise(rolls[first:])]


def test_a_stream_four_times_faster_is_stepped_at_the_flights_own_pace():
    flight = _flight(60.0)
    # arrival jitter of 5 ms, 20 ms of the flight's time at this pace: the stamps place it
    grid, steps = _grid_steps(_arrivals(flight, 4.0, start_s=200.0, jitter_s=0.02))
    assert math.isclose(grid.pace, 4.0, rel_tol=0.01)
    real_grid, real_steps = _grid_steps(_arrivals(flight, 1.0, start_s=500.0, jitter_s=0.02))
    assert real_grid.pace == 1.0
    rolls = [float(s.values[0]) for s in steps]
    assert rolls == [float(s.values[0]) for s in real_steps]  # one sample to a step, from the first
    assert set(_samples_per_step(steps, after_roll=0.0)) == {1}
    assert grid.counts["late"] == 0


def test_a_reboot_in_a_fast_stream_keeps_the_pace():
    before, after = _flight(20.0, boot_s=300.0), _flight(20.0, boot_s=0.5)
    fed = _arrivals(before, 4.0, start_s=100.0, jitter_s=0.005)
    fed += _arrivals(after, 4.0, start_s=fed[-1][0] + 0.5, jitter_s=0.005, seed=4)
    grid, steps = _grid_steps(fed)
    assert math.isclose(grid.pace, 4.0, rel_tol=0.02)
    rolls = [float(s.values[0]) for s in steps]
    restart = rolls.index(0.0, 1)  # the new boot's first sample (the silence held, then NaN)
    assert math.isnan(rolls[restart - 1])
    tail = steps[restart:]
    assert set(_samples_per_step(tail, after_roll=0.010)) == {1}  # after the new boot's 1st s


def test_a_real_time_stream_keeps_its_arrival_times():
    flight = _flight(30.0)
    for stamped in (True, False):  # with boot stamps, and without (as a ULog's records)
        fed = _arrivals(_flight(30.0, stamped=stamped), 1.0, start_s=50.0, jitter_s=0.04)
        grid, steps = _grid_steps(fed)
        assert grid.pace == 1.0
        origin = fed[0][0]
        # each step closes at the grid's origin (the first arrival) plus whole steps
        expected = [origin + (s.index + 1) * 0.1 for s in steps]
        assert [s.time_s for s in steps] == pytest.approx(expected, abs=1e-9)
        assert steps[-1].index == math.floor((fed[-1][0] - origin) / 0.1 + 1e-9)
    assert len(flight) == 600


def test_stamps_that_do_not_tell_the_time_leave_the_arrival_times():
    """An autopilot whose boot stamp never moves (or runs 1000 times the arrivals): the stamps
    cannot place anything, so the arrival times do, and every sample has its step."""
    for scale in (0.0, 1000.0):
        flight = _flight(10.0)
        for t, m in flight:
            if hasattr(m, "time_boot_ms"):
                m.time_boot_ms = round(30_000 + scale * (t - 30.0) * 1000)
        grid, steps = _grid_steps(_arrivals(flight, 1.0, start_s=50.0))
        assert grid.pace == 1.0
        assert set(_samples_per_step(steps, after_roll=0.0)) == {1}
