"""Samples of a whole log at once: the fast .tlog columns through the compiled assembler loop.

:func:`assemble_frames` gives the same samples and counts as feeding each message to
``SampleAssembler.feed`` and flushing (the reference path): the per-message decisions run in
batch_kernel; each closed step becomes a Sample through ``SampleAssembler.finish_step`` and the
counts land in the assembler itself, so its ``stats()`` read as after a reference replay. What
the columns cannot express exactly (a configured field the message does not have as a single
number, an assembler already fed) raises :class:`Unsupported`: the caller falls back to the
reference path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from fdi_service.ingest.assembler import Sample, SampleAssembler
from fdi_service.ingest.batch_kernel import (
    BATCH_COUNTS,
    CTL_OK,
    CTL_OTHER_PORT,
    CTL_REFUSED,
    R_AGE,
    R_DEAD,
    R_EMPTY,
    R_HELD,
    R_OFFSET,
    R_RESTART,
    R_STEP,
    R_TRIGGER,
    R_VALUES,
    REFUSALS,
    RESTART_GAP,
    RESTART_REBOOT,
    assemble,
)
from fdi_service.ingest.fields import (
    FIX_FIELDS,
    QUANTITIES,
    SERVO_FIELDS,
    instance_field,
    servo_field_names,
    stamp_wraps,
)
from fdi_service.ingest.layouts import Layout
from fdi_service.ingest.tlog_fast import LogFrames

_MAX_SLOTS = 62  # stale streams travel as bits of an int64
_RESTARTS = {RESTART_REBOOT: "reboot", RESTART_GAP: "gap"}


class Unsupported(ValueError):
    """The fast path cannot reproduce the reference for this log or configuration."""


def boot_stamps(layout: Layout, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(seconds, present) of the autopilot time each row carries, as fields.boot_stamp_s."""
    names = layout.dtype.names or ()
    if "time_boot_ms" in names:
        return table["time_boot_ms"].astype(np.float64) * 1e-3, np.ones(len(table), np.bool_)
    if "time_usec" in names:
        usec = table["time_usec"]
        present = (usec > 0) & (usec.astype(np.float64) <= 1e14)
        return usec.astype(np.float64) * 1e-6, present
    return np.zeros(len(table)), np.zeros(len(table), np.bool_)


class _Plan:
    """The assembler's configuration as the kernel's slot tables."""

    def __init__(self, assembler: SampleAssembler) -> None:
        self.assembler = assembler
        reads = assembler.plan
        streams_of = reads.streams_of
        names = set(assembler.wanted_messages)
        for messages in streams_of.values():
            names.update(messages)
        self.names = sorted(names)
        if len(self.names) > _MAX_SLOTS:
            raise Unsupported(f"{len(self.names)} message kinds (at most {_MAX_SLOTS})")
        self.slot = {name: i for i, name in enumerate(self.names)}
        by_message = reads.sources
        controls = set(reads.controls)
        n = len(self.names)
        self.data = np.array([m in by_message or m in controls for m in self.names])
        self.fix = np.array([m in FIX_FIELDS for m in self.names])
        self.control = np.array([m in controls for m in self.names])
        self.own_fix = self.fix.copy()
        width = max([len(by_message.get(m, ())) for m in self.names] + [1])
        self.src_count = np.zeros(n, np.int64)
        self.src_q = np.zeros((n, width), np.int64)
        self.src_rank = np.zeros((n, width), np.int64)
        self.src_gps = np.zeros((n, width), np.bool_)
        self.src_id = np.zeros((n, width), np.int64)
        self.texts: list[str] = []  # source text by source id
        for m, sources in by_message.items():
            s = self.slot[m]
            self.src_count[s] = len(sources)
            for j, (quantity, rank, source) in enumerate(sources):
                if source.text not in self.texts:
                    self.texts.append(source.text)
                self.src_q[s, j] = QUANTITIES.index(quantity)
                self.src_rank[s, j] = rank
                self.src_gps[s, j] = source.gps_derived
                self.src_id[s, j] = self.texts.index(source.text)
        depth = max(len(v) for v in streams_of.values())
        self.streams = np.full((len(QUANTITIES), depth), -1, np.int64)
        for quantity, messages in streams_of.items():
            for rank, message in enumerate(messages):
                self.streams[QUANTITIES.index(quantity), rank] = self.slot[message]
        limits = reads.limits
        self.limits = np.array([limits[q] for q in QUANTITIES], dtype=np.float64)
        cfg = assembler.config
        self.params = np.array(
            [
                assembler.dt,
                cfg.reboot_backstep_s,
                reads.max_gap_steps,
                cfg.stale_timeout_s,
                cfg.control_hold_s,
                cfg.gps_min_fix,
                QUANTITIES.index("altitude"),
                1.0 if reads.altitude_first else 0.0,
                reads.max_gap_steps + 2,  # open steps never span more than max gap + 1
            ]
        )
        self.refusals: list[str] = []  # servo refusal keys, by CTL_REFUSED offset

    def tables(self) -> tuple[np.ndarray, ...]:
        return (
            self.control,
            self.own_fix,
            self.src_count,
            self.src_q,
            self.src_rank,
            self.src_gps,
            self.src_id,
        )

    def refusal_code(self, key: str) -> int:
        if key not in self.refusals:
            self.refusals.append(key)
        return CTL_REFUSED + self.refusals.index(key)


