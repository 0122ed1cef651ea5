"""Re-packing one frame with a changed field: MAVLink 2 truncation, MAVLink 1 length, CRC."""

from __future__ import annotations

import pytest

from fdi_service.evaluation.log_faults import LogFaultError, repack
from fdi_service.mavlink import dialect

MODULE = dialect.load()


def _frame(zgyro: int, v1: bool = False, signed: bool = False) -> bytes:
    """A SCALED_IMU2 frame whose payload ends at zgyro (mag and temperature 0)."""
    sender = MODULE.MAVLink(None, 7, 9)
    sender.seq = 41
    if signed:
        sender.signing.secret_key = bytes(32)
        sender.signing.link_id = 0
        sender.signing.timestamp = 1
        sender.signing.sign_outgoing = True
    msg = MODULE.MAVLink_scaled_imu2_message(1234, 1, 2, -980, 10, 20, zgyro, 0, 0, 0, 0)
    return bytes(msg.pack(sender, force_mavlink1=v1))


def _decode(frame: bytes):
    return MODULE.MAVLink(None).decode(bytearray(frame))  # raises on a bad CRC


def test_a_truncated_mavlink2_payload_grows_and_shrinks_with_its_last_nonzero_byte():
    cls = MODULE.MAVLink_scaled_imu2_message
    short = _frame(zgyro=0)
    assert short[1] < cls.unpacker.size - 8  # the sender cut the zero tail
    grown = repack(short, cls, {"zgyro": 55.0})
    assert grown[1] == short[1] + 2
    msg = _decode(grown)
    assert (msg.zgyro, msg.ygyro, msg.get_seq(), msg.get_srcSystem()) == (55, 20, 41, 7)
    assert grown[2:10] == short[2:10]  # flags, seq, ids, message id kept
    back = repack(grown, cls, {"zgyro": 0.0})
    assert back == short


def test_mavlink1_keeps_its_length_and_integers_saturate():
    cls = MODULE.MAVLink_scaled_imu2_message
    frame = _frame(zgyro=30, v1=True)
    new = repack(frame, cls, {"zgyro": 1e9})
    assert len(new) == len(frame) and new[:6] == frame[:6]
    assert _decode(new).zgyro == 32767
    changed = [i for i, (a, b) in enumerate(zip(frame, new, strict=True)) if a != b]
    assert set(changed) <= {6 + 4 + 2 * 5, 6 + 4 + 2 * 5 + 1, len(frame) - 2, len(frame) - 1}


def test_a_signed_frame_is_refused():
    with pytest.raises(LogFaultError, match="signed"):
        repack(_frame(zgyro=3, signed=True), MODULE.MAVLink_scaled_imu2_message, {"zgyro": 0.0})
