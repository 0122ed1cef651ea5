"""Telemetry-log (.tlog) frames with the decision by message id taken before decoding.

A .tlog is a sequence of ``[8-byte big-endian microseconds][MAVLink frame]``. Decoding
(CRC-16 and unpacking in pure Python) is what a replay costs, so frames whose id the caller does
not want are stepped over by their length byte alone; only wanted frames are CRC-checked and
decoded. Sans-I/O: the reader works on any bytes-like buffer (a ``mmap`` of the file in the
replay command).

Corruption never stops the reader. A frame whose CRC fails, a start byte where none belongs or a
length that does not lead to the next record starts a resynchronisation: the search moves on
byte by byte until a record whose frame decodes (or, for ids we skip, whose length leads to
another well-formed record) is found. The bytes stepped over are counted; a record cut off by
the end of the file is counted as truncated.
"""

from __future__ import annotations

import math
import statistics
import struct
from collections.abc import Collection, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

STX_V1 = 0xFE
STX_V2 = 0xFD
_TS = struct.Struct(">Q")
_US_PER_DAY = 86_400_000_000
REANCHOR_RUN = 5  # consecutive agreeing stamps that overrule the reference stamp


@dataclass
class TlogStats:
    frames: int = 0  # records found (decoded or skipped)
    decoded: int = 0  # wanted frames that passed their CRC
    skipped: int = 0  # frames stepped over undecoded (id not wanted)
    bad_crc: int = 0  # wanted frames whose CRC failed
    bad_frames: int = 0  # other undecodable wanted frames (payload, flags)
    unknown_ids: int = 0  # wanted-looking frames of an id the dialect does not know
    bad_bytes: int = 0  # bytes stepped over while resynchronising
    resyncs: int = 0  # times the reader lost and found the record boundary
    truncated_bytes: int = 0  # an incomplete record at the end of the file
    bad_stamps: int = 0  # records whose stamp was implausible (the frame itself was kept)
    reanchors: int = 0  # times consistent stamps overruled an implausible reference stamp
    by_id: dict[int, int] = field(default_factory=dict)  # frames per message id

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in vars(self).items() if k != "by_id"}


def frame_info(buf: Any, pos: int, n: int) -> tuple[int, int] | None:
    """(frame length, message id) of a frame starting at ``pos``; None if not a frame start."""
    if pos + 3 > n:
        return None
    stx = buf[pos]
    if stx == STX_V2:
        if pos + 10 > n:
            return None
        incompat = buf[pos + 2]
        if incompat & ~0x01:
            return None
        length = 12 + buf[pos + 1] + (13 if incompat & 0x01 else 0)
        return length, buf[pos + 7] | (buf[pos + 8] << 8) | (buf[pos + 9] << 16)
    if stx == STX_V1:
        if pos + 6 > n:
            return None
        return 8 + buf[pos + 1], buf[pos + 5]
    return None


def tlog_spans(data: bytes) -> Iterator[tuple[int, int, int, int]]:
    """Each well-formed ``[stamp][frame]`` record of a .tlog's bytes, MAVLink 1 or 2, as (stamp
    in microseconds, the frame's start, one past its end, its message id); bytes that start no
    record are passed over one at a time, an incomplete record at the end is left out. For the
    tools that rewrite logs (the robustness and sensor-fault studies); replay reads a .tlog with
    :class:`TlogReader`."""
    pos, size = 0, len(data)
    while pos + 8 < size:
        info = frame_info(data, pos + 8, size)
        if info is None:
            pos += 1
            continue
        end = pos + 8 + info[0]
        if end > size:
            return
        yield struct.unpack_from(">Q", data, pos)[0], pos + 8, end, info[1]
        pos = end


def tlog_records(data: bytes) -> list[tuple[int, bytes]]:
    """(stamp in microseconds, frame) of each record :func:`tlog_spans` finds."""
    return [(stamp, data[start:end]) for stamp, start, end, _ in tlog_spans(data)]


def tlog_bytes(records: Iterable[tuple[int, bytes]]) -> bytes:
    """A .tlog of (stamp in microseconds, frame) records: :func:`tlog_records` inverted."""
    return b"".join(struct.pack(">Q", stamp) + frame for stamp, frame in records)


