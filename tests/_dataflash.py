"""A small writer of ArduPilot DataFlash (.bin) logs for tests: FMT records, FMTU records (whose
``#`` unit marks a type's instance field) and data records, as an autopilot writes them.

A record is ``0xA3 0x95 <type id>`` followed by the fields packed little-endian by the format
letters. Only the letters the tests use are known here; a log written with them reads back
with pymavlink's DFReader (the tests check that they do).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

HEAD = b"\xa3\x95"
FMT_ID = 0x80
FMTU_ID = 0xBF
#: DataFlash format letter -> struct letter (the ones this writer supports).
LETTERS = {"B": "B", "H": "H", "I": "I", "Q": "Q", "f": "f", "d": "d", "N": "16s", "n": "4s",
           "Z": "64s"}  # fmt: skip


@dataclass(frozen=True)
class Format:
    """One message type: its id, name, format letters and column names; ``units`` the FMTU
    unit letters (one per column, ``#`` on the instance field), or "" for no FMTU record."""

    type_id: int
    name: str
    letters: str
    columns: tuple[str, ...]
    units: str = ""

    def __post_init__(self) -> None:
        unknown = set(self.letters) - set(LETTERS)
        if unknown:
            raise ValueError(f"{self.name}: format letters {sorted(unknown)} not supported")
        if len(self.letters) != len(self.columns):
            raise ValueError(f"{self.name}: {len(self.letters)} letters, {self.columns}")
        if self.units and len(self.units) != len(self.columns):
            raise ValueError(f"{self.name}: units {self.units!r} do not match {self.columns}")

    @property
    def packing(self) -> str:
        return "<" + "".join(LETTERS[c] for c in self.letters)

    @property
    def length(self) -> int:
        return 3 + struct.calcsize(self.packing)


FMT = Format(FMT_ID, "FMT", "BBnNZ", ("Type", "Length", "Name", "Format", "Columns"))
FMTU = Format(FMTU_ID, "FMTU", "QBNN", ("TimeUS", "FmtType", "UnitIds", "MultIds"))


def _text(value: object) -> object:
    return value.encode("ascii") if isinstance(value, str) else value


class DataFlashWriter:
    """Collects records in order; :meth:`write` puts them in a file."""

    def __init__(self, formats: Sequence[Format]) -> None:
        self.formats = {f.name: f for f in formats}
        self._chunks: list[bytes] = []
        for fmt in (FMT, FMTU, *formats):
            self._record(FMT, fmt.type_id, fmt.length, fmt.name, fmt.letters, ",".join(fmt.columns))
        for fmt in formats:
            if fmt.units:
                self._record(FMTU, 0, fmt.type_id, fmt.units, "-" * len(fmt.columns))

    def add(self, name: str, **values: float) -> None:
        """One data record of message ``name``; every column must be given."""
        fmt = self.formats[name]
        missing = [c for c in fmt.columns if c not in values]
        if missing:
            raise ValueError(f"{name}: no value for {missing}")
        self._record(fmt, *(values[c] for c in fmt.columns))

    def _record(self, fmt: Format, *values: object) -> None:
        body = struct.pack(fmt.packing, *(_text(v) for v in values))
        self._chunks.append(HEAD + bytes([fmt.type_id]) + body)

    def write(self, path: Path) -> Path:
        path.write_bytes(b"".join(self._chunks))
        return path
