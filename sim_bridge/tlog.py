"""The .tlog format: per frame, an 8-byte big-endian UNIX time in microseconds, then the frame.

This is what MAVProxy writes and pymavlink's mavlogdump.py reads. :func:`read_tlog` is a small
reader for tests and tools (it splits records by the MAVLink frame length, so it needs no
memory map and keeps each record's stamp).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any, BinaryIO

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends frames with their stamp (``epoch_s`` + simulated time)."""

    def __init__(self, stream: BinaryIO, epoch_s: float):
        self.f = stream
        self.epoch_us = round(epoch_s * 1e6)

    def write(self, time_s: float, frame: bytes) -> None:
        self.f.write(_STAMP.pack(self.epoch_us + round(time_s * 1e6)) + frame)

    def close(self) -> None:
        self.f.close()


def _frame_length(data: bytes, pos: int) -> int:
    stx = data[pos]
    if stx == 0xFD:  # MAVLink 2: 10 header + payload + 2 crc (+ 13 signature)
        return 12 + data[pos + 1] + (13 if data[pos + 2] & 0x01 else 0)
    if stx == 0xFE:  # MAVLink 1: 6 header + payload + 2 crc
        return 8 + data[pos + 1]
    raise ValueError(f"tlog: no MAVLink start byte at offset {pos} (0x{stx:02x})")


def iter_tlog(data: bytes, dialect: ModuleType) -> Iterator[tuple[float, Any]]:
    """(stamp in UNIX seconds, decoded message) for each record of a tlog's bytes."""
    mav = dialect.MAVLink(None)
    pos = 0
    while pos < len(data):
        (stamp,) = _STAMP.unpack_from(data, pos)
        pos += 8
        n = _frame_length(data, pos)
        yield stamp / 1e6, mav.decode(bytearray(data[pos : pos + n]))
        pos += n


def read_tlog(path: str | Path, dialect: ModuleType) -> list[tuple[float, Any]]:
    return list(iter_tlog(Path(path).read_bytes(), dialect))
