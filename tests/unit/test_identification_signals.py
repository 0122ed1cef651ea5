"""The signal grid: values held for a signal's own interval (a lost heartbeat does not make the
mode absent), absent after that, fresh only in the step their message arrived."""

from __future__ import annotations

import math

from fdi_service.identification.signals import SignalGrid

SIGNALS = {"mode": ("HEARTBEAT.custom_mode",), "roll": ("ATTITUDE.roll",)}


class Message:
    def __init__(self, kind: str, **fields: float) -> None:
        self._kind = kind
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self._kind

    def get_srcSystem(self) -> int:
        return 1

    def get_srcComponent(self) -> int:
        return 1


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
