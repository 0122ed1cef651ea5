"""Read a log file's messages in order, whatever its format: a telemetry log (.tlog), an
ArduPilot DataFlash log (.bin, .log) or a PX4 ULog (.ulg).

Each reader yields (log time in s, message, share of the file read) and decodes only what the
consumer (a monitor, or the identification's stand-in) says it wants; the replay driver and
the identification read logs through the same readers, so both see a log the same way.
"""

from __future__ import annotations

import contextlib
import io
import math
import mmap
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

DATAFLASH_MAGIC = b"\xa3\x95"
DATAFLASH_SUFFIXES = (".bin", ".log")
ULOG_MAGIC = b"ULog"


class ReplayError(RuntimeError):
    """The log cannot be replayed at all (missing, unreadable, not a log)."""


GZIP_MAGIC = b"\x1f\x8b"


def log_kind(path: Path) -> str:
    """'tlog', 'dataflash' or 'ulog' (PX4), by suffix, else by the first bytes. ReplayError for
    a compressed file (logs are often kept gzipped): read as a log it would be all junk."""
    try:
        with path.open("rb") as fh:
            head = fh.read(16)
    except OSError:
        head = b""  # the reader says what is wrong with it
    if head.startswith(GZIP_MAGIC):
        raise ReplayError(f"{path.name}: gzip-compressed; decompress it first (gunzip)")
    suffix = path.suffix.lower()
    if suffix == ".tlog":
        return "tlog"
    if suffix in DATAFLASH_SUFFIXES:
        return "dataflash"
    if suffix == ".ulg":
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    return "tlog"


def _tlog_messages(
    path: Path, monitor: Any, reader_stats: dict[str, Any]
) -> Iterator[tuple[float, Any, float]]:
    from fdi_service.ingest.tlog import TlogReader
    from fdi_service.mavlink import dialect

    module = dialect.load()
    mav = module.MAVLink(None)
    mav.robust_parsing = True
    with path.open("rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            reader_stats["reader"] = {"frames": 0}
            return
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            reader = TlogReader(data, mav, dialect.wanted_ids(module, monitor.wanted_messages))
            try:
                for time_s, msg in reader:
                    yield time_s, msg, reader.position / size
            finally:
                stats = reader.stats
                # frames the reader did not hand over still count as frames of the log
                monitor.note_frames(
                    frames=stats.frames - stats.decoded,
                    bad_frames=stats.bad_crc + stats.bad_frames,
                )
                reader_stats["reader"] = stats.as_dict()


def _dataflash_messages(
    path: Path, monitor: Any, reader_stats: dict[str, Any]
) -> Iterator[tuple[float, Any, float]]:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import DFReader

    with path.open("rb") as fh:
        binary = fh.read(2) == DATAFLASH_MAGIC
    reader = DFReader.DFReader_binary if binary else DFReader.DFReader_text
    chatter = _Chatter()
    try:
        with chatter.fd_level():  # the index is built in C (dfindexer), printing to fd 2
            log = reader(str(path), zero_time_base=False)
    except Exception as exc:  # pymavlink raises assorted errors on files it cannot index
        raise ReplayError(f"{path}: not a readable DataFlash log ({exc})") from exc
    types = sorted(monitor.wanted_messages)
    size = max(1, getattr(log, "data_len", 0) or path.stat().st_size)
    count = 0
    error = None
    try:
        while True:
            try:
                with contextlib.redirect_stderr(chatter):
                    msg = log.recv_match(type=types)
            except Exception as exc:  # corrupt record: DFReader cannot go on past it
                error = f"{type(exc).__name__}: {exc}"
                break
            if msg is None:
                break
            count += 1
            time_s = float(getattr(msg, "_timestamp", 0.0))
            if not math.isfinite(time_s):
                continue
            yield time_s, msg, getattr(log, "offset", 0) / size
    finally:
        reader_stats["reader"] = {
            "messages": count,
            "bytes": size,
            "error": error,
            "reader_complaints": chatter.lines,  # DFReader's "bad header"/"Skipped bad bytes"
        }


class _Chatter(io.TextIOBase):
    """Stands in for stderr while DFReader runs: it prints one line per corrupt record, which
    would flood the terminal; the lines are counted instead."""

    def __init__(self) -> None:
        self.lines = 0

    def write(self, text: str) -> int:
        self.lines += text.count("\n")
        return len(text)

    @contextlib.contextmanager
    def fd_level(self) -> Iterator[None]:
        """Count what is written to file descriptor 2 (by C code too) instead of showing it."""
        sys.stderr.flush()
        saved = os.dup(2)
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 2)
            try:
                with contextlib.redirect_stderr(self):
                    yield
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                sink.seek(0)
                self.lines += sink.read().count(b"\n")


def _ulog_messages(
    path: Path, monitor: Any, reader_stats: dict[str, Any]
) -> Iterator[tuple[float, Any, float]]:
    from fdi_service.logs.ulog import UlogError, read_ulog

    try:
        yield from read_ulog(path, monitor.wanted_messages, reader_stats)
    except UlogError as exc:
        raise ReplayError(str(exc)) from exc


READERS = {"tlog": _tlog_messages, "dataflash": _dataflash_messages, "ulog": _ulog_messages}
