"""Live steps close as soon as nothing still to come can change them (close_early), with the
samples of the reference rule (a step closes at the next step's first message)."""

from __future__ import annotations

import random

import numpy as np
import pytest
from _ingest_support import (
    aoa_ssa,
    assembler,
    attitude,
    global_position,
    highres_imu,
    scaled_imu,
    servo,
    vfr_hud,
)

from fdi_service.config import load_config
from fdi_service.monitor import Monitor


def _fed(asm, messages):
    """(sample, position of the message whose feeding handed it on) for every sample."""
    out = []
    for k, (time_s, msg) in enumerate(messages):
        out += [(sample, k) for sample in asm.feed(msg, time_s)]
    return out + [(sample, len(messages)) for sample in asm.flush()]


def _same_samples(reference, early) -> None:
    assert [s.index for s, _ in early] == [s.index for s, _ in reference]
    for (a, _), (b, _) in zip(reference, early, strict=True):
        assert np.array_equal(a.measurement, b.measurement, equal_nan=True), a.index
        assert np.array_equal(a.control, b.control, equal_nan=True), a.index
        assert (a.missing, a.stale, a.control_age_s, a.restart) == (
            b.missing,
            b.stale,
            b.control_age_s,
            b.restart,
        ), a.index
        assert b.time_s == pytest.approx(a.time_s, abs=1e-3)  # the clock offset, as known then


def _mixed_rates(seed: int = 0) -> list:
    """20 s as an autopilot streams it, with jitter and arrival delays: ATTITUDE at 50 Hz, the
    IMU at 10 Hz 30 ms after the grid, then the airspeed (no stamp: placed at the latest
    autopilot time), the altitude 10 ms after the grid, the angle of attack and the servos on
    it, and a second IMU at 5 Hz (a failover source, not read while the first is live). The
    first IMU is silent from 8 to 10.5 s."""
    rng = random.Random(seed)
    messages = []
    for ms in range(0, 20_000, 20):
        jitter = rng.randint(-3, 3)
        t = (ms + jitter) / 1000
        messages.append((t + 0.002, attitude(ms + jitter, pitch=0.01 * (ms % 700) / 700)))
        if ms % 100 == 0:
            if not 8_000 <= ms < 10_500:
                gyro = rng.gauss(0.0, 0.01)
                messages.append((t + 0.033, highres_imu((ms + 30) * 1000, gyro, gyro, gyro)))
            messages.append((t + 0.034, vfr_hud(12.0 + rng.random())))
            messages.append((t + 0.012, global_position(ms + 10, 100.0 + rng.random())))
            messages.append((t + 0.004, aoa_ssa(ms * 1000, 3.0, 0.1)))
            messages.append((t + 0.005, servo(ms * 1000, [1500 + ms % 50, 1500, 1400])))
        if ms % 200 == 0:
            messages.append((t + 0.006, scaled_imu(ms, 1, 2, 3)))
    return sorted(messages, key=lambda m: m[0])


def test_mixed_rates_give_the_reference_samples_mostly_a_step_sooner():
    messages = _mixed_rates()
    reference_asm, early_asm = assembler(), assembler()
    early_asm.close_early = True
    reference = _fed(reference_asm, messages)
    early = _fed(early_asm, messages)
    _same_samples(reference, early)
    sooner = [a.index for (a, k), (_, k_early) in zip(reference, early, strict=True) if k_early < k]
    assert len(sooner) > 0.8 * len(reference)
    # while the IMU is missing its steps wait (its next sample could still come); once it is
    # dropped (stale after 1 s) the failover IMU is read, and its 5 Hz steps close early
    assert not [i for i in sooner if 80 <= i < 90]
    assert {i for i in sooner if 90 <= i < 105} == set(range(90, 105, 2))
    # it comes back at 10.53 s: steps wait stale_timeout_s (others might come back too),
    # then close early again
    assert not [i for i in sooner if 105 <= i < 116]
    assert set(range(116, 190)) <= set(sooner)
    assert early_asm.counts["superseded"] > 0  # the 50 Hz attitude after the nearest sample
    assert early_asm.counts["late"] == reference_asm.counts["late"]
    assert (
        early_asm.counts["messages_used"] + early_asm.counts["superseded"]
        == reference_asm.counts["messages_used"]
    )


