"""Wire layouts of the dialect's messages, precomputed once from pymavlink's message classes.

The fast log path (fdi_service.ingest.tlog_fast) reads payloads straight from the bytes: it
needs each id's CRC_EXTRA and the payload as a numpy structured dtype (fields in wire order,
little-endian, packed). pymavlink's generated classes already carry that information
(``ordered_fieldnames``, ``lengths``, ``fieldtypes``, ``crc_extra``); nothing is hand-written.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

_NUMPY_TYPES = {
    "uint8_t": "u1",
    "int8_t": "i1",
    "uint16_t": "<u2",
    "int16_t": "<i2",
    "uint32_t": "<u4",
    "int32_t": "<i4",
    "uint64_t": "<u8",
    "int64_t": "<i8",
    "float": "<f4",
    "double": "<f8",
}
NO_CRC_EXTRA = -1  # an id the dialect does not know


@dataclass(frozen=True)
class Layout:
    """One message's payload on the wire."""

    msg_id: int
    name: str
    crc_extra: int
    dtype: np.dtype  # the full (untruncated) payload, fields in wire order

    @property
    def size(self) -> int:
        return self.dtype.itemsize

    def scalar(self, field: str) -> bool:
        """Is ``field`` a single number (what getattr on a pymavlink message gives a float of)?"""
        names = self.dtype.names or ()
        if field not in names:
            return False
        sub = self.dtype.fields[field][0]
        return sub.shape == () and sub.kind in "uif"


def _field_dtype(ctype: str, length: int) -> Any:
    if ctype == "char":
        return f"S{length}"
    base = _NUMPY_TYPES[ctype]
    return base if length == 1 else (base, (length,))


def layout_of(cls: Any) -> Layout:
    """The wire layout of one pymavlink message class."""
    ctype = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    order = cls.ordered_fieldnames
    lengths = cls.array_lengths  # in wire order, 0 for a single value
    formats = [_field_dtype(ctype[n], max(1, k)) for n, k in zip(order, lengths, strict=True)]
    dtype = np.dtype({"names": list(order), "formats": formats})
    if dtype.itemsize != cls.unpacker.size:  # would mean a type this table misreads
        raise ValueError(f"{cls.msgname}: layout {dtype.itemsize} B, pymavlink {cls.unpacker.size}")
    return Layout(int(cls.id), cls.msgname, int(cls.crc_extra), dtype)


@cache
def dialect_layouts(module: Any) -> dict[int, Layout]:
    """Layouts of every message of the dialect ``module``, by id."""
    return {msg_id: layout_of(cls) for msg_id, cls in module.mavlink_map.items()}


def crc_extra_table(layouts: dict[int, Layout]) -> np.ndarray:
    """CRC_EXTRA by message id (index), NO_CRC_EXTRA for ids the dialect does not know."""
    table = np.full(max(layouts) + 1, NO_CRC_EXTRA, dtype=np.int16)
    for msg_id, layout in layouts.items():
        table[msg_id] = layout.crc_extra
    return table
