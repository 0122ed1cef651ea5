"""The sample assembler's per-message state machine as one compiled loop over a whole log.

The same decisions as :meth:`SampleAssembler.feed` and ``_close`` (the reference, one Python
call per message), taken on arrays: ids, stamps, clock and stream bookkeeping, reboots, gaps,
late and duplicate samples, the best sample per step and source, the failover pick, the held
control and the stale streams. What a closed step needs from Python (the observables-to-z map,
the control perturbation, the Sample itself) is left to ``SampleAssembler.finish_step``: this
loop hands back one row per closed step. Message kinds are small integers ("slots"); a
stream's identity is (slot, instance).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# isort: off
import fdi_service.estimation.kernels  # noqa: F401 -- sets numba's cache dir before numba loads
from numba import njit

# isort: on

from fdi_service.ingest.assembler import MESSAGE_COUNTS as BATCH_COUNTS
from fdi_service.ingest.fields import unwrap_stamp

# counters, by position in BATCH_COUNTS
_MSG, _USED, _IGNORED, _FOREIGN, _UNSTAMPED, _DUP, _OOO, _LATE, _REBOOTS, _GAPS = range(10)
# refusal reasons of a source value, in the order of REFUSALS
REFUSALS = ("no_gps_fix", "out_of_range", "non_finite")
# control status of a servo message; CTL_REFUSED + i: refused for the i-th reason
CTL_OK, CTL_OTHER_PORT, CTL_REFUSED = 0, 1, 2
RESTART_NONE, RESTART_REBOOT, RESTART_GAP = 0, 1, 2
_KEY = 1 << 33  # stream key = slot * _KEY + instance + 1
_MAX_STREAMS = 4096
# The assembler's rule, compiled. numba's cache of the kernels here is keyed on this file only:
# after changing fields.unwrap_stamp, touch this file (or clear the cache) so they recompile.
_unwrap_stamp = njit(cache=True)(unwrap_stamp)


@njit(cache=True)
def _grow(a: np.ndarray) -> np.ndarray:
    """``a`` (C order) in the first half of an array of twice its rows, copied element by
    element: a slice assignment would compile numba's shape-error message with it."""
    out = np.empty((2 * a.shape[0],) + a.shape[1:], a.dtype)  # noqa: RUF005 (numba)
    source, target = a.reshape(-1), out.reshape(-1)
    for i in range(source.shape[0]):
        target[i] = source[i]
    return out


@njit(cache=True)
def _copy_row(source: np.ndarray, out: np.ndarray) -> None:
    """out = source, element by element (see :func:`_grow`)."""
    for i in range(source.shape[0]):
        out[i] = source[i]


# the rows, one per closed step, in two arrays: integers (step index, triggering message (n =
# the end), control held (1/0), no value in the step (1/0), stale slots (mask), dead
# quantities (mask), restart) and floats (offset, control age, picked values (n_q), held
# controls (n_ctl)). Two arrays instead of one per column: the kernels that carry, grow and
# cut them stay small.
R_STEP, R_TRIGGER, R_HELD, R_EMPTY, R_STALE, R_DEAD, R_RESTART = range(7)
R_OFFSET, R_AGE, R_VALUES = range(3)  # the held controls follow the n_q values


@njit(cache=True)
def _rows(cap: int, n_q: int, n_ctl: int) -> Any:
    return np.empty((cap, 7), np.int64), np.empty((cap, R_VALUES + n_q + n_ctl))


@njit(cache=True)
def _room(rows: Any, n_rows: int) -> Any:
    if n_rows < rows[0].shape[0]:
        return rows
    return _grow(rows[0]), _grow(rows[1])


# integer and float state of a segment, by position
NXT, HAS_NEXT, LAST_INDEX, HAS_LAST_INDEX, LAST_DATA, HAS_LAST_DATA = range(6)
STALE_PREV, HAS_CONTROL, RESTART, HAS_CLOCK, HAS_OFFSET_TIME, N_ROWS = range(6, 12)
N_STREAMS = 12
CONTROL_TIME, OFFSET, CLOCK, OFFSET_TIME = range(4)


