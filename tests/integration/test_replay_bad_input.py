"""Bad input in real .tlog files: the replay keeps running, counts it, and keeps every good sample.

Each test damages a clean simulator log in one way and compares the replay step by step with
the replay of the clean log.
"""

from __future__ import annotations

import math
import os
import random
import struct

import numpy as np
import pytest
from _replay_support import make_sim_log, record_msg_id, records, replay, tlog_bytes, z_by_index

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

ATTITUDE = 30


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clean")
    tlog, _ = make_sim_log(folder, "clean", duration=30.0)
    data = tlog.read_bytes()
    report, steps = replay(tlog)
    return data, report, steps


def write(tmp_path, data, name="damaged.tlog"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def assert_same_samples(steps, clean_steps, except_at=()):
    got, ref = z_by_index(steps), z_by_index(clean_steps)
    assert set(got) == set(ref)
    for t, z in ref.items():
        if t in except_at:
            continue
        np.testing.assert_array_equal(got[t], z, err_msg=f"step at {t} s changed")


def test_corrupt_bytes_between_records_are_skipped_and_counted(tmp_path, clean):
    data, clean_report, clean_steps = clean
    rng = random.Random(1)
    recs = records(data)
    cut_points = sorted(rng.sample(range(1, len(recs)), 5))
    out, last = bytearray(), 0
    garbage_total = 0
    for i in cut_points:
        offset = recs[i][0]
        out += data[last:offset]
        garbage = bytes(rng.randrange(256) for _ in range(37))
        garbage = garbage.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")  # no false starts
        out += garbage
        garbage_total += len(garbage)
        last = offset
    out += data[last:]
    report, steps = replay(write(tmp_path, bytes(out)))
    reader = report["stats"]["reader"]
    assert reader["bad_bytes"] == garbage_total and reader["resyncs"] == 5
    assert report["stats"]["frames"] == clean_report["stats"]["frames"]
    assert_same_samples(steps, clean_steps)


def test_a_frame_with_a_bad_crc_is_dropped_alone(tmp_path, clean):
    data, clean_report, clean_steps = clean
    recs = [r for r in records(data) if record_msg_id(data, r[0]) == ATTITUDE]
    offset, length = recs[100]
    damaged = bytearray(data)
    damaged[offset + length - 5] ^= 0x55  # a payload byte: the CRC no longer matches
    report, steps = replay(write(tmp_path, bytes(damaged)))
    stats = report["stats"]
    assert stats["bad_frames"] == 1 and stats["reader"]["bad_crc"] == 1
    assert stats["frames"] == clean_report["stats"]["frames"] - 1
    ts = struct.unpack(">Q", data[offset : offset + 8])[0] * 1e-6
    hit = [s for s in steps if abs(s.time_s - ts) < 0.05]
    assert len(hit) == 1 and "theta" in hit[0].missing and "phi" in hit[0].missing
    assert_same_samples(steps, clean_steps, except_at={round(hit[0].boot_time_s, 3)})


def test_unknown_message_ids_are_stepped_over(tmp_path, clean):
    data, clean_report, clean_steps = clean
    recs = records(data)
    # a well-formed MAVLink 2 frame of an id no dialect we use knows (60050, private block)
    payload = b"\x01\x02\x03\x04"
    header = bytes([0xFD, len(payload), 0, 0, 0, 1, 1]) + (60050).to_bytes(3, "little")
    frame = header + payload + b"\x00\x00"
    out, last = bytearray(), 0
    for offset, _ in recs[50:60]:
        out += data[last:offset] + data[offset : offset + 8] + frame
        last = offset
    out += data[last:]
    report, steps = replay(write(tmp_path, bytes(out)))
    stats = report["stats"]
    assert stats["frames"] == clean_report["stats"]["frames"] + 10
    assert stats["reader"]["bad_bytes"] == 0 and stats["bad_frames"] == 0
    assert_same_samples(steps, clean_steps)


def test_a_truncated_log_replays_up_to_the_cut(tmp_path, clean):
    data, _, clean_steps = clean
    recs = records(data)
    offset, length = recs[len(recs) // 2]
    cut = data[: offset + length // 2]
    report, steps = replay(write(tmp_path, cut))
    stats = report["stats"]
    assert stats["reader"]["truncated_bytes"] == length // 2
    ref = z_by_index(clean_steps)
    got = z_by_index(steps)
    assert len(got) > 100
    for t in sorted(got)[:-1]:  # the last step may lack what was cut off
        np.testing.assert_array_equal(got[t], ref[t])


def test_an_empty_or_garbage_file_gives_an_empty_report(tmp_path):
    for name, data in (("empty.tlog", b""), ("noise.tlog", bytes(range(256)) * 40)):
        report, steps = replay(write(tmp_path, data, name))
        assert steps == [] and report["stats"]["steps"] == 0


def _attitudes(times_ms, pitch=lambda i: 0.05):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = []
    for i, t_ms in enumerate(times_ms):
        msgs.append(
            (100.0 + i * 0.1, mavlink.MAVLink_attitude_message(t_ms, 0.01, pitch(i), 0, 0, 0, 0))
        )
    return msgs, mav


def test_nan_and_out_of_range_fields_cost_only_that_field(tmp_path):
    def pitch(i):
        return math.nan if i in (5, 6) else (9.0 if i == 8 else 0.05)

    msgs, mav = _attitudes([1000 + 100 * i for i in range(20)], pitch)
    report, steps = replay(write(tmp_path, tlog_bytes(msgs, mav)))
    refused = report["stats"]["refused"]
    assert refused == {"non_finite:ATTITUDE.pitch": 2, "out_of_range:ATTITUDE.pitch": 1}
    assert len(steps) == 20
    for i, s in enumerate(steps):
        assert math.isnan(s.measurement[3]) == (i in (5, 6, 8))
        assert s.measurement[8] == pytest.approx(0.01)  # roll of the same messages kept


def test_duplicate_and_out_of_order_records(tmp_path):
    times = [1000 + 100 * i for i in range(20)]
    msgs, mav = _attitudes(times)
    msgs = [*msgs[:10], msgs[9], *msgs[10:]]  # the same record twice
    msgs = [*msgs[:15], msgs[16], msgs[15], *msgs[17:]]  # two records swapped
    report, steps = replay(write(tmp_path, tlog_bytes(msgs, mav)))
    stats = report["stats"]
    assert stats["duplicates"] == 1
    assert stats["out_of_order"] == 1 and stats["late"] == 1
    assert len(steps) == 20  # one step lost its only sample (it arrived after its step closed)
    assert sum("theta" in s.missing for s in steps) == 1


def test_a_stream_that_stops_and_restarts_after_a_reboot(tmp_path, clean):
    data, clean_report, clean_steps = clean
    twice = data + bytes(
        # the second flight: same bytes, log time 1000 s later, autopilot time from boot again
        b"".join(
            struct.pack(">Q", struct.unpack(">Q", data[o : o + 8])[0] + 1_000_000_000)
            + data[o + 8 : o + n]
            for o, n in records(data)
        )
    )
    report, steps = replay(write(tmp_path, twice))
    stats = report["stats"]
    assert stats["reboots"] == 1 and stats["restarts"] == 1
    assert stats["steps"] == 2 * clean_report["stats"]["steps"]
    n = len(clean_steps)
    assert steps[n].restart == "reboot" and steps[n].step.step == 0
    for a, b in zip(steps[n:], clean_steps, strict=True):
        np.testing.assert_array_equal(a.measurement, b.measurement)
        assert a.step.nqi == pytest.approx(b.step.nqi)  # the filter restarted from scratch
