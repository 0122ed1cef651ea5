"""The Monitor: assembler + supervisor, timing convention and statistics."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _ingest_support import ContractMapping, attitude, servo, small_model

from fdi_service.monitor import Monitor


def make_monitor():
    return Monitor(None, small_model(), ContractMapping())


def run(monitor, steps=30, pwm=lambda k: [1500, 1500, 1400]):
    out = []
    for k in range(10, 10 + steps):
        out += monitor.feed(attitude(k * 100, pitch=0.05), k / 10)
        out += monitor.feed(servo(k * 100_000, pwm(k)), k / 10)
    return out + monitor.flush()


def test_each_step_gets_the_control_of_the_previous_step():
    monitor = make_monitor()
    out = run(monitor, steps=6, pwm=lambda k: [1500 + 10 * k, 1500 + 10 * k, 1400])
    assert [s.step.step for s in out] == list(range(6))
    np.testing.assert_array_equal(out[0].control, np.zeros(4))  # no previous input
    per_rad = ContractMapping().pwm_per_rad
    trim_elevator = small_model().trim.elevator
    for prev, s in itertools.pairwise(out):
        k = round(prev.boot_time_s * 10)
        assert s.control[0] == pytest.approx(10 * k / per_rad - trim_elevator)


def test_stats_count_frames_steps_and_bad_data():
    monitor = make_monitor()

    class BadData:
        def get_type(self):
            return "BAD_DATA"

    assert monitor.feed(BadData(), 0.5) == []
    out = run(monitor, steps=20)
    stats = monitor.stats()
    assert stats["frames"] == 40 and stats["bad_frames"] == 1
    assert stats["messages_used"] == 40 and stats["steps"] == len(out) == 20
    assert stats["missing_steps"]["h"] == 20  # no altitude stream in this test
    monitor.note_frames(frames=5, bad_frames=2)
    assert monitor.stats()["frames"] == 45 and monitor.stats()["bad_frames"] == 3


def test_a_reboot_restarts_the_supervisor():
    monitor = make_monitor()
    out = []
    for k in range(10, 20):
        out += monitor.feed(attitude(600_000 + k * 100, pitch=0.05), k / 10)
    for k in range(10, 20):
        out += monitor.feed(attitude(k * 100, pitch=0.05), 100 + k / 10)
    out += monitor.flush()
    assert [s.restart for s in out].count("reboot") == 1
    restarted = [s.restart == "reboot" for s in out].index(True)
    assert out[restarted].step.step == 0  # counted from the new start
    assert monitor.stats()["restarts"] == 1