def _columns(plan: _Plan, frames: LogFrames, time_s: np.ndarray) -> tuple[np.ndarray, ...]:
    """The per-message arrays the kernel reads, in arrival order."""
    n = len(frames)
    n_ctl = plan.assembler.n_inputs
    width = plan.src_q.shape[1]
    slot = np.zeros(n, np.int64)
    stamp, has_stamp = np.zeros(n), np.zeros(n, np.bool_)
    instance = np.full(n, -1, np.int64)
    fix_value = np.full(n, math.nan)
    values = np.zeros((n, width))
    ctl_status = np.full(n, CTL_OTHER_PORT, np.int64)
    ctl = np.zeros((n, n_ctl))
    for msg_id, table in frames.tables.items():
        layout = frames.layouts[msg_id]
        where = frames.ids == msg_id  # its rows are in arrival order
        name = layout.name
        if name not in plan.slot:
            raise Unsupported(f"{name} frames were decoded but the assembler does not read them")
        s = plan.slot[name]
        slot[where] = s
        stamp[where], has_stamp[where] = boot_stamps(layout, table)
        names = layout.dtype.names or ()
        key = instance_field(f for f in names if layout.scalar(f) and _integer(layout, f))
        if key is not None:
            instance[where] = table[key].astype(np.int64)
        fix_field = FIX_FIELDS.get(name)
        if fix_field is not None and layout.scalar(fix_field):
            fix_value[where] = table[fix_field].astype(np.float64)
        for j, (_, _, source) in enumerate(plan.assembler.plan.sources.get(name, ())):
            if not layout.scalar(source.field):
                raise Unsupported(f"{source.text}: not a single number in {name}")
            values[where, j] = table[source.field].astype(np.float64) * source.scale
        if plan.control[s]:
            ctl_status[where], ctl[where] = _controls(plan, name, table)
    accept = _accepted(plan.assembler, frames)
    wraps = np.isin(slot, [s for name, s in plan.slot.items() if stamp_wraps(name)])
    return (
        slot,
        accept,
        stamp,
        has_stamp,
        wraps,
        instance,
        time_s,
        fix_value,
        values,
        ctl_status,
        ctl,
    )


def _integer(layout: Layout, field: str) -> bool:
    return layout.dtype.fields[field][0].kind in "ui"


def _accepted(assembler: SampleAssembler, frames: LogFrames) -> np.ndarray:
    cfg = assembler.config
    system = (cfg.system_id == 0) | (frames.src_system == cfg.system_id)
    return system & ((cfg.component_id == 0) | (frames.src_component == cfg.component_id))


