"""The live benchmark's second peer counts the frames a compiled ingest would accept."""

from __future__ import annotations

import numpy as np

from fdi_service.evaluation.bench_live import _good_frames
from fdi_service.ingest.layouts import crc_extra_table, dialect_layouts
from fdi_service.mavlink import dialect
from fdi_service.mavlink.codec import Codec


def test_good_frames_checks_each_frames_crc():
    module = dialect.load()
    crc_extra = crc_extra_table(dialect_layouts(module))
    codec = Codec(module, 1, 1)
    frames = [
        codec.encode(module.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        for k in range(5)
    ]
    burst = bytearray(b"".join(frames))
    assert _good_frames(np.frombuffer(bytes(burst), np.uint8), crc_extra) == 5
    burst[len(frames[0]) + 12] ^= 0xFF  # a payload byte of the second frame
    assert _good_frames(np.frombuffer(bytes(burst), np.uint8), crc_extra) == 4
    cut = bytes(burst)[: len(burst) - 3]  # the last frame incomplete: not counted
    assert _good_frames(np.frombuffer(cut, np.uint8), crc_extra) == 3
