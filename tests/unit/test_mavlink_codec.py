"""Sans-I/O codec: good frames survive garbage, bad CRCs, unknown ids and split reads."""

from __future__ import annotations

import random

import pytest

from fdi_service.mavlink import dialect
from fdi_service.mavlink.codec import Codec
from tests._shared import shared_dialect


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


def _autopilot_frames(fdi, count: int) -> list[bytes]:
    """``count`` ATTITUDE frames from an autopilot (sys 1, comp 1) with rolls 0, 0.01, ..."""
    ap = fdi.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for i in range(count):
        msg = fdi.MAVLink_attitude_message(i * 100, i / 100, 0.0, 0.0, 0.0, 0.0, 0.0)
        frames.append(bytes(msg.pack(ap)))
        ap.seq = (ap.seq + 1) % 256
    return frames


def _rolls(msgs) -> list[float]:
    return [round(m.roll, 4) for m in msgs if m.get_type() == "ATTITUDE"]


def test_clean_stream_decodes_every_frame(fdi):
    codec = Codec(fdi)
    frames = _autopilot_frames(fdi, 20)
    assert _rolls(codec.feed(b"".join(frames))) == [i / 100 for i in range(20)]
    assert codec.stats.frames == 20
    assert codec.stats.bad_crc == codec.stats.bad_bytes == codec.stats.seq_lost == 0


def test_frames_split_across_reads_are_reassembled(fdi):
    codec = Codec(fdi)
    stream = b"".join(_autopilot_frames(fdi, 10))
    got = []
    for i in range(0, len(stream), 7):
        got += codec.feed(stream[i : i + 7])
    assert _rolls(got) == [i / 100 for i in range(10)]


def test_garbage_between_frames_is_skipped_and_counted(fdi):
    codec = Codec(fdi)
    a, b = _autopilot_frames(fdi, 2)
    garbage = b"\x00\x11hello\xfd"  # ends in a false start marker
    got = codec.feed(a + garbage + b)
    assert _rolls(got) == [0.0, 0.01]
    assert codec.stats.bad_bytes >= len(garbage)


def test_bad_crc_frame_is_dropped_without_losing_its_neighbours(fdi):
    codec = Codec(fdi)
    a, b, c = _autopilot_frames(fdi, 3)
    corrupt = bytearray(b)
    corrupt[15] ^= 0xFF  # a payload byte: CRC no longer matches
    got = codec.feed(a + bytes(corrupt) + c)
    assert _rolls(got) == [0.0, 0.02]
    assert codec.stats.bad_crc == 1
    assert codec.stats.seq_lost == 1  # the receiver sees the gap the corrupt frame left


def test_corrupt_length_byte_does_not_swallow_the_next_frames(fdi):
    """pymavlink's own parser would take 255 bytes here and lose the frames after it."""
    codec = Codec(fdi)
    frames = _autopilot_frames(fdi, 6)
    corrupt = bytearray(frames[1])
    corrupt[1] = 255  # claims a 255-byte payload
    stream = frames[0] + bytes(corrupt) + b"".join(frames[2:])
    got = codec.feed(stream)
    assert _rolls(got) == [0.0, 0.02, 0.03, 0.04, 0.05]
    assert codec.stats.bad_frames == 1 and codec.stats.bad_crc == 0


def test_unknown_message_id_is_counted_and_skipped(fdi):
    codec = Codec(fdi)
    a, b = _autopilot_frames(fdi, 2)
    # a well-formed MAVLink 2 frame with id 60050, which no dialect of ours defines
    header = bytes([0xFD, 4, 0, 0, 7, 1, 1]) + (60050).to_bytes(3, "little")
    unknown = header + b"\x01\x02\x03\x04" + b"\x12\x34"
    got = codec.feed(a + unknown + b)
    assert _rolls(got) == [0.0, 0.01]
    assert codec.stats.unknown_ids == 1
    assert codec.stats.unknown_by_id == {60050: 1}


def test_junk_that_looks_like_an_unknown_id_does_not_swallow_the_next_frame(fdi):
    """An unknown id has no CRC extra: only a frame boundary after it makes it credible."""
    codec = Codec(fdi)
    a, b = _autopilot_frames(fdi, 2)
    junk = bytes([0xFD, 40, 0, 0, 9, 1, 1, 0x77, 0x77, 0x77]) + b"\x00" * 3  # claims 52 bytes
    got = codec.feed(a + junk + b + bytes(60))
    assert _rolls(got) == [0.0, 0.01]
    assert codec.stats.unknown_ids == 0


def test_random_corruption_never_raises_and_keeps_untouched_frames(fdi):
    rng = random.Random(7)
    frames = _autopilot_frames(fdi, 200)
    damaged = set(rng.sample(range(200), 40))
    stream = bytearray()
    for i, frame in enumerate(frames):
        frame = bytearray(frame)
        if i in damaged:
            frame[rng.randrange(1, len(frame))] ^= 1 << rng.randrange(8)
        stream += frame
        if rng.random() < 0.2:
            stream += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30)))
    codec = Codec(fdi)
    got = []
    for i in range(0, len(stream), 61):  # and in odd-sized reads
        got += codec.feed(bytes(stream[i : i + 61]))
    rolls = set(_rolls(got))
    intact = {round(i / 100, 4) for i in range(200) if i not in damaged}
    assert intact <= rolls
    assert codec.stats.bad_crc + codec.stats.bad_frames >= 1
    assert codec.stats.frames >= len(intact)


