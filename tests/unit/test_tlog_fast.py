"""The compiled .tlog scan and columns on crafted bytes, beside TlogReader (the reference)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from fdi_service.ingest.layouts import dialect_layouts
from fdi_service.ingest.tlog import TlogReader
from fdi_service.ingest.tlog_fast import read_frames
from fdi_service.ingest.tlog_scan import x25
from fdi_service.mavlink import dialect

ATTITUDE, SERVO, HEARTBEAT = 30, 36, 0


@pytest.fixture(scope="module")
def module():
    return dialect.load()


def _mav(module, v1: bool = False, system: int = 1, component: int = 1):
    mav = module.MAVLink(None, srcSystem=system, srcComponent=component)
    if v1:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
    return mav


def record(time_us: int, frame: bytes) -> bytes:
    return struct.pack(">Q", time_us) + frame


def attitude(module, t_ms: int, roll: float, **kw) -> bytes:
    msg = module.MAVLink_attitude_message(t_ms, roll, -0.25, 0.5, 0.01, 0.02, 0.03)
    return msg.pack(_mav(module, **kw))


def heartbeat(module) -> bytes:
    return module.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3).pack(_mav(module))


def servo(module, t_us: int, pwm1: int, **kw) -> bytes:
    values = [pwm1, 1500, 1200] + [0] * 13  # zero trailing extensions: truncated on the wire
    return module.MAVLink_servo_output_raw_message(t_us, 0, *values).pack(_mav(module, **kw))


def both(module, data: bytes, wanted=(ATTITUDE, SERVO)):
    reader = TlogReader(data, _mav(module), wanted)
    messages = list(reader)
    return messages, reader.stats.as_dict(), read_frames(data, module, wanted)


def test_x25_matches_the_mavlink_check_value():
    # "123456789" under CRC-16/MCRF4XX (MAVLink's X.25) is 0x6F91; the extra byte is appended
    data = np.frombuffer(b"12345678", dtype=np.uint8)
    assert x25(data, 0, 8, ord("9")) == 0x6F91


def test_layouts_agree_with_pymavlink_sizes_and_crc_extra(module):
    layouts = dialect_layouts(module)
    assert set(layouts) == set(module.mavlink_map)
    for msg_id, cls in module.mavlink_map.items():
        assert layouts[msg_id].size == cls.unpacker.size
        assert layouts[msg_id].crc_extra == cls.crc_extra


def test_v1_and_v2_frames_decode_with_their_values_and_ids(module):
    data = record(1_000_000, attitude(module, 10, 0.5, v1=True))
    data += record(1_100_000, heartbeat(module))
    data += record(1_200_000, attitude(module, 20, -0.5, system=7, component=9))
    messages, stats, frames = both(module, data)
    assert stats == frames.stats
    assert stats["decoded"] == 2 and stats["skipped"] == 1
    rows = frames.tables[ATTITUDE]
    assert rows["time_boot_ms"].tolist() == [10, 20]
    assert rows["roll"].tolist() == [0.5, -0.5]
    assert frames.src_system.tolist() == [1, 7] and frames.src_component.tolist() == [1, 9]
    assert frames.stamps_s.tolist() == [t for t, _ in messages] == [1.0, 1.2]


def test_truncated_v2_payload_reads_as_zeros(module):
    frame = servo(module, 5_000, 1400)
    full = module.MAVLink_servo_output_raw_message.unpacker.size
    assert frame[1] < full  # pymavlink cut the zero extensions off
    _, stats, frames = both(module, record(2_000_000, frame))
    row = frames.tables[SERVO][0]
    assert stats == frames.stats and stats["decoded"] == 1
    assert (row["servo1_raw"], row["servo2_raw"], row["servo3_raw"]) == (1400, 1500, 1200)
    assert row["servo16_raw"] == 0 and row["port"] == 0


def test_a_bad_crc_is_counted_and_the_next_record_found(module):
    bad = bytearray(attitude(module, 10, 0.5))
    bad[12] ^= 0xFF  # a payload byte: the CRC no longer matches
    data = record(1_000_000, bytes(bad)) + record(1_100_000, attitude(module, 20, 0.1))
    _, stats, frames = both(module, data)
    assert stats == frames.stats
    assert stats["bad_crc"] == 1 and stats["decoded"] == 1 and stats["bad_bytes"] > 0
    assert frames.tables[ATTITUDE]["time_boot_ms"].tolist() == [20]


def test_a_frame_cut_by_the_end_of_the_file_is_truncated(module):
    data = record(1_000_000, attitude(module, 10, 0.5))
    data += record(1_100_000, attitude(module, 20, 0.1))[:-7]
    _, stats, frames = both(module, data)
    assert stats == frames.stats
    assert stats["decoded"] == 1 and stats["truncated_bytes"] > 0 and stats["bad_bytes"] == 0


def test_junk_between_records_is_counted(module):
    data = record(1_000_000, attitude(module, 10, 0.5))
    data += b"\xfd\x09junk" * 3
    data += record(1_100_000, attitude(module, 20, 0.1))
    _, stats, frames = both(module, data)
    assert stats == frames.stats
    assert stats["decoded"] == 2 and stats["bad_bytes"] == 18 and stats["resyncs"] == 1


def test_a_corrupt_stamp_keeps_its_frame(module):
    data = record(1_000_000, attitude(module, 10, 0.5))
    data += record(2**63 + 5, attitude(module, 20, 0.1))  # years away, above int64
    data += record(1_200_000, attitude(module, 30, 0.2))
    messages, stats, frames = both(module, data)
    assert stats == frames.stats
    assert stats["decoded"] == 3 and stats["bad_stamps"] == 1 and stats["bad_bytes"] == 0
    assert frames.stamps_s.tolist() == [t for t, _ in messages]


def test_signed_v2_frames_are_read_as_the_reference_reads_a_log(module):
    mav = _mav(module)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    frame = module.MAVLink_attitude_message(40, 0.3, 0, 0, 0, 0, 0).pack(mav)
    assert frame[2] & 1  # signed: 13 more bytes after the CRC
    data = record(1_000_000, frame) + record(1_100_000, attitude(module, 50, 0.1))
    _, stats, frames = both(module, data)
    assert stats == frames.stats and stats["decoded"] == 2
    assert frames.tables[ATTITUDE]["roll"].tolist() == pytest.approx([0.3, 0.1])


def test_an_empty_buffer(module):
    frames = read_frames(b"", module, [ATTITUDE])
    assert len(frames) == 0 and frames.stats["frames"] == 0


def _mixed_log(module, n: int = 600) -> bytes:
    """v1 and v2 frames of wanted and skipped ids, 10 ms apart."""
    out = bytearray()
    for i in range(n):
        kind = i % 4
        if kind == 0:
            frame = attitude(module, 10 * i, 0.001 * i, v1=True)
        elif kind == 1:
            frame = heartbeat(module)
        elif kind == 2:
            frame = servo(module, 10_000 * i, 1000 + i % 900)
        else:
            frame = attitude(module, 10 * i, -0.001 * i)
        out += record(1_000_000 + 10_000 * i, frame)
    return bytes(out)


@pytest.mark.parametrize("seed", range(12))
def test_randomly_damaged_logs_read_as_the_reference_reads_them(module, seed):
    rng = np.random.default_rng(seed)
    data = np.frombuffer(_mixed_log(module), dtype=np.uint8).copy()
    where = rng.integers(0, data.size, 25)
    if seed % 3 == 0:
        data[where] ^= (1 << rng.integers(0, 8, where.size)).astype(np.uint8)
    elif seed % 3 == 1:
        data[where] = rng.integers(0, 256, where.size)
    else:
        data = np.insert(np.delete(data, where[:10]), where[10:], rng.integers(0, 256, 15))
    damaged = data[: data.size - int(rng.integers(0, 40))].tobytes()
    messages, stats, frames = both(module, damaged)
    assert stats == frames.stats
    assert stats["bad_bytes"] + stats["truncated_bytes"] + stats["bad_stamps"] > 0
    assert frames.ids.tolist() == [m.get_msgId() for _, m in messages]
    assert frames.stamps_s.tolist() == [t for t, _ in messages]
    for (_, msg), msg_id, row in zip(messages, frames.ids, frames.rows, strict=True):
        values = frames.tables[int(msg_id)][row]
        names = ("time_boot_ms", "roll") if msg_id == ATTITUDE else ("time_usec", "servo1_raw")
        assert [getattr(msg, name) for name in names] == [values[name] for name in names]
