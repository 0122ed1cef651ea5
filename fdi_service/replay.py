"""The replay driver: a log file -> decoded messages -> the Monitor -> a report.

Used by ``fdi-service replay``, the benchmarks and the scoring and fleet commands; nothing here
parses arguments or prints. The log readers are fdi_service.ingest.readers: a .tlog goes through
the id-before-decode fast path (fdi_service.ingest.tlog), a DataFlash .bin/.log through
pymavlink's DFReader. Corrupt bytes, bad CRCs and truncated records are skipped and counted.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from fdi_service.config import load_config
from fdi_service.ingest.fields import clock_stamp_s
from fdi_service.ingest.readers import READERS, ReplayError, log_kind
from fdi_service.ingest.tlog import LogClock, start_offset
from fdi_service.monitor_contract import BatchFed, FaultMonitor, MonitorStep
from fdi_service.outputs.report import ReportBuilder
from fdi_service.provenance import Provenance, for_config

# More steps refused than this (no input stream, no usable channels) and the log was not
# monitored: the replay fails rather than report a clean flight.
MAX_REJECTED_SHARE = 0.5
START_RECORDS = 21  # first records whose stamps anchor the log clock (a median)


@dataclass
class ReplayResult:
    report: dict[str, Any]
    steps: int = 0
    interrupted: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    origin_s: float | None = None  # the earliest time seen: the report's time_s counts from it


def replay_log(
    path: str | Path,
    config: dict[str, Any] | None = None,
    monitor: FaultMonitor | None = None,
    on_step: Callable[[MonitorStep], None] | None = None,
    realtime: bool = False,
    progress: Any = None,
    reference: bool = False,
    provenance: Provenance | None = None,
) -> ReplayResult:
    """Run ``monitor`` (by default the one the airframe of ``config`` calls for) over ``path``.

    A .tlog replayed as fast as possible by a monitor with ``batch_route`` (the compiled RAKF)
    takes the batch route (fdi_service.replay_batch); ``reference`` forces the
    message-by-message route, which the batch route reproduces exactly and falls back to where
    it cannot. The report's provenance is ``provenance``, by default that of the configured
    airframe (give it for a ``monitor`` built from another airframe).
    """
    from fdi_service.monitor import make_monitor

    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such file")
    config = load_config() if config is None else config
    monitor = make_monitor(config) if monitor is None else monitor
    kind = log_kind(path)
    provenance = for_config(config) if provenance is None else provenance
    run = _Run(ReportBuilder(provenance=provenance), on_step, progress)
    started = time.perf_counter()
    reader_stats: dict[str, Any] = {}
    backstep = float(config.get("ingest", {}).get("reboot_backstep_s", 1.0))
    batch = None
    if kind == "tlog" and not realtime and not reference and monitor.batch_route:
        batch = _read_batch(path, cast(BatchFed, monitor), backstep)
    if batch is not None:
        clock = batch.clock
        reader_stats["reader"] = batch.reader
        _drive_batch(run, cast(BatchFed, monitor), batch)
    else:
        clock, timed = timed_messages(path, monitor, backstep, reader_stats, kind)
        _drive_messages(run, monitor, timed, Pacer() if realtime else None)
    if progress is not None:
        progress.close()
    stats = monitor.stats()
    first, last = run.first, run.last
    stats.update(
        {
            "log": str(path),
            "log_kind": kind,
            "log_start_s": clock.start_s,  # the stamps' (wall) clock at the start of the log
            "log_duration_s": 0.0 if first is None else round(max(0.0, last - first), 3),
            "clock_jumps": clock.jumps,  # the autopilot's clock went back (reboot) or far ahead
            "stamps_replaced": clock.replaced,  # implausible stamps: the boot clock used instead
            "wall_time_s": round(time.perf_counter() - started, 3),
            "reader": reader_stats.get("reader", {}),
            "interrupted": run.interrupted,
        }
    )
    return ReplayResult(
        report=run.builder.build(stats),
        steps=run.steps,
        interrupted=run.interrupted,
        origin_s=run.first,
    )


class _Run:
    """The replay's bookkeeping: the time span seen, the report and the step callback."""

    def __init__(self, builder: ReportBuilder, on_step: Any, progress: Any) -> None:
        self.builder, self.on_step, self.progress = builder, on_step, progress
        self.first: float | None = None
        self.last: float | None = None
        self.steps = 0
        self.interrupted = False

    def see(self, time_s: float) -> None:
        """A message or step at ``time_s``: report times count from the earliest."""
        if self.first is None or time_s < self.first:
            self.first = self.builder.origin_s = time_s
        self.last = time_s if self.last is None else max(self.last, time_s)

    def handle(self, monitor_steps: list[MonitorStep]) -> None:
        for monitor_step in monitor_steps:
            # a step sits on the dt grid: up to dt/2 before the first record's time
            self.see(monitor_step.time_s)
            self.builder.add(monitor_step)
            if self.on_step is not None:
                self.on_step(monitor_step)
            self.steps += 1


