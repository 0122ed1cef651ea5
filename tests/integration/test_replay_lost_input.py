"""Lost servo samples on a simulated flight are unknown input, not faults.

Holding the last servo sample as if it were known turns a lost sample into a false "sensor p"
(or q); an error for the held input taken from the variance of its past changes is too small
where the command steps (the excitation's doublet edges). These flights lose samples both at
random and on those edges.
"""

from __future__ import annotations

import random
from functools import partial

import numpy as np
import pytest
from _replay_support import make_sim_log, record_msg_id, records, replay

from fdi_service.mavlink import dialect

SERVO_OUTPUT_RAW = 36


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lost")
    run = partial(make_sim_log, folder, duration=60.0)
    made = {"clean": run("clean"), "qbias": run("qbias", "--fault", "bias:q:0.05@30-45")}
    return folder, {name: tlog for name, (tlog, _) in made.items()}


def _drop_servo(folder, tlog, rate, seed):
    data = tlog.read_bytes()
    rng = random.Random(seed)
    kept = [
        data[offset : offset + length]
        for offset, length in records(data)
        if record_msg_id(data, offset) != SERVO_OUTPUT_RAW or rng.random() >= rate
    ]
    path = folder / f"{tlog.stem}-lost{seed}.tlog"
    path.write_bytes(b"".join(kept))
    return path


def _drop_servo_edges(folder, tlog, share):
    """Without the SERVO_OUTPUT_RAW frames whose PWM stepped most (``share`` of them)."""
    data = tlog.read_bytes()
    mav = dialect.load().MAVLink(None)
    servo = [(o, n) for o, n in records(data) if record_msg_id(data, o) == SERVO_OUTPUT_RAW]
    pwm = []
    for offset, length in servo:
        msg = mav.decode(bytearray(data[offset + 8 : offset + length]))
        pwm.append([msg.servo1_raw, msg.servo2_raw, msg.servo3_raw])
    step = np.r_[0.0, np.abs(np.diff(np.asarray(pwm, dtype=float), axis=0)).max(axis=1)]
    edges = {servo[i][0] for i in np.flatnonzero(step > np.quantile(step, 1.0 - share))}
    path = folder / f"{tlog.stem}-edges.tlog"
    path.write_bytes(b"".join(data[o : o + n] for o, n in records(data) if o not in edges))
    return path, len(edges)


def test_servo_frames_lost_where_the_command_steps_raise_no_alarm(logs):
    folder, tlogs = logs
    path, lost = _drop_servo_edges(folder, tlogs["clean"], 0.02)
    report, steps = replay(path)
    assert lost >= 10 and report["events"] == []
    assert sum(1 for s in steps if s.step.inputs_unknown) >= lost


@pytest.mark.parametrize("seed", range(3))
def test_five_percent_of_servo_frames_lost_raise_no_alarm(logs, seed):
    folder, tlogs = logs
    report, steps = replay(_drop_servo(folder, tlogs["clean"], 0.05, seed))
    assert report["events"] == []
    assert report["stats"]["rejected_steps"] == 0
    held = sum(1 for s in steps if s.step.inputs_unknown)
    assert held >= 0.02 * len(steps)  # the losses reached the supervisor as unknown input


@pytest.mark.parametrize("seed", range(2))
def test_the_q_fault_is_found_with_servo_frames_lost(logs, seed):
    folder, tlogs = logs
    report, _ = replay(_drop_servo(folder, tlogs["qbias"], 0.05, seed))
    kinds = [(e["type"], e["fault_class"], e["channel"]) for e in report["events"]]
    assert ("isolated", "sensor", "q") in kinds
    assert all(300 <= e["step"] <= 500 for e in report["events"])
