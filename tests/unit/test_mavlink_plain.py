"""The plain decoder builds exactly pymavlink's message, or leaves the frame to pymavlink."""

from __future__ import annotations

import random
import struct

import pytest

from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.plain import PlainDecoder, plain_table
from fdi_service.mavlink.signing import Signing
from tests._shared import shared_dialect

_RANDOM = {
    "float": lambda r: struct.unpack("<f", struct.pack("<f", r.uniform(-1e3, 1e3)))[0],
    "double": lambda r: r.uniform(-1e6, 1e6),
}


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


def _value(ctype: str, rng: random.Random, zero: bool) -> float | int:
    if zero:
        return 0.0 if ctype in _RANDOM else 0
    if ctype in _RANDOM:
        return _RANDOM[ctype](rng)
    bits = int("".join(c for c in ctype if c.isdigit()))
    if ctype.startswith("u"):
        return rng.randrange(2**bits)
    return rng.randrange(-(2 ** (bits - 1)), 2 ** (bits - 1))


def _message(cls, rng: random.Random, zero_tail: bool):
    """An instance with random field values; with ``zero_tail`` the last wire fields are zero,
    so MAVLink 2 cuts them from the payload."""
    wire = cls.ordered_fieldnames
    zeros = set(wire[len(wire) // 2 :]) if zero_tail else set()
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    return cls(*(_value(types[n], rng, n in zeros) for n in cls.fieldnames))


def _same(a, b) -> None:
    assert type(a) is type(b)
    va, vb = dict(vars(a)), dict(vars(b))
    assert vars(va.pop("_header")) == vars(vb.pop("_header"))
    assert va == vb


def _frame(fdi, msg, mavlink1: bool = False, signing: Signing | None = None) -> bytearray:
    mav = fdi.MAVLink(None, srcSystem=7, srcComponent=3)
    mav.seq = 42
    if signing is not None:
        signing.apply(mav)
    return bytearray(msg.pack(mav, force_mavlink1=mavlink1))


@pytest.mark.parametrize("mavlink1", [False, True])
def test_every_plain_message_is_pymavlinks_own(fdi, mavlink1):
    rng = random.Random(0)
    mav = fdi.MAVLink(None)
    decoder = PlainDecoder(fdi)
    table = plain_table(fdi)
    assert {"ATTITUDE", "HIGHRES_IMU", "SERVO_OUTPUT_RAW", "HEARTBEAT"} <= {
        p.cls.msgname for p in table.values()
    }
    for msg_id, plain in table.items():
        if mavlink1 and msg_id > 255:
            continue
        for zero_tail in (False, True):
            frame = _frame(fdi, _message(plain.cls, rng, zero_tail), mavlink1)
            _same(decoder.decode(bytearray(frame)), mav.decode(bytearray(frame)))


def test_what_only_pymavlink_may_judge_is_left_to_it(fdi):
    decoder = PlainDecoder(fdi)
    attitude = fdi.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    good = _frame(fdi, attitude)
    bad_crc = bytearray(good)
    bad_crc[12] ^= 0x40
    signed = _frame(fdi, attitude, signing=Signing(bytes(32)))
    text = _frame(fdi, fdi.MAVLink_statustext_message(6, b"FDI: hello"))
    assert decoder.decode(bytearray(good)) is not None
    for frame in (bad_crc, signed, text):
        assert decoder.decode(frame) is None


def test_codec_with_signing_leaves_every_frame_to_pymavlink(fdi):
    key = Signing(bytes(range(32)), require=True)
    attitude = fdi.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    codec = Codec(fdi, signing=key)
    assert codec.feed(bytes(_frame(fdi, attitude))) == []  # unsigned: refused, as before
    assert codec.stats.unsigned_refused == 1
    (msg,) = codec.feed(bytes(_frame(fdi, attitude, signing=key)))
    assert msg.get_signed() and codec.stats.frames == 1


def test_whole_frame_datagrams_end_as_the_framing_loop_would(fdi, monkeypatch):
    """Datagram by datagram (good, corrupt, foreign, a gap in sequence, a string message), the
    shortcut for a datagram that is one good frame leaves the codec as the loop does."""
    ours = fdi.MAVLink(None, srcSystem=1, srcComponent=1)
    other = fdi.MAVLink(None, srcSystem=9, srcComponent=1)
    attitude = fdi.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    datagrams = []
    for k in range(12):
        mav = other if k == 4 else ours
        msg = fdi.MAVLink_statustext_message(6, b"FDI: x") if k == 7 else attitude
        frame = bytearray(msg.pack(mav))
        mav.seq = (mav.seq + (3 if k == 8 else 1)) % 256  # k = 8: two frames lost after it
        if k == 5:
            frame[-1] ^= 0x01  # bad CRC
        datagrams.append(bytes(frame))
    datagrams.insert(3, datagrams[2][:9])  # a cut frame: buffered, the next datagram joins it

    taken = []

    def run(shortcut: bool):
        codec = Codec(fdi, accept_ids=lambda system, component: system == 1)
        whole = codec._whole_frame
        monkeypatch.setattr(
            codec,
            "_whole_frame",
            lambda d: taken.append(whole(d)) or taken[-1] if shortcut else None,
        )
        msgs = [m for d in datagrams for m in codec.feed(d)]
        return msgs, codec.stats.as_dict(), codec.seq_lost_by, codec._resync_until

    fast, loop = run(True), run(False)
    assert sum(m is not None for m in taken) == 8  # our 9 good ATTITUDEs but the one after the cut
    assert fast[1]["bad_crc"] == fast[1]["foreign"] == 1
    assert fast[1]["seq_lost"] == 3  # the corrupt frame and the two never sent
    assert len(fast[0]) == len(loop[0]) >= 8
    for a, b in zip(fast[0], loop[0], strict=True):
        _same(a, b)
    assert fast[1:] == loop[1:]


def test_the_crc_is_pymavlinks_with_or_without_its_c_function(fdi):
    from types import SimpleNamespace

    from fdi_service.mavlink.plain import _crc_function

    data = bytes(range(256)) * 2
    slow = SimpleNamespace(x25crc=fdi._x25crc_slow)  # a pymavlink without fastcrc
    assert _crc_function(fdi)(data) == _crc_function(slow)(data) == fdi._x25crc_slow(data).crc
