"""A compiled scan over .tlog bytes: where the wanted, valid frames are, and what was corrupt.

The same record boundaries, resynchronisation and counts as :class:`~fdi_service.ingest.tlog.
TlogReader` (the reference, decoding with pymavlink), taken in one numba loop: a frame is
"decoded" here when pymavlink's ``MAVLink.decode`` would accept it (a known id whose X.25 CRC
with CRC_EXTRA matches; an unknown id has no CRC to check), without building the message. The
payloads are read afterwards from the positions this scan hands back.

Stamps are unsigned 64-bit as in the file, so a corrupt one far in the future compares exactly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# isort: off
import fdi_service.estimation.kernels  # noqa: F401 -- sets numba's cache dir before numba loads
from numba import njit

# isort: on

STX_V1 = 0xFE
STX_V2 = 0xFD
_DAY_US = np.uint64(86_400_000_000)
_REANCHOR_RUN = 5  # as TlogReader: consecutive agreeing stamps overrule the reference stamp
_MAX_RECORD = 8 + 280  # a stamp and the longest frame (a tail longer than this is no record)

# frame status, as pymavlink's decode would end
OK, UNKNOWN, BAD_CRC = 0, 1, 2

# indices of the counters array (names of TlogStats)
STAT_NAMES = (
    "frames",
    "decoded",
    "skipped",
    "bad_crc",
    "bad_frames",
    "unknown_ids",
    "bad_bytes",
    "resyncs",
    "truncated_bytes",
    "bad_stamps",
    "reanchors",
)
(
    FRAMES,
    DECODED,
    SKIPPED,
    BAD_CRC_COUNT,
    BAD_FRAMES,
    UNKNOWN_IDS,
    BAD_BYTES,
    RESYNCS,
    TRUNCATED,
    BAD_STAMPS,
    REANCHORS,
) = range(len(STAT_NAMES))


# True and False as numpy scalars: a Python literal handed to a kernel is typed as that literal
# value, and each such type compiles the kernel (and those it calls) once more
_TRUE, _FALSE = np.bool_(True), np.bool_(False)


@njit(cache=True)
def _stamp(buf: np.ndarray, pos: int) -> np.uint64:
    value = np.uint64(0)
    for i in range(8):
        value = (value << np.uint64(8)) | np.uint64(buf[pos + i])
    return value


@njit(cache=True)
def _plausible(ts: np.uint64, ref: np.uint64, has_ref: bool) -> bool:
    # log stamps move forward in small steps; a day either way means misalignment
    if not has_ref:
        return True
    gap = ts - ref if ts >= ref else ref - ts
    return gap < _DAY_US


@njit(cache=True)
def frame_info(buf: np.ndarray, pos: int, n: int) -> tuple[int, int]:
    """(frame length, message id) of a frame starting at ``pos``; length -1 if none starts."""
    if pos + 3 > n:
        return -1, 0
    stx = buf[pos]
    if stx == STX_V2:
        if pos + 10 > n:
            return -1, 0
        incompat = np.int64(buf[pos + 2])
        if incompat & ~np.int64(1):
            return -1, 0
        length = 12 + np.int64(buf[pos + 1]) + (13 if incompat & 1 else 0)
        msg_id = np.int64(buf[pos + 7]) | (np.int64(buf[pos + 8]) << 8)
        return length, msg_id | (np.int64(buf[pos + 9]) << 16)
    if stx == STX_V1:
        if pos + 6 > n:
            return -1, 0
        return 8 + np.int64(buf[pos + 1]), np.int64(buf[pos + 5])
    return -1, 0


@njit(cache=True)
def x25(buf: np.ndarray, start: int, end: int, extra: int) -> int:
    """X.25 CRC-16 of ``buf[start:end]`` followed by the byte ``extra`` (MAVLink's CRC)."""
    crc = 0xFFFF
    for i in range(start, end + 1):
        byte = np.int64(buf[i]) if i < end else extra
        tmp = byte ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@njit(cache=True)
def frame_status(buf: np.ndarray, start: int, end: int, crc_extra: np.ndarray) -> int:
    """OK, UNKNOWN or BAD_CRC for the frame at ``buf[start:end]`` (framed by frame_info)."""
    v1 = buf[start] == STX_V1
    msg_id = frame_info(buf, start, end)[1]
    if msg_id >= crc_extra.shape[0] or crc_extra[msg_id] < 0:
        return UNKNOWN
    signature = 0 if v1 or not (buf[start + 2] & 1) else 13
    crc_at = end - 2 - signature
    crc = np.int64(buf[crc_at]) | (np.int64(buf[crc_at + 1]) << 8)
    return OK if crc == x25(buf, start + 1, crc_at, crc_extra[msg_id]) else BAD_CRC


@njit(cache=True)
def _aligned(
    buf: np.ndarray, end: int, n: int, ts: Any, ref: Any, has_ref: bool, crc_extra: np.ndarray
) -> bool:
    """Does the record after a skipped frame look like a record (or is it the end)?"""
    if end == n:
        return True
    if end + 8 >= n:
        return False
    length, _ = frame_info(buf, end + 8, n)
    if length < 0:
        return False
    nxt = _stamp(buf, end)
    if _plausible(nxt, ts, _TRUE) or (has_ref and _plausible(nxt, ref, _TRUE)):
        return True
    frame_end = end + 8 + length
    return frame_end <= n and frame_status(buf, end + 8, frame_end, crc_extra) == OK


@njit(cache=True)
def _checks_out(
    buf: np.ndarray, start: int, end: int, n: int, ts: Any, crc_extra: np.ndarray
) -> bool:
    status = frame_status(buf, start, end, crc_extra)
    if status == UNKNOWN:  # no CRC extra to check with: trust the framing
        return _aligned(buf, end, n, ts, ts, _FALSE, crc_extra)
    return status == OK


@njit(cache=True)
def _resync(
    buf: np.ndarray,
    pos: int,
    n: int,
    ref: Any,
    has_ref: bool,
    crc_extra: np.ndarray,
    stats: np.ndarray,
) -> int:
    """Position of the next record that checks out, after ``pos``; counts what it skips."""
    stats[RESYNCS] += 1
    start = pos
    pos += 1
    while pos + 8 < n:
        stx = buf[pos + 8]
        if stx in (STX_V2, STX_V1):
            ts = _stamp(buf, pos)
            length, _ = frame_info(buf, pos + 8, n)
            end = pos + 8 + length
            framed = length >= 0 and end <= n and _plausible(ts, ref, has_ref)
            if framed and _checks_out(buf, pos + 8, end, n, ts, crc_extra):
                break
        pos += 1
    else:
        pos = n
    stats[BAD_BYTES] += pos - start
    return pos


@njit(cache=True)
def _cut_record(buf: np.ndarray, start: int, n: int, ts: Any, ref: Any, has_ref: bool) -> bool:
    """Does the tail from ``start`` look like the beginning of a record?"""
    if n - start > _MAX_RECORD or not _plausible(ts, ref, has_ref):
        return False
    return start + 8 >= n or buf[start + 8] in (STX_V1, STX_V2)


@njit(cache=True)
def scan(
    buf: np.ndarray, wanted: np.ndarray, crc_extra: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frame starts, message ids and stamps of the wanted valid frames, and the counters.

    ``wanted`` is a bool array by message id; ``crc_extra`` from layouts.crc_extra_table.
    """
    n = buf.shape[0]
    capacity = n // 16 + 1  # a record is at least a stamp and an empty v1 frame
    starts = np.empty(capacity, np.int64)
    ids = np.empty(capacity, np.int32)
    stamps = np.empty(capacity, np.uint64)
    stats = np.zeros(len(STAT_NAMES), np.int64)
    count = 0
    pos = np.int64(0)  # not a literal (see _TRUE)
    ref = np.uint64(0)  # the reference stamp (TlogReader's _last_ts)
    has_ref = _FALSE
    odd_last = np.uint64(0)  # latest of the consecutive implausible stamps
    odd_run = 0
    while pos + 8 < n:
        length, msg_id = frame_info(buf, pos + 8, n)
        ts = _stamp(buf, pos)
        end = pos + 8 + length
        plausible = _plausible(ts, ref, has_ref)
        if length < 0 or end > n:
            start = pos
            pos = _resync(buf, pos, n, ref, has_ref, crc_extra, stats)
            if pos >= n and _cut_record(buf, start, n, ts, ref, has_ref):
                # nothing valid after it: a record cut off by the end of the file
                stats[BAD_BYTES] -= n - start
                stats[RESYNCS] -= 1
                stats[TRUNCATED] += n - start
            continue
        want = msg_id < wanted.shape[0] and wanted[msg_id]
        if not want:
            # a skipped frame is trusted by what follows it, or where damage follows by its CRC
            if not _aligned(buf, end, n, ts, ref, has_ref, crc_extra) and not _checks_out(
                buf, pos + 8, end, n, ts, crc_extra
            ):
                pos = _resync(buf, pos, n, ref, has_ref, crc_extra, stats)
                continue
            stats[SKIPPED] += 1
        else:
            status = frame_status(buf, pos + 8, end, crc_extra)
            if status == BAD_CRC:
                stats[BAD_CRC_COUNT] += 1
                pos = _resync(buf, pos, n, ref, has_ref, crc_extra, stats)
                continue
            if status == UNKNOWN:
                stats[UNKNOWN_IDS] += 1
            else:
                stats[DECODED] += 1
                starts[count], ids[count], stamps[count] = pos + 8, msg_id, ts
                count += 1
        # the frame checked out, so it is kept whatever its stamp (outside the CRC) says
        stats[FRAMES] += 1
        if plausible:
            ref, has_ref, odd_run = ts, True, 0
        else:
            stats[BAD_STAMPS] += 1
            if odd_run and not _plausible(ts, odd_last, _TRUE):
                odd_run = 0
            odd_last, odd_run = ts, odd_run + 1
            if odd_run >= _REANCHOR_RUN:
                ref, has_ref, odd_run = ts, True, 0
                stats[REANCHORS] += 1
        pos = end
    if pos < n:  # fewer than 9 bytes left: a cut stamp
        stats[TRUNCATED] += n - pos
    return starts[:count].copy(), ids[:count].copy(), stamps[:count].copy(), stats