@njit(cache=True, inline="always")
def _close_one(rows: Any, k: int, ctx: Any) -> None:
    """Close step seg[NXT] into row seg[N_ROWS] (as SampleAssembler._close and _pick); typed
    into its one caller, _close_through, which compiles faster so.

    ``ctx``: the segment's state (seg, segf, held control, last seen per slot and whether
    seen), the bins, the stream table, params and the dropout counts.
    """
    seg, segf, control, seen, has_seen, bins, streams, params, dropouts = ctx
    b_index, b_has, _, b_val, b_has_ctl, _, b_ctl = bins
    dt, timeout, hold = params[0], params[3], params[4]
    n_q, n_r = streams.shape
    ints, floats = rows
    row, step = seg[N_ROWS], seg[NXT]
    w = step % b_index.shape[0]
    mine = b_index[w] == step
    t = step * dt
    for q in range(n_q):
        value = math.nan
        for r in range(n_r):
            m = streams[q, r]
            if m < 0:
                break
            if has_seen[m] and t - seen[m] <= timeout + 1e-9:
                if mine and b_has[w, q, r]:
                    value = b_val[w, q, r]
                break
        floats[row, R_VALUES + q] = value
    if mine and b_has_ctl[w]:
        _copy_row(b_ctl[w], control)
        seg[HAS_CONTROL], segf[CONTROL_TIME] = 1, t
    age = t - segf[CONTROL_TIME]
    ints[row, R_HELD] = seg[HAS_CONTROL] == 1 and age <= hold + 1e-9
    for i in range(control.shape[0]):
        floats[row, R_VALUES + n_q + i] = control[i]
    floats[row, R_AGE] = age if seg[HAS_CONTROL] else math.inf
    ints[row, R_EMPTY] = not (mine and b_has[w].any())
    ints[row, R_RESTART] = seg[RESTART]
    seg[RESTART] = RESTART_NONE
    stale = 0
    for m in range(seen.shape[0]):
        if has_seen[m] and t - seen[m] > timeout + 1e-9:
            stale |= 1 << m
            if not (seg[STALE_PREV] >> m) & 1:
                dropouts[m] += 1
    seg[STALE_PREV] = stale
    dead = 0
    if stale:
        for q in range(n_q):
            any_seen, all_stale = False, True
            for r in range(n_r):
                m = streams[q, r]
                if m < 0:
                    break
                if has_seen[m]:
                    any_seen = True
                    all_stale = all_stale and (stale >> m) & 1 == 1
            if any_seen and all_stale:
                dead |= 1 << q
    ints[row, R_STALE], ints[row, R_DEAD] = stale, dead
    ints[row, R_STEP], ints[row, R_TRIGGER], floats[row, R_OFFSET] = step, k, segf[OFFSET]
    if mine:
        b_index[w] = -1
    seg[N_ROWS] += 1
    seg[NXT] += 1


@njit(cache=True)
def _close_through(last: int, rows: Any, k: int, ctx: Any) -> Any:
    """Close the open steps up to ``last``; returns the (maybe grown) rows."""
    seg = ctx[0]
    while seg[HAS_NEXT] and seg[NXT] <= last:
        rows = _room(rows, seg[N_ROWS])
        _close_one(rows, k, ctx)
    return rows


@njit(cache=True)
def _collect(
    k: int,
    s: int,
    index: int,
    off: float,
    values: np.ndarray,
    fix_value: np.ndarray,
    ctl_status: np.ndarray,
    ctl: np.ndarray,
    fix: float,
    has_fix: bool,
    tables: Any,
    limits: np.ndarray,
    params: np.ndarray,
    bins: Any,
    refused: np.ndarray,
    ctl_refused: np.ndarray,
    first_alt: np.ndarray,
    has_first: np.ndarray,
) -> bool:
    """Put message ``k`` into the bin of step ``index`` (as SampleAssembler._collect)."""
    slot_control, slot_own_fix, src_count, src_q, src_rank, src_gps, src_id = tables
    b_index, b_has, b_off, b_val, b_has_ctl, b_ctl_off, b_ctl = bins
    min_fix, alt_q, alt_first = params[5], int(params[6]), params[7] > 0
    w = index % b_index.shape[0]
    if b_index[w] != index:
        b_index[w] = index
        b_has[w] = False
        b_has_ctl[w] = False
    used = False
    for j in range(src_count[s]):
        q, r, sid = src_q[s, j], src_rank[s, j], src_id[s, j]
        v = values[k, j]
        if src_gps[s, j]:
            own = slot_own_fix[s]
            known = (not math.isnan(fix_value[k])) if own else has_fix
            level = fix_value[k] if own else fix
            if known and level < min_fix:
                refused[sid, 0] += 1
                continue
        if not (limits[q, 0] <= v <= limits[q, 1]):
            refused[sid, 1 if math.isfinite(v) else 2] += 1
            continue
        if alt_first and q == alt_q:
            if not has_first[sid]:
                first_alt[sid], has_first[sid] = v, True
            v -= first_alt[sid]
        if not b_has[w, q, r] or off < b_off[w, q, r]:
            b_has[w, q, r], b_off[w, q, r], b_val[w, q, r] = True, off, v
        used = True
    if slot_control[s]:
        if ctl_status[k] == CTL_OK:
            if not b_has_ctl[w] or off < b_ctl_off[w]:
                b_has_ctl[w], b_ctl_off[w] = True, off
                _copy_row(ctl[k], b_ctl[w])
            used = True
        elif ctl_status[k] >= CTL_REFUSED:
            ctl_refused[ctl_status[k] - CTL_REFUSED] += 1
    return used