def _controls(plan: _Plan, name: str, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Status and absolute controls of each servo row, by SampleAssembler.servo_controls."""
    assembler = plan.assembler
    fields = [f for f in (table.dtype.names or ()) if assembler_reads(name, f)]
    columns = {f: table[f].tolist() for f in fields}
    status = np.full(len(table), CTL_OK, np.int64)
    controls = np.zeros((len(table), assembler.n_inputs))
    rows: Any = range(len(table))
    at_once = assembler.servo_rows({f: table[f] for f in fields}, name)
    if at_once is not None:  # the usual rows at once, the rest (refusals) one by one
        accepted, values = at_once
        controls[accepted] = values[accepted]
        rows = np.flatnonzero(~accepted)
    for i in rows:
        value_of: Callable[[str], Any] = lambda f, i=i: columns[f][i] if f in columns else None  # noqa: E731
        row, refusal = assembler.servo_controls(value_of, name)
        if row is not None:
            controls[i] = row
        elif refusal is None:
            status[i] = CTL_OTHER_PORT
        else:
            status[i] = plan.refusal_code(refusal)
    return status, controls


def assembler_reads(message: str, field: str) -> bool:
    """Fields servo_controls looks at: the port and the servo outputs."""
    if message not in SERVO_FIELDS:
        return field == "port"
    prefix, suffix = servo_field_names(message)
    return field == "port" or (field.startswith(prefix) and field.endswith(suffix))


def assemble_frames(
    assembler: SampleAssembler, frames: LogFrames, time_s: np.ndarray
) -> tuple[list[Sample], np.ndarray]:
    """The samples of the log (flushed at its end) and, per sample, the message whose feeding
    closed it (``len(frames)``: the final flush)."""
    if assembler.fed:
        raise Unsupported("the assembler has already been fed")
    plan = _Plan(assembler)
    messages = _columns(plan, frames, np.asarray(time_s, dtype=np.float64))
    rows, counts, refused, ctl_refused, dropouts = assemble(
        messages, plan.data, plan.fix, plan.tables(), plan.streams, plan.limits, plan.params
    )
    _count(plan, counts, refused, ctl_refused, dropouts)
    return _samples(plan, rows), rows[0][:, R_TRIGGER].copy()


def _count(plan: _Plan, counts: Any, refused: Any, ctl_refused: Any, dropouts: Any) -> None:
    assembler = plan.assembler
    for name, value in zip(BATCH_COUNTS, counts, strict=True):
        if value:
            assembler.counts[name] += int(value)
    for sid, text in enumerate(plan.texts):
        for reason, value in zip(REFUSALS, refused[sid], strict=True):
            if value:
                assembler.refused[f"{reason}:{text}"] += int(value)
    for code, key in enumerate(plan.refusals):
        if ctl_refused[code]:
            assembler.refused[key] += int(ctl_refused[code])
    for s, value in enumerate(dropouts):
        if value:
            assembler.dropouts[plan.names[s]] += int(value)


def _samples(plan: _Plan, rows: Any) -> list[Sample]:
    ints, floats = rows
    n_q = len(QUANTITIES)
    assembler = plan.assembler
    stale_of: dict[int, tuple[str, ...]] = {}
    out = []
    for i in range(ints.shape[0]):
        mask = int(ints[i, R_DEAD])
        stale = stale_of.get(mask)
        if stale is None:
            stale = stale_of[mask] = _stale_channels(assembler, mask)
        values = floats[i, R_VALUES : R_VALUES + n_q]
        out.append(
            assembler.finish_step(
                int(ints[i, R_STEP]),
                dict(zip(QUANTITIES, values.tolist(), strict=True)),
                floats[i, R_VALUES + n_q :].copy() if ints[i, R_HELD] else None,
                float(floats[i, R_AGE]),
                empty=bool(ints[i, R_EMPTY]),
                stale=stale,
                offset=float(floats[i, R_OFFSET]),
                restart=_RESTARTS.get(int(ints[i, R_RESTART])),
            )
        )
    return out


def _stale_channels(assembler: SampleAssembler, dead_mask: int) -> tuple[str, ...]:
    dead = {q for i, q in enumerate(QUANTITIES) if dead_mask >> i & 1}
    return tuple(c for c in assembler.channels if assembler.plan.depends[c] & dead)
