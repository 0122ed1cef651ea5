"""Alert policy: which messages a supervisor result turns into, how often, and never more."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.config import ConfigError, section_to_dataclass
from fdi_service.estimation.transitions import TABLE, EventType
from fdi_service.estimation.types import FaultClass, FaultEvent, Mode, StepResult
from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.statustext import StatusTextAssembler
from fdi_service.outputs.alerts import (
    OUTBOUND_TYPES,
    Alert,
    AlertPolicy,
    AlertsConfig,
    RateLimiter,
    alert_line,
    event_alert,
)
from tests._shared import shared_dialect


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


def _event(kind, step=300, cls=None, channel=None, confidence=None, detail="", mode=None):
    if mode is None:  # the mode the table moves the run to (screens keep NOMINAL here)
        transition = {"detected": "detected", "cleared": "cleared"}.get(kind)
        if kind == "isolated":
            transition = f"isolated_{cls}"
        mode = TABLE[transition].target if transition else Mode.NOMINAL
    event = FaultEvent(kind, step, cls, channel, 40.0, 0.05, 7.8, confidence, detail, mode=mode)
    return event


def _result(step, mode=Mode.NOMINAL, events=(), cls=None, channel=None, missing=(), flt="okf"):
    ones = np.ones(9)
    return StepResult(
        step=step,
        mode=mode,
        active_filter=flt,
        estimate=np.zeros(9),
        estimate_std=ones,
        innovation=np.zeros(9),
        nqi=12.5,
        nqi_threshold=16.92,
        test_statistic=30.0,
        test_threshold=101.3,
        scale_factors=np.array([1, 1, 1, 25.0, 1, 1, 1, 1, 1]),
        fading_factors=ones * 1.5,
        eps_rkf=0.05 if mode != Mode.NOMINAL else None,
        eps_akf=7.8 if mode != Mode.NOMINAL else None,
        fault_class=cls,
        channel=channel,
        missing=tuple(missing),
        events=tuple(events),
    )


def _quiet(**kw):
    return AlertsConfig(print_alerts=False, **kw)


def _texts(fdi, msgs):
    """What a ground station shows: STATUSTEXT sent through a codec and reassembled."""
    sender, receiver, assembler = Codec(fdi), Codec(fdi), StatusTextAssembler()
    got = receiver.feed(b"".join(sender.encode(m) for m in msgs))
    return [r for r in (assembler.add(m) for m in got if m.get_type() == "STATUSTEXT") if r]


def test_detection_isolation_and_clearing_texts(fdi):
    policy = AlertPolicy(_quiet(), fdi)
    msgs = policy.on_step(
        _result(300, events=[_event("detected", detail="windowed NQI 412.0 > 101.3")]), 30.0
    )
    msgs += policy.on_step(
        _result(
            320,
            Mode.SENSOR_FAULT,
            [_event("isolated", 320, FaultClass.SENSOR, "theta", 0.93)],
            FaultClass.SENSOR,
            "theta",
            flt="rkf",
        ),
        32.0,
    )
    msgs += policy.on_step(
        _result(600, events=[_event("cleared", 600, FaultClass.SENSOR, "theta")]), 60.0
    )
    assert _texts(fdi, msgs) == [
        (4, "FDI: fault detected (windowed NQI 412.0 > 101.3) - isolating"),
        (2, "FDI: sensor fault theta (pitch attitude) - using RKF, confidence 93%"),
        (5, "FDI: fault cleared (sensor theta) - back to OKF"),
    ]
    # the 68-character isolation text went out in two MAVLink 2 chunks
    chunks = [m for m in msgs if m.get_type() == "STATUSTEXT" and m.severity == 2]
    assert [m.chunk_seq for m in chunks] == [0, 1]


def test_actuator_isolation_text(fdi):
    policy = AlertPolicy(_quiet(), fdi)
    ev = _event("isolated", 320, FaultClass.ACTUATOR, "elevator")
    msgs = policy.on_step(
        _result(320, Mode.ACTUATOR_FAULT, [ev], FaultClass.ACTUATOR, "elevator"), 1.0
    )
    assert _texts(fdi, msgs) == [(2, "FDI: actuator fault elevator - using AKF")]


def test_rates_of_status_named_values_and_heartbeat(fdi):
    policy = AlertPolicy(_quiet(status_rate_hz=2.0, named_value_rate_hz=1.0), fdi)
    msgs = []
    for j in range(100):  # 10 s of steps at dt = 0.1 s
        msgs += policy.on_step(_result(j), j * 0.1)
    types = [m.get_type() for m in msgs]
    assert types.count("FDI_STATUS") == 20
    assert types.count("HEARTBEAT") == 10
    # 3 finite values in nominal (eps are None): NQI, test statistic, threshold, at 1 Hz
    assert types.count("NAMED_VALUE_FLOAT") == 30
    assert set(types) <= OUTBOUND_TYPES


def test_next_due_is_when_tick_has_something_to_send(fdi):
    """The service's housekeeping waits for this while the data flows: a tick before it sends
    nothing, a tick at or after it sends something."""
    policy = AlertPolicy(_quiet(status_rate_hz=2.0, named_value_rate_hz=1.0), fdi)
    assert policy.next_due(0.0) == 0.0  # the first heartbeat
    policy.on_step(_result(0), 0.0)
    for j in range(1, 40):
        now = j * 0.1
        due = policy.next_due(now)
        sent = policy.tick(now)
        assert bool(sent) == (now >= due - 1e-9), (now, due)
    off = AlertPolicy(_quiet(status_rate_hz=0.0, named_value_rate_hz=0.0), fdi)
    off.on_step(_result(0), 0.0)
    assert off.next_due(0.5) == 1.0  # the heartbeat alone: the status messages are off
    held = AlertPolicy(_quiet(statustext_burst=1, statustext_per_minute=1.0), fdi)
    for j, kind in enumerate(["detected", "cleared", "detected"]):
        held.on_step(_result(j, events=[_event(kind, j)]), 0.1 * j)
    assert held.limiter.held and held.next_due(0.3) == 0.3  # held alerts: due at every tick


def test_heartbeat_is_an_onboard_computer_and_ticks_without_steps(fdi):
    policy = AlertPolicy(_quiet(), fdi)
    beats = [m for t in range(5) for m in policy.tick(float(t))]
    assert len(beats) == 5
    assert {m.type for m in beats} == {fdi.MAV_TYPE_ONBOARD_CONTROLLER}
    assert {m.autopilot for m in beats} == {fdi.MAV_AUTOPILOT_INVALID}
    wire = Codec(fdi).feed(b"".join(Codec(fdi, 1, 191).encode(m) for m in beats))
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in wire} == {(1, 191)}


def test_fdi_status_carries_the_step(fdi):
    policy = AlertPolicy(_quiet(), fdi, start_time=100.0)
    ev = _event("isolated", 320, FaultClass.SENSOR, "theta", 0.93)
    res = _result(320, Mode.SENSOR_FAULT, [ev], FaultClass.SENSOR, "theta", ["h"], "rkf")
    status = [m for m in policy.on_step(res, 102.5) if m.get_type() == "FDI_STATUS"]
    (msg,) = Codec(fdi).feed(Codec(fdi).encode(status[0]))
    assert msg.time_boot_ms == 2500 and msg.step == 320
    assert msg.state == fdi.FDI_STATE_SENSOR_FAULT and msg.active_filter == fdi.FDI_FILTER_RKF
    assert msg.fault_class == fdi.FDI_FAULT_CLASS_SENSOR and msg.channel == fdi.FDI_CHANNEL_THETA
    assert msg.channel_name == "theta"
    assert msg.missing_mask == 1 << 4  # h is channel index 4
    assert msg.scale_factors[3] == pytest.approx(25.0)
    assert msg.confidence == pytest.approx(0.93)
    assert msg.eps_rkf == pytest.approx(0.05) and msg.nqi_threshold == pytest.approx(16.92)


def test_nominal_fdi_status_has_nan_criteria(fdi):
    policy = AlertPolicy(_quiet(), fdi)
    (status,) = [m for m in policy.on_step(_result(1), 0.0) if m.get_type() == "FDI_STATUS"]
    assert math.isnan(status.eps_rkf) and math.isnan(status.confidence) and status.channel == 0


def test_flapping_fault_cannot_flood_the_link(fdi):
    cfg = _quiet(statustext_burst=5, statustext_per_minute=6.0)
    policy = AlertPolicy(cfg, fdi)
    duration = 600.0
    msgs = []
    t = 0.0
    j = 0
    while t < duration:  # detected and cleared alternately, every 0.5 s
        kind = "detected" if j % 2 == 0 else "cleared"
        msgs += policy.on_step(_result(j, events=[_event(kind, j)]), t)
        t += 0.5
        j += 1
    offered = j
    sent = len(policy.sent_alerts)
    assert sent <= cfg.statustext_burst + cfg.statustext_per_minute * duration / 60.0 + 1
    assert sent < offered / 10
    assert any("alerts held back" in a.text for a in policy.sent_alerts)
    # the last event was "cleared": after a quiet spell the ground station learns it
    msgs = []
    for k in range(1, 30):
        msgs += policy.tick(duration + k)
    final = _texts(fdi, msgs)
    assert final and final[-1][1].endswith("last: FDI: fault cleared - back to OKF")
    assert policy.limiter.held == []


def test_summary_takes_the_most_severe_held_alert():
    limiter = RateLimiter(burst=1, per_minute=1.0, repeat_interval_s=0.0)
    assert limiter.offer(Alert(4, "a"), 0.0) == [Alert(4, "a")]
    assert limiter.offer(Alert(2, "b"), 1.0) == []
    assert limiter.offer(Alert(5, "c"), 2.0) == []
    assert limiter.release(30.0) == []  # half a token
    assert limiter.release(61.0) == [Alert(2, "FDI: 1 alerts held back; last: c")]


def test_immediate_repeat_is_suppressed_but_not_after_another_text():
    limiter = RateLimiter(burst=10, per_minute=60.0, repeat_interval_s=10.0)
    assert limiter.offer(Alert(4, "x"), 0.0)
    assert limiter.offer(Alert(4, "x"), 1.0) == []
    assert limiter.offer(Alert(5, "y"), 2.0)
    assert limiter.offer(Alert(4, "x"), 3.0)  # the state changed back: say so
    assert limiter.offer(Alert(4, "x"), 14.0)  # interval passed
    assert limiter.suppressed_repeats == 1


def test_screen_events_say_the_channel_is_left_out_and_back(fdi):
    policy = AlertPolicy(_quiet(), fdi)
    msgs = []
    for j, (kind, detail) in enumerate(
        [
            ("dropout", "no data for 10 steps"),
            ("restored", "data back"),
            ("stuck", "same value for 10 steps"),
            ("restored", "value moves again"),
        ]
    ):
        event = _event(kind, j, FaultClass.SENSOR, "h", 1.0, detail)
        msgs += policy.on_step(_result(j, events=[event]), j * 20.0)
    assert _texts(fdi, msgs) == [
        (4, "FDI: no data on h (altitude) - left out of the filters"),
        (6, "FDI: h (altitude) back (data back) - used again"),
        (4, "FDI: h (altitude) stuck at one value - left out of the filters"),
        (6, "FDI: h (altitude) back (value moves again) - used again"),
    ]


def test_a_missing_channel_alone_sends_no_text(fdi):
    # "channel absent" is the supervisor's decision (its dropout event), not the policy's
    policy = AlertPolicy(_quiet(), fdi)
    msgs = []
    for j in range(40):
        msgs += policy.on_step(_result(j, missing=["h"] if 3 <= j < 30 else []), j * 0.1)
    assert _texts(fdi, msgs) == []


def test_every_event_type_has_a_text():
    for kind in EventType:
        assert event_alert(_event(kind.value, 1, FaultClass.SENSOR, "h", detail="gap")).text


def test_config_section_is_validated_naming_key_and_value():
    cfg = section_to_dataclass(AlertsConfig, {"status_rate_hz": 5}, "outputs")
    assert cfg.status_rate_hz == 5.0
    with pytest.raises(ConfigError, match=r"outputs.status_rate_hz = 500"):
        section_to_dataclass(AlertsConfig, {"status_rate_hz": 500}, "outputs")
    with pytest.raises(ConfigError, match="unknown key"):
        section_to_dataclass(AlertsConfig, {"statustext_rate": 1}, "outputs")
    with pytest.raises(ConfigError, match="statustext_burst"):
        section_to_dataclass(AlertsConfig, {"statustext_burst": "many"}, "outputs")


def test_alert_lines_name_the_severity(fdi, capsys):
    policy = AlertPolicy(AlertsConfig(print_alerts=True), fdi)
    policy.on_step(_result(1, events=[_event("detected", detail="NQI 40.0 > 16.9")]), 0.0)
    (alert,) = policy.sent_alerts
    assert alert_line(alert) == "[WARNING] FDI: fault detected (NQI 40.0 > 16.9) - isolating"
    assert capsys.readouterr().out == ""  # the policy itself does no I/O


def test_state_change_sends_fdi_status_at_once(fdi):
    policy = AlertPolicy(_quiet(status_rate_hz=0.2), fdi)  # one every 5 s on the grid
    policy.on_step(_result(1), 0.0)
    assert not [m for m in policy.on_step(_result(2), 0.1) if m.get_type() == "FDI_STATUS"]
    ev = _event("detected", 3)
    out = policy.on_step(_result(3, Mode.ISOLATING, [ev], flt="rkf"), 0.2)
    (status,) = [m for m in out if m.get_type() == "FDI_STATUS"]
    assert status.state == fdi.FDI_STATE_ISOLATING and status.step == 3


def test_filter_restart_is_announced(fdi):
    policy = AlertPolicy(_quiet(), fdi)
    msgs = policy.on_step(_result(1), 0.0, restart="reboot")
    assert _texts(fdi, msgs) == [(5, "FDI: filter restarted after autopilot reboot")]