def timed_messages(
    path: Path,
    monitor: FaultMonitor,
    backstep_s: float,
    reader_stats: dict[str, Any],
    kind: str | None = None,
) -> tuple[LogClock, Iterator[tuple[float, Any, float]]]:
    """The reference route's reading of ``path`` (of ``kind``, else told by :func:`log_kind`):
    each decoded message the monitor wants, in log order, as (log time, message, fraction of
    the log read), and the clock giving those times (anchored by a median over the first
    START_RECORDS records; the autopilot's stamps only where plausible). The reader's counters
    go into ``reader_stats``."""
    records = READERS[kind or log_kind(path)](path, monitor, reader_stats)
    head = list(itertools.islice(records, START_RECORDS))
    offset = start_offset([(stamp, _clock_boot(msg)) for stamp, msg, _ in head])
    clock = LogClock(reboot_backstep_s=backstep_s, start_offset_s=offset)

    def timed() -> Iterator[tuple[float, Any, float]]:
        for stamp_s, msg, fraction in itertools.chain(head, records):
            yield clock.time(stamp_s, _clock_boot(msg)), msg, fraction

    return clock, timed()


def _drive_messages(
    run: _Run, monitor: FaultMonitor, timed: Iterator[tuple[float, Any, float]], pacer: Any
) -> None:
    """The reference route: every message fed to the monitor in turn."""
    try:
        for time_s, msg, fraction in timed:
            run.see(time_s)
            if pacer is not None:
                pacer.wait(time_s)
            run.handle(monitor.feed(msg, time_s))
            if run.progress is not None:
                run.progress.update(fraction)
    except KeyboardInterrupt:
        run.interrupted = True
    run.handle(monitor.flush())


def _read_batch(path: Path, monitor: BatchFed, backstep: float) -> Any:
    from fdi_service.ingest.batch import Unsupported
    from fdi_service.replay_batch import read_batch

    try:
        return read_batch(path, monitor, backstep, START_RECORDS)
    except Unsupported:
        return None  # the reference route reads it (and says what is wrong, if anything)


def _drive_batch(run: _Run, monitor: BatchFed, batch: Any) -> None:
    """The batch route: the samples were assembled from the whole log; the report's origin at
    each step is the earliest time seen when the reference route would have reached it."""
    import numpy as np

    monitor.note_frames(frames=batch.frames, bad_frames=batch.bad_frames)
    n = len(batch.times)
    earliest = np.minimum.accumulate(batch.times) if n else batch.times
    try:
        for sample, trigger in zip(batch.samples, batch.triggers.tolist(), strict=True):
            run.see(float(earliest[min(trigger, n - 1)]))
            run.handle([monitor.feed_sample(sample)])
            if run.progress is not None:
                run.progress.update(trigger / max(1, n))
    except KeyboardInterrupt:
        run.interrupted = True
    if n:
        run.see(float(batch.times.min()))
        run.see(float(batch.times.max()))


def _clock_boot(msg: Any) -> float | None:
    """The boot time a message gives the log clock (fields.clock_stamp_s)."""
    return clock_stamp_s(msg, msg.get_type())


def replay_problem(stats: dict[str, Any]) -> str | None:
    """Why a finished replay could not monitor anything (None if it could), with the counts.

    A replay that found no MAVLink, no message the monitor uses, or whose steps the supervisor
    (nearly) all refused has not checked the flight; saying "events: 0" would read as "no fault".
    """
    frames, used = stats.get("frames", 0), stats.get("messages_used", 0)
    steps, rejected = stats.get("steps", 0), stats.get("rejected_steps", 0)
    if frames == 0:
        reader = stats.get("reader", {})
        junk, cut = reader.get("bad_bytes", 0), reader.get("truncated_bytes", 0)
        tail = f", {cut} at the end too short for a record" if cut else ""
        return f"no MAVLink frame found ({junk} bytes skipped as not MAVLink{tail})"
    foreign = stats.get("foreign_ids", 0)
    if foreign and (used == 0 or steps == 0):
        return (
            f"all {foreign} messages of the kinds the monitor reads came from another system "
            "or component than the one it follows: set [ingest] system_id and component_id to "
            "the autopilot's (0 takes any)"
        )
    if used == 0:
        return f"none of the {frames} frames carries a message the monitor uses"
    if steps == 0:
        return f"{used} messages used but not one step could be formed"
    if rejected > steps * MAX_REJECTED_SHARE:
        reasons = stats.get("rejected_reasons") or {"unknown": rejected}
        reason = next(iter(reasons))
        return f"the monitor could not run: {rejected} of {steps} steps rejected ({reason})"
    return None


class Pacer:
    """Sleeps so that log time advances with the wall clock (``--realtime``)."""

    def __init__(self) -> None:
        self.origin: tuple[float, float] | None = None

    def wait(self, log_time_s: float) -> None:
        now = time.monotonic()
        if self.origin is None:
            self.origin = (now, log_time_s)
            return
        delay = (log_time_s - self.origin[1]) - (now - self.origin[0])
        if delay > 0:
            time.sleep(min(delay, 5.0))


class ProgressBar:
    """A one-line progress bar on a terminal, redrawn at most 5 times a second."""

    def __init__(self, stream: Any, width: int = 40) -> None:
        self.stream, self.width = stream, width
        self.last = 0.0
        self.started = time.monotonic()

    def update(self, fraction: float) -> None:
        now = time.monotonic()
        if now - self.last < 0.2:
            return
        self.last = now
        fraction = min(max(fraction, 0.0), 1.0)
        filled = int(self.width * fraction)
        elapsed = now - self.started
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else math.inf
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r[{bar}] {100 * fraction:5.1f}%  eta {eta:5.0f} s")
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\r" + " " * (self.width + 24) + "\r")
        self.stream.flush()
