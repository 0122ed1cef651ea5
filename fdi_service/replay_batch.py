"""The batch route of a .tlog replay: bytes -> columns -> log times -> samples, no messages.

Used by :func:`fdi_service.replay.replay_log` for a .tlog replayed as fast as possible by the
RAKF :class:`~fdi_service.monitor.Monitor`; the reference route (TlogReader and pymavlink
messages fed one by one) stays for everything else and is what the tests compare this with.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.ingest.batch import Unsupported, assemble_frames, boot_stamps
from fdi_service.ingest.fields import stamp_wraps
from fdi_service.ingest.tlog import LogClock, start_offset
from fdi_service.ingest.tlog_fast import LogFrames, read_frames


@dataclass
class BatchLog:
    """What the replay driver needs of a log read in one go."""

    times: np.ndarray  # log time of each message fed, s
    samples: list[Any]  # fdi_service.ingest.Sample, in order
    triggers: np.ndarray  # per sample, the message whose feeding closed it (len: the end)
    frames: int  # records of the log (decoded or not)
    bad_frames: int  # corrupt wanted frames
    reader: dict[str, int]  # TlogStats counters
    clock: LogClock


def clock_boots(frames: LogFrames) -> list[float | None]:
    """The boot time each message gives the log clock (replay._clock_boot), None if none."""
    boot = np.full(len(frames), np.nan)
    for msg_id, table in frames.tables.items():
        layout = frames.layouts[msg_id]
        if stamp_wraps(layout.name):  # no boot time for the clock
            continue
        seconds, present = boot_stamps(layout, table)
        boot[frames.ids == msg_id] = np.where(present, seconds, np.nan)
    return [None if b != b else b for b in boot.tolist()]


def log_times(frames: LogFrames, backstep_s: float, head: int) -> tuple[np.ndarray, LogClock]:
    """Each message's log time by the LogClock, anchored on the first ``head`` records."""
    stamps = frames.stamps_s.tolist()
    boots = clock_boots(frames)
    offset = start_offset(list(zip(stamps[:head], boots[:head], strict=True)))
    clock = LogClock(reboot_backstep_s=backstep_s, start_offset_s=offset)
    times = [clock.time(s, b) for s, b in zip(stamps, boots, strict=True)]
    return np.array(times, dtype=np.float64), clock


def read_batch(path: Path, monitor: Any, backstep_s: float, head: int) -> BatchLog:
    """Read and assemble the .tlog at ``path`` for ``monitor`` (raises Unsupported, also when
    the compiled kernels of this route cannot be loaded from numba's cache: the reference
    route then reads the log, and the cache is repaired for the next run)."""
    from fdi_service.estimation import kernel_cache
    from fdi_service.mavlink import dialect

    data = path.read_bytes()
    if not data:
        raise Unsupported("an empty file")  # the reference route reports it
    module = dialect.load()
    try:
        frames = read_frames(data, module, dialect.wanted_ids(module, monitor.wanted_messages))
        times, clock = log_times(frames, backstep_s, head)
        samples, triggers = assemble_frames(monitor.assembler, frames, times)
    except Exception as exc:
        if not kernel_cache.raised_by_numba_cache(exc):
            raise
        instead = "reading the log message by message"
        kernel_cache.load_failed("logs", type(exc).__name__, instead=instead)
        raise Unsupported("the compiled log kernels failed to load") from exc
    stats = frames.stats
    return BatchLog(
        times=times,
        samples=samples,
        triggers=triggers,
        frames=stats["frames"],
        bad_frames=stats["bad_crc"] + stats["bad_frames"],
        reader=stats,
        clock=clock,
    )