def test_a_stream_sampled_before_the_grid_time_holds_its_steps():
    """A sample before t_j may still be beaten by the stream's next one: with the altitude
    20 ms before the grid, no step can close before the next step's data."""
    messages = []
    for t, msg in _mixed_rates():
        if msg.get_type() == "GLOBAL_POSITION_INT" and msg.time_boot_ms >= 1000:
            msg = global_position(msg.time_boot_ms - 30, 100.0)  # 20 ms before the grid
        messages.append((t, msg))
    early_asm = assembler()
    early_asm.close_early = True
    reference = _fed(assembler(), messages)
    early = _fed(early_asm, messages)
    _same_samples(reference, early)
    assert all(k_early == k for (_, k), (_, k_early) in zip(reference, early, strict=True))


def test_after_an_outage_the_first_stream_back_does_not_close_the_step_alone():
    """A 1.5 s outage of every stream (stale, not yet a gap): when the first frame comes
    back, the others are on their way within the same step, so the step waits."""
    messages = [(t, m) for t, m in _mixed_rates() if not 14.0 <= t < 15.5]
    early_asm = assembler()
    early_asm.close_early = True
    reference = _fed(assembler(), messages)
    early = _fed(early_asm, messages)
    _same_samples(reference, early)
    assert early_asm.counts["late"] == 0


def test_steps_do_not_close_early_before_the_streams_are_steady():
    """Each stream's first appearance restarts a wait of stale_timeout_s: a stream that
    starts a little after the others is not taken for a missing one."""
    messages = _mixed_rates()
    early_asm = assembler(stale_timeout_s=1.0)
    early_asm.close_early = True
    early = _fed(early_asm, messages)
    reference = _fed(assembler(stale_timeout_s=1.0), messages)
    first_sooner = next(a.index for (a, k), (_, ke) in zip(reference, early, strict=True) if ke < k)
    assert first_sooner * 0.1 >= 1.0  # the last stream (the IMU) appeared at 0.03 s


@pytest.fixture(scope="module")
def simulator_log(tmp_path_factory) -> list:
    """60 s of the 6-DOF simulator's telemetry (envelope flight, a q dropout and a stuck
    pitch), as pymavlink decodes it, with the log's times."""
    from pymavlink import mavutil

    from sim_bridge.cli import main as sim_main

    tlog = tmp_path_factory.mktemp("early") / "flight.tlog"
    code = sim_main(
        ["run", "--fast", "--udp", "off", "--duration", "60", "--fidelity", "nonlinear",
         "--excitation", "envelope", "--fault", "dropout:q@20-23", "--fault", "stuck:theta@40-45",
         "--tlog", str(tlog), "--quiet"]
    )  # fmt: skip
    assert code == 0
    log = mavutil.mavlink_connection(str(tlog))
    messages = []
    while (msg := log.recv_match()) is not None:
        messages.append((log.timestamp, msg))
    return messages


def test_a_simulator_flight_closes_each_step_on_its_own_burst_with_the_same_samples(
    simulator_log,
):
    reference_monitor, early_monitor = Monitor(load_config()), Monitor(load_config())
    early_monitor.close_steps_early()
    reference = _fed(reference_monitor.assembler, simulator_log)
    early = _fed(early_monitor.assembler, simulator_log)
    _same_samples(reference, early)
    sooner = sum(1 for (_, k), (_, k_early) in zip(reference, early, strict=True) if k_early < k)
    assert sooner >= 0.95 * len(reference)
    stamps = [t for t, _ in simulator_log]
    # each step is handed on by a frame of its own burst (the simulator stamps a burst alike)
    own = sum(1 for s, k in early if k < len(stamps) and stamps[k] - s.time_s < 0.05)
    assert own >= 0.95 * len(early)


@pytest.mark.parametrize("early", [True, False], ids=["live", "reference rule"])
def test_the_live_service_hands_each_step_on_in_its_own_burst(simulator_log, early, monkeypatch):
    """The service closes steps early: a step's age when handed on (from its first data's
    arrival) is under a millisecond, not the 100 ms until the next burst."""
    from fdi_service.service import Service

    config = load_config()
    config["link"].update(connect="udpin:127.0.0.1:0", out=[], send_on_connect=False)
    config["outputs"]["print_alerts"] = False
    if not early:  # the service as it was: every monitor it makes keeps the reference rule
        monkeypatch.setattr(Monitor, "close_steps_early", lambda self: None)
    now = [0.0]
    service = Service(config, clock=lambda: now[0])
    start = simulator_log[0][0]
    for stamp, msg in simulator_log:
        now[0] = stamp - start
        service._from_autopilot(bytes(msg.get_msgbuf()))
    ages = np.array(service.step_ages_s)
    assert ages.size > 500
    if early:
        assert np.median(ages) < 1e-3
    else:
        assert np.median(ages) == pytest.approx(0.1, abs=1e-3)
