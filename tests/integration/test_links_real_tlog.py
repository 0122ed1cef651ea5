"""Real third-party tlogs streamed through the codec as if a serial link delivered the bytes
(the 8-byte tlog stamps between frames play the part of line noise)."""

from __future__ import annotations

import collections
import os
from pathlib import Path

import pytest

from fdi_service.mavlink.codec import Codec
from tests._shared import shared_dialect

REAL = Path(
    os.environ.get("FDI_REAL_DATA")
    or Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
)
LOGS = ["alfa_carbonZ_engine_failure.tlog", "uavlogviewer_vtol.tlog"]


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


def _reference(path: Path) -> collections.Counter:
    """Frames pymavlink's own tlog reader decodes (it knows where each frame starts)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    frames: collections.Counter = collections.Counter()
    while (msg := log.recv_match(blocking=False)) is not None:
        if msg.get_type() != "BAD_DATA":
            frames[bytes(msg.get_msgbuf())] += 1
    return frames


@pytest.mark.parametrize("name", LOGS)
def test_codec_finds_every_frame_of_a_real_log_in_a_raw_byte_stream(fdi, name):
    path = REAL / name
    if not path.exists():
        pytest.skip(f"{path} not available")
    data = path.read_bytes()
    codec = Codec(fdi)
    msgs = []
    for i in range(0, len(data), 509):  # odd read sizes, frames split across reads
        msgs += codec.feed(data[i : i + 509])
    ours = collections.Counter(bytes(m.get_msgbuf()) for m in msgs)
    reference = _reference(path)
    assert not reference - ours  # nothing pymavlink decodes is lost
    assert codec.stats.bad_bytes >= 8 * sum(reference.values())  # the stamps were skipped
    # anything extra is a real frame (valid CRC) that the reference reader skipped, and rare
    extra = ours - reference
    assert sum(extra.values()) <= sum(reference.values()) // 1000
    for frame in extra:
        assert Codec(fdi).feed(frame)[0].get_msgbuf() == frame