@njit(cache=True)
def _stream(keys: np.ndarray, seg: np.ndarray, key: int) -> int:
    """Position of stream ``key`` in ``keys`` (a vehicle has a handful of streams), added if new."""
    for i in range(seg[N_STREAMS]):
        if keys[i] == key:
            return i
    i = seg[N_STREAMS]
    if i == keys.shape[0]:
        raise ValueError("more streams than the kernel keeps")
    keys[i] = key
    seg[N_STREAMS] += 1
    return i


@njit(cache=True)
def _reset_segment(seg: np.ndarray, segf: np.ndarray, has_seen: np.ndarray, bins: Any) -> None:
    for i in (NXT, HAS_NEXT, LAST_INDEX, HAS_LAST_INDEX, LAST_DATA, HAS_LAST_DATA):
        seg[i] = 0
    seg[STALE_PREV] = seg[HAS_CONTROL] = seg[HAS_CLOCK] = seg[HAS_OFFSET_TIME] = 0
    seg[N_STREAMS] = 0  # the streams' latest stamps are forgotten
    segf[CONTROL_TIME] = -math.inf
    has_seen[:] = False
    bins[0][:] = -1


@njit(cache=True)
def assemble(
    messages: Any,
    slot_data: np.ndarray,
    slot_fix: np.ndarray,
    tables: Any,
    streams: np.ndarray,
    limits: np.ndarray,
    params: np.ndarray,
) -> Any:
    """Closed-step rows (``_rows``) and counters of the messages, given in arrival order.

    ``messages``: slot, accepted ids, boot stamp, has a stamp, wraps (uint32 us), instance
    (-1: none), caller time, fix type (NaN: none), source values (n, j), control status, controls
    (n, n_ctl). ``tables`` by slot: control message, carries its own fix, sources per slot and
    their quantity, rank, GPS dependence and id. ``params``: dt, reboot backstep, max gap steps,
    stale timeout, control hold, GPS min fix, altitude quantity, altitude-first (1/0), window.
    """
    slot, accept, stamp, has_stamp, wraps, instance, time_s, fix_value = messages[:8]
    values, ctl_status, ctl = messages[8:]
    backstep, max_gap, window = params[1], int(params[2]), int(params[8])
    n_q, n_r = streams.shape
    n_slots = slot_data.shape[0]
    src_id = tables[6]
    n_src = 1  # sources are numbered from 0
    for i in range(src_id.shape[0]):
        for j in range(src_id.shape[1]):
            if src_id[i, j] >= n_src:
                n_src = src_id[i, j] + 1
    top = 0  # the largest control status
    for i in range(ctl_status.shape[0]):
        if ctl_status[i] > top:
            top = ctl_status[i]
    n_ctl = ctl.shape[1]
    # every array below comes from one of three 1-D np.zeros (int64, float64, bool), reshaped:
    # each further signature of np.zeros is one more function to compile
    counts = np.zeros(len(BATCH_COUNTS), np.int64)
    refused = np.zeros(n_src * len(REFUSALS), np.int64).reshape((n_src, len(REFUSALS)))
    ctl_refused = np.zeros(top - CTL_REFUSED + 1 if top >= CTL_REFUSED else 1, np.int64)
    dropouts = np.zeros(n_slots, np.int64)
    first_alt = np.zeros(n_src, np.float64)
    has_first = np.zeros(n_src, np.bool_)
    rows = _rows(max(16, slot.shape[0] // 4), n_q, n_ctl)
    bins = (
        np.zeros(window, np.int64),  # set to -1 by _reset_segment
        np.zeros(window * n_q * n_r, np.bool_).reshape((window, n_q, n_r)),
        np.zeros(window * n_q * n_r, np.float64).reshape((window, n_q, n_r)),
        np.zeros(window * n_q * n_r, np.float64).reshape((window, n_q, n_r)),
        np.zeros(window, np.bool_),
        np.zeros(window, np.float64),
        np.zeros(window * n_ctl, np.float64).reshape((window, n_ctl)),
    )
    fix, has_fix = 0.0, False
    seg = np.zeros(13, np.int64)
    segf = np.zeros(4, np.float64)
    control = np.zeros(n_ctl, np.float64)
    seen = np.zeros(n_slots, np.float64)
    has_seen = np.zeros(n_slots, np.bool_)
    stream_keys = np.zeros(_MAX_STREAMS, np.int64)
    # latest stamp of each stream (by stream_keys)
    stream_stamp = np.zeros(_MAX_STREAMS, np.float64)
    has_stamped = np.zeros(_MAX_STREAMS, np.bool_)
    _reset_segment(seg, segf, has_seen, bins)
    ctx = (seg, segf, control, seen, has_seen, bins, streams, params, dropouts)
    n = slot.shape[0]
    for k in range(n):
        s = slot[k]
        counts[_MSG] += 1
        if not slot_data[s]:
            if slot_fix[s] and accept[k]:
                if not math.isnan(fix_value[k]):
                    fix, has_fix = fix_value[k], True
            else:
                counts[_IGNORED] += 1
            continue
        if not accept[k]:
            counts[_FOREIGN] += 1
            continue
        if slot_fix[s] and not math.isnan(fix_value[k]):
            fix, has_fix = fix_value[k], True
        # --- the sample's autopilot time (SampleAssembler._stamp)
        if not has_stamp[k]:
            if not seg[HAS_CLOCK]:
                counts[_UNSTAMPED] += 1
                continue
            st = segf[CLOCK]
        else:
            st = stamp[k]
            if wraps[k] and seg[HAS_CLOCK]:
                st = _unwrap_stamp(st, segf[CLOCK])
            at = _stream(stream_keys, seg, s * _KEY + instance[k] + 1)
            has_prev = has_stamped[at]
            prev = stream_stamp[at]
            if has_prev and st < prev - backstep:
                if seg[HAS_NEXT] and seg[HAS_LAST_INDEX]:
                    rows = _close_through(seg[LAST_INDEX], rows, k, ctx)
                counts[_REBOOTS] += 1
                _reset_segment(seg, segf, has_seen, bins)
                has_stamped[:] = False
                at = _stream(stream_keys, seg, s * _KEY + instance[k] + 1)
                seg[RESTART] = RESTART_REBOOT
                has_prev = False
            if has_prev and st == prev:
                counts[_DUP] += 1
                continue
            if has_prev and st < prev:
                counts[_OOO] += 1
            else:
                stream_stamp[at], has_stamped[at] = st, True
            if not seg[HAS_CLOCK] or st >= segf[CLOCK]:
                segf[CLOCK], seg[HAS_CLOCK] = st, 1
            new = time_s[k] - st
            if not seg[HAS_OFFSET_TIME]:
                segf[OFFSET] = new
            else:
                gone = time_s[k] - segf[OFFSET_TIME]
                crept = segf[OFFSET] + 1e-3 * (gone if gone > 0.0 else 0.0)
                segf[OFFSET] = new if new < crept else crept
            segf[OFFSET_TIME], seg[HAS_OFFSET_TIME] = time_s[k], 1
        # --- its step (SampleAssembler.feed)
        index = int(np.rint(st / params[0]))
        if not seg[HAS_NEXT]:
            seg[NXT], seg[HAS_NEXT] = index, 1
        if index < seg[NXT]:
            counts[_LATE] += 1
            continue
        if seg[HAS_LAST_DATA] and index - seg[LAST_DATA] > max_gap:
            if seg[HAS_LAST_INDEX]:
                rows = _close_through(seg[LAST_INDEX], rows, k, ctx)
            counts[_GAPS] += 1
            seg[RESTART] = RESTART_GAP
            seg[NXT] = index
        off = abs(st - index * params[0])
        if _collect(
            k,
            s,
            index,
            off,
            values,
            fix_value,
            ctl_status,
            ctl,
            fix,
            has_fix,
            tables,
            limits,
            params,
            bins,
            refused,
            ctl_refused,
            first_alt,
            has_first,
        ):
            counts[_USED] += 1
        if not has_seen[s] or st > seen[s]:
            seen[s], has_seen[s] = st, True
        if not seg[HAS_LAST_INDEX] or index > seg[LAST_INDEX]:
            seg[LAST_INDEX], seg[HAS_LAST_INDEX] = index, 1
        if not seg[HAS_LAST_DATA] or index > seg[LAST_DATA]:
            seg[LAST_DATA], seg[HAS_LAST_DATA] = index, 1
        if seg[NXT] < seg[LAST_INDEX]:
            rows = _close_through(seg[LAST_INDEX] - 1, rows, k, ctx)
    if seg[HAS_NEXT] and seg[HAS_LAST_INDEX]:
        rows = _close_through(seg[LAST_INDEX], rows, n, ctx)
    count = seg[N_ROWS]
    rows = tuple_head(rows, count)
    return rows, counts, refused, ctl_refused, dropouts


@njit(cache=True)
def tuple_head(rows: Any, count: int) -> Any:
    return rows[0][:count], rows[1][:count]