class TlogReader:
    """Iterate ``(time_s, message)`` over the wanted, valid frames of a .tlog buffer.

    ``mav`` is a pymavlink ``MAVLink`` parser object of the dialect in use; ``wanted_ids`` the
    message ids to decode (None: all). ``stats`` is filled while iterating.
    """

    def __init__(self, data: Any, mav: Any, wanted_ids: Collection[int] | None = None) -> None:
        self.data = data
        self.mav = mav
        self.wanted = None if wanted_ids is None else frozenset(wanted_ids)
        self.stats = TlogStats()
        self.position = 0  # bytes consumed so far (for progress)
        self.first_time_s: float | None = None  # stamp of the first record of the log

    def __iter__(self) -> Iterator[tuple[float, Any]]:
        buf, n, wanted, stats = self.data, len(self.data), self.wanted, self.stats
        by_id = stats.by_id
        decode = self.mav.decode
        pos = 0
        self._last_ts: int | None = None
        self._odd: list[int] = []  # consecutive implausible stamps of records that checked out
        while pos + 8 < n:
            last_ts = self._last_ts
            info = frame_info(buf, pos + 8, n)
            ts = _TS.unpack_from(buf, pos)[0]
            end = pos + 8 + info[0] if info else 0
            plausible = self._plausible(ts, last_ts)
            if info is None or end > n:
                start = pos
                pos = self._resync(pos, last_ts)
                if pos >= n and self._cut_record(start, n, ts, last_ts):
                    # nothing valid after it: a record cut off by the end of the file
                    self.stats.bad_bytes -= n - start
                    self.stats.resyncs -= 1
                    self.stats.truncated_bytes += n - start
                continue
            msg_id = info[1]
            if wanted is not None and msg_id not in wanted:
                # a skipped frame is trusted by what follows it (stamp and frame, or a frame
                # passing its CRC); where damage follows, by its own CRC
                if not self._aligned(end, n, ts, last_ts) and not self._checks_out(
                    pos + 8, end, n, ts
                ):
                    pos = self._resync(pos, last_ts)
                    continue
                stats.frames += 1
                stats.skipped += 1
                by_id[msg_id] = by_id.get(msg_id, 0) + 1
                self._stamp_seen(ts, plausible)
                pos = end
                self.position = pos
                continue
            msg = self._decode(decode, buf, pos + 8, end)
            if msg is None:
                pos = self._resync(pos, last_ts)
                continue
            # The frame passed its CRC, so it is kept whatever its stamp (outside the CRC) says.
            stats.frames += 1
            by_id[msg_id] = by_id.get(msg_id, 0) + 1
            self._stamp_seen(ts, plausible)
            pos = end
            self.position = pos
            if msg is False:
                continue
            stats.decoded += 1
            time_s = ts * 1e-6
            msg._timestamp = time_s
            yield time_s, msg
        if pos < n:  # fewer than 9 bytes left: a cut stamp
            stats.truncated_bytes += n - pos
        self.position = n

    # ------------------------------------------------------------------ helpers
    def _stamp_seen(self, ts: int, plausible: bool) -> None:
        """Track the reference stamp: a plausible one moves it; an implausible one is counted,
        and REANCHOR_RUN consecutive implausible stamps that agree with each other replace it
        (the reference itself was the corrupt one, e.g. a flipped bit in the first record)."""
        if self.first_time_s is None:
            self.first_time_s = ts * 1e-6
        if plausible:
            self._last_ts = ts
            self._odd.clear()
            return
        self.stats.bad_stamps += 1
        if self._odd and not self._plausible(ts, self._odd[-1]):
            self._odd.clear()
        self._odd.append(ts)
        if len(self._odd) >= REANCHOR_RUN:
            self._last_ts = ts
            self._odd.clear()
            self.stats.reanchors += 1

    def _decode(self, decode: Any, buf: Any, start: int, end: int) -> Any:
        """The message; False for a valid frame we cannot use; None for a corrupt frame."""
        try:
            msg = decode(bytearray(buf[start:end]))
        except Exception as exc:  # MAVError, struct.error: a corrupt frame
            if "CRC" in str(exc):
                self.stats.bad_crc += 1
            else:
                self.stats.bad_frames += 1
            return None
        if msg.get_type().startswith("UNKNOWN"):
            self.stats.unknown_ids += 1
            return False
        return msg

    def _cut_record(self, start: int, n: int, ts: int, last_ts: int | None) -> bool:
        """Does the tail from ``start`` look like the beginning of a record?"""
        if n - start > 8 + 280 or not self._plausible(ts, last_ts):
            return False
        return start + 8 >= n or self.data[start + 8] in (STX_V1, STX_V2)

    @staticmethod
    def _plausible(ts: int, last_ts: int | None) -> bool:
        # Log stamps move forward in small steps; a day either way means we are misaligned.
        return last_ts is None or abs(ts - last_ts) < _US_PER_DAY

    def _aligned(self, end: int, n: int, ts: int, ref_ts: int | None = None) -> bool:
        """Does the record after a skipped frame look like a record (or is it the end)?

        It must start with a frame header, and either its stamp fits this record's or the
        reference stamp, or its frame passes its CRC (its own stamp may be the corrupt one).
        """
        if end == n:
            return True
        if end + 8 >= n:
            return False
        info = frame_info(self.data, end + 8, n)
        if info is None:
            return False
        nxt = _TS.unpack_from(self.data, end)[0]
        if self._plausible(nxt, ts) or (ref_ts is not None and self._plausible(nxt, ref_ts)):
            return True
        frame_end = end + 8 + info[0]
        return frame_end <= n and self._decodes(end + 8, frame_end)

    def _decodes(self, start: int, end: int) -> bool:
        """A frame of a known id passing its CRC lies at ``start:end``."""
        try:
            msg = self.mav.decode(bytearray(self.data[start:end]))
        except Exception:
            return False
        return not msg.get_type().startswith("UNKNOWN")

    def _resync(self, pos: int, last_ts: int | None) -> int:
        """Position of the next record that checks out, after ``pos``; counts what it skips."""
        buf, n = self.data, len(self.data)
        self.stats.resyncs += 1
        start = pos
        pos += 1
        while pos + 8 < n:
            stx = buf[pos + 8]
            if stx in (STX_V2, STX_V1):
                ts = _TS.unpack_from(buf, pos)[0]
                info = frame_info(buf, pos + 8, n)
                if info is not None and pos + 8 + info[0] <= n and self._plausible(ts, last_ts):
                    end = pos + 8 + info[0]
                    if self._checks_out(pos + 8, end, n, ts):
                        break
            pos += 1
        else:
            pos = n
        self.stats.bad_bytes += pos - start
        return pos

    def _checks_out(self, start: int, end: int, n: int, ts: int) -> bool:
        try:
            msg = self.mav.decode(bytearray(self.data[start:end]))
        except Exception:
            return False
        if msg.get_type().startswith("UNKNOWN"):
            return self._aligned(end, n, ts)  # no CRC extra to check with: trust the framing
        return True


