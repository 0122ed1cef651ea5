"""The fast .tlog path: the wanted messages of a log as numpy columns, no message objects.

:func:`read_frames` runs the compiled scan (tlog_scan) over the bytes and then copies each
wanted frame's payload into a zero-padded row of its message's structured dtype (layouts), as
pymavlink pads a MAVLink 2 payload whose trailing zeros were truncated. The result keeps the
arrival order (``ids``, ``rows``) beside one table per message id. Counters are those of
:class:`~fdi_service.ingest.tlog.TlogStats`.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

# isort: off
import fdi_service.estimation.kernels  # noqa: F401 -- sets numba's cache dir before numba loads
from numba import njit

# isort: on

from fdi_service.ingest.layouts import Layout, crc_extra_table, dialect_layouts
from fdi_service.ingest.tlog_scan import STAT_NAMES, STX_V1, scan


@dataclass(frozen=True)
class LogFrames:
    """The wanted, valid frames of one log, in file order."""

    ids: np.ndarray  # message id per frame
    rows: np.ndarray  # its row in tables[id]
    stamps_s: np.ndarray  # the .tlog stamp, s (outside the CRC: may be corrupt)
    src_system: np.ndarray
    src_component: np.ndarray
    tables: dict[int, np.ndarray]  # message id -> structured array of its payloads
    layouts: dict[int, Layout]
    stats: dict[str, int]

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@njit(cache=True)
def _payloads(buf: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """The payloads of the frames at ``starts``, cut or zero-padded to ``size`` bytes."""
    out = np.zeros((starts.shape[0], size), np.uint8)
    for k in range(starts.shape[0]):
        start = starts[k]
        head = 6 if buf[start] == STX_V1 else 10
        length = min(np.int64(buf[start + 1]), size)
        for i in range(length):  # not a slice assignment: no shape-error message to compile
            out[k, i] = buf[start + head + i]
    return out


def _wanted_mask(layouts: dict[int, Layout], wanted_ids: Collection[int]) -> np.ndarray:
    mask = np.zeros(max(layouts) + 1, dtype=np.bool_)
    for msg_id in wanted_ids:
        mask[msg_id] = True
    return mask


def read_frames(data: Any, module: Any, wanted_ids: Collection[int]) -> LogFrames:
    """Scan the .tlog bytes ``data`` (any buffer) for the ``wanted_ids`` of dialect ``module``."""
    layouts = dialect_layouts(module)
    buf = np.frombuffer(data, dtype=np.uint8) if len(data) else np.zeros(0, np.uint8)
    starts, ids, stamps, counts = scan(buf, _wanted_mask(layouts, wanted_ids), _crc(layouts))
    rows = np.zeros(ids.shape[0], dtype=np.int64)
    tables: dict[int, np.ndarray] = {}
    for msg_id in np.unique(ids):
        where = np.flatnonzero(ids == msg_id)
        rows[where] = np.arange(where.shape[0])
        layout = layouts[int(msg_id)]
        tables[int(msg_id)] = _payloads(buf, starts[where], layout.size).view(layout.dtype)[:, 0]
    v1 = buf[starts] == STX_V1
    return LogFrames(
        ids=ids,
        rows=rows,
        stamps_s=stamps.astype(np.float64) * 1e-6,
        src_system=np.where(v1, buf[starts + 3], buf[starts + 5]),
        src_component=np.where(v1, buf[starts + 4], buf[starts + 6]),
        tables=tables,
        layouts=layouts,
        stats=dict(zip(STAT_NAMES, (int(c) for c in counts), strict=True)),
    )


_CRC_TABLES: dict[int, np.ndarray] = {}


def _crc(layouts: dict[int, Layout]) -> np.ndarray:
    key = id(layouts)  # dialect_layouts caches one dict per dialect module
    if key not in _CRC_TABLES:
        _CRC_TABLES[key] = crc_extra_table(layouts)
    return _CRC_TABLES[key]