def test_mavlink1_frames_decode(fdi):
    ap = fdi.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = fdi.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3).pack(ap, force_mavlink1=True)
    assert frame[0] == 0xFE
    (msg,) = Codec(fdi).feed(bytes(frame))
    assert msg.get_type() == "HEARTBEAT" and msg.type == 1


def test_encode_uses_our_ids_and_advancing_sequence(fdi):
    codec = Codec(fdi, system_id=1, component_id=191)
    hb = fdi.MAVLink_heartbeat_message(
        fdi.MAV_TYPE_ONBOARD_CONTROLLER, fdi.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
    )
    data = b"".join(codec.encode(hb) for _ in range(300))
    got = Codec(fdi).feed(data)
    assert len(got) == 300
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in got} == {(1, 191)}
    assert [m.get_seq() for m in got[:3]] == [0, 1, 2]
    assert got[256].get_seq() == 0  # wraps at 256
    assert codec.stats.frames_out == 300


def test_ids_out_of_range_are_refused(fdi):
    with pytest.raises(ValueError, match=r"1\.\.255"):
        Codec(fdi, system_id=0)


@pytest.mark.parametrize("whole_datagrams", [False, True])
def test_frames_of_other_ids_never_leave_the_codec(fdi, whole_datagrams):
    """accept_ids decides whose frames are handed on, in a stream of frames as for a datagram
    that is one frame: the others are counted as foreign, their sequence still followed."""
    ours = _autopilot_frames(fdi, 6)
    other = fdi.MAVLink(None, srcSystem=7, srcComponent=1)
    stranger = bytes(fdi.MAVLink_attitude_message(0, 9.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(other))
    stream = [*ours[:3], stranger, *ours[3:]]
    codec = Codec(fdi, accept_ids=lambda system, component: system == 1)
    if whole_datagrams:
        msgs = [m for frame in stream for m in codec.feed(frame)]
    else:
        msgs = codec.feed(b"".join(stream))
    assert _rolls(msgs) == [i / 100 for i in range(6)]
    assert codec.stats.foreign == 1
    assert codec.stats.seq_lost == 0
    assert set(codec._last_seq) == ({(1, 1), (7, 1)} if not whole_datagrams else {(1, 1)})


@pytest.mark.parametrize("whole_datagrams", [False, True])
def test_frames_nobody_reads_are_checked_and_counted_but_not_built(fdi, whole_datagrams):
    """build_only: a good frame of another id is counted (frames, unbuilt) and its sequence
    followed, but never handed on; a corrupt one is still corrupt, a stranger's still foreign."""
    ap = fdi.MAVLink(None, srcSystem=1, srcComponent=1)
    stream = []
    for i in range(6):  # ATTITUDE and HIGHRES_IMU in turn, one sequence
        msg = (
            fdi.MAVLink_attitude_message(i * 100, i / 100, 0.0, 0.0, 0.0, 0.0, 0.0)
            if i % 2 == 0
            else fdi.MAVLink_highres_imu_message(i * 100_000, *[0.0] * 13, 0)
        )
        stream.append(bytes(msg.pack(ap)))
        ap.seq += 1
    ap.seq += 1  # one frame lost upstream: the gap lies behind an unbuilt frame
    stream.append(bytes(fdi.MAVLink_attitude_message(700, 0.07, 0, 0, 0, 0, 0).pack(ap)))
    corrupt = bytearray(stream[1])
    corrupt[-1] ^= 0xFF  # a HIGHRES_IMU with a bad CRC
    other = fdi.MAVLink(None, srcSystem=7, srcComponent=1)
    stranger = bytes(fdi.MAVLink_highres_imu_message(0, *[0.0] * 13, 0).pack(other))
    stream += [bytes(corrupt), stranger]
    codec = Codec(fdi, accept_ids=lambda system, component: system == 1)
    codec.build_only(dialect.wanted_ids(fdi, {"ATTITUDE"}))
    if whole_datagrams:
        msgs = [m for frame in stream for m in codec.feed(frame)]
    else:
        msgs = codec.feed(b"".join(stream))
    assert _rolls(msgs) == [0.0, 0.02, 0.04, 0.07]
    assert {m.get_type() for m in msgs} == {"ATTITUDE"}
    assert codec.stats.unbuilt == 3
    assert codec.stats.seq_lost == 1  # the gap after the last HIGHRES_IMU, not more
    assert codec.stats.bad_crc == 1
    assert codec.stats.foreign == 1
    assert codec.stats.frames == 4 + 3 + (1 if not whole_datagrams else 0)  # + the stranger's
    codec.build_only(None)  # everything again
    assert [m.get_type() for m in codec.feed(stream[1])] == ["HIGHRES_IMU"]