class LogClock:
    """A log's time line: the .tlog stamps where they are plausible, else the autopilot's clock.

    A .tlog stamp lies outside the frame's CRC, so one flipped bit can move it by years; the
    boot time inside a frame (``time_boot_ms``, DataFlash ``TimeUS``) is CRC-protected. A stamp
    is used as it is when it is monotone (not before the latest time by more than ``TOL_S``)
    and agrees within ``TOL_S`` with the boot clock's prediction (the last good stamp plus the
    boot time elapsed since); otherwise the prediction is used. A message without a boot time
    keeps its stamp if it lies within ``TOL_S`` of the latest time, else gets the latest time.
    The anchor starts from ``start_offset_s`` (the median of stamp - boot over the first
    records, from :func:`start_offset`), so a corrupt first stamp cannot set it; after the
    autopilot's clock jumps (a reboot) it is taken from the stamp if plausible, else the time
    line just goes on.
    """

    TOL_S = 2.0

    def __init__(
        self,
        reboot_backstep_s: float = 1.0,
        max_gap_s: float = 86_400.0,
        start_offset_s: float | None = None,
    ) -> None:
        self.reboot_backstep_s = reboot_backstep_s
        self.max_gap_s = max_gap_s
        self.anchor = start_offset_s  # stamp - boot time in the current segment
        self.now: float | None = None  # latest time handed on
        self.boot: float | None = None  # latest boot time seen
        self.jumps = 0
        self.replaced = 0  # stamps not used (implausible)
        self.start_s: float | None = None  # the log's start on the stamps' (wall) clock

    def time(self, stamp_s: float, boot_s: float | None) -> float:
        """Log time of a record stamped ``stamp_s`` whose frame carries ``boot_s`` (or None)."""
        t = self._boot_time(stamp_s, boot_s) if boot_s is not None else self._free(stamp_s)
        if self.start_s is None:
            self.start_s = t
        if self.now is None or t > self.now:
            self.now = t
        return t

    def _boot_time(self, stamp_s: float, boot_s: float) -> float:
        if self.anchor is None:
            self.anchor = stamp_s - boot_s if math.isfinite(stamp_s) else -boot_s
        elif self.boot is not None and self._jumped(boot_s):
            self.jumps += 1
            self.anchor = self._resume_at(stamp_s) - boot_s
        self.boot = boot_s
        predicted = self.anchor + boot_s
        if self._plausible(stamp_s, predicted):
            self.anchor = stamp_s - boot_s  # follow the drift between the two clocks
            return stamp_s
        self.replaced += 1
        return predicted

    def _free(self, stamp_s: float) -> float:
        reference = self.now if self.now is not None else self._start_guess()
        if reference is None:
            return stamp_s if math.isfinite(stamp_s) else 0.0
        if self._plausible(stamp_s, reference):
            return stamp_s
        self.replaced += 1
        return reference

    def _start_guess(self) -> float | None:
        return None if self.anchor is None or self.boot is None else self.anchor + self.boot

    def _plausible(self, stamp_s: float, predicted: float) -> bool:
        if not math.isfinite(stamp_s) or abs(stamp_s - predicted) > self.TOL_S:
            return False
        return self.now is None or stamp_s >= self.now - self.TOL_S

    def _jumped(self, boot_s: float) -> bool:
        assert self.boot is not None
        step = boot_s - self.boot
        return step < -self.reboot_backstep_s or step > self.max_gap_s

    def _resume_at(self, stamp_s: float) -> float:
        """Where the time line goes on after a clock jump: at the stamp if it is plausible
        (after the latest time, within a day), else right after the latest time."""
        assert self.now is not None
        if math.isfinite(stamp_s) and self.now <= stamp_s <= self.now + 86_400.0:
            return stamp_s
        return self.now


def start_offset(records: list[tuple[float, float | None]]) -> float | None:
    """The median of stamp - boot over the first records (a corrupt stamp is out-voted)."""
    offsets = [s - b for s, b in records if b is not None and math.isfinite(s)]
    return statistics.median(offsets) if offsets else None
