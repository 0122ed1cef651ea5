"""Typed, ranged reads of one parsed TOML file; every refusal names the dotted key and the file.

Used by :mod:`fdi_service.model.airframe`. Errors are :class:`fdi_service.config.ConfigError`
(key, value, what is allowed); a missing key reads as the value ``"<missing>"``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from fdi_service.config import ConfigError

MISSING = "<missing>"


class FileChecker:
    """Checks values of one file; every error names the dotted key and the file."""

    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, key: str, value: object, allowed: str) -> ConfigError:
        return ConfigError(key, value, f"{allowed} (airframe file {self.source})")

    def keys(self, table: Mapping, prefix: str, required: tuple[str, ...], optional=()) -> None:
        known = set(required) | set(optional)
        for key in table:
            if key not in known:
                raise self.error(
                    prefix + key, table[key], f"unknown key; known: {', '.join(sorted(known))}"
                )
        for key in required:
            if key not in table:
                raise self.error(prefix + key, MISSING, "required key is missing")

    def table(self, doc: Mapping, key: str, prefix: str = "") -> Mapping:
        if key not in doc:
            raise self.error(prefix + key, MISSING, "required table is missing")
        value = doc[key]
        if not isinstance(value, Mapping):
            raise self.error(prefix + key, value, "must be a table")
        return value

    def number(self, table: Mapping, key: str, prefix: str, lo=None, hi=None, open_lo=False):
        value = table.get(key, MISSING)
        full = prefix + key
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(full, value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(full, value, "must be finite")
        if lo is not None and (value <= lo if open_lo else value < lo):
            raise self.error(full, value, f"must be {'>' if open_lo else '>='} {lo:g}")
        if hi is not None and value > hi:
            raise self.error(full, value, f"must be <= {hi:g}")
        return value

    def integer(self, table: Mapping, key: str, prefix: str, lo: int, hi: int) -> int:
        value = table.get(key, MISSING)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self.error(prefix + key, value, f"must be an integer in {lo}..{hi}")
        return value

    def choice(self, table: Mapping, key: str, allowed: tuple[str, ...], prefix: str) -> str:
        value = table.get(key, MISSING)
        if value not in allowed:
            raise self.error(prefix + key, value, f"must be one of {', '.join(map(repr, allowed))}")
        return value

    def text(self, table: Mapping, key: str, prefix: str) -> str:
        value = table.get(key, MISSING)
        if not isinstance(value, str) or not value.strip():
            raise self.error(prefix + key, value, "must be a non-empty string")
        return value

    def names(self, value: object, key: str, count: int) -> tuple[str, ...]:
        ok = isinstance(value, list) and all(isinstance(v, str) and v for v in value)
        if not ok or len(value) != count or len(set(value)) != count:
            raise self.error(key, value, f"must be a list of {count} distinct names")
        return tuple(value)

    def matrix(
        self, value: object, key: str, shape: tuple[int | None, int | None], why: str = ""
    ) -> np.ndarray:
        rows, cols = shape
        want = f"{rows if rows else 'n'} x {cols if cols else 'm'}"
        if not (isinstance(value, list) and value and all(isinstance(r, list) for r in value)):
            raise self.error(key, value, f"must be a non-empty list of rows ({want} numbers)")
        widths = {len(r) for r in value}
        flat = [x for r in value for x in r]
        if len(widths) != 1 or any(
            isinstance(x, bool) or not isinstance(x, int | float) for x in flat
        ):
            raise self.error(key, value, f"must be a rectangular matrix of numbers ({want})")
        arr = np.array(value, dtype=float)
        if (rows and arr.shape[0] != rows) or (cols and arr.shape[1] != cols):
            because = f" ({why})" if why else ""
            raise self.error(key, f"{arr.shape[0]} x {arr.shape[1]}", f"must be {want}{because}")
        if not np.all(np.isfinite(arr)):
            raise self.error(key, value, "must contain finite numbers only")
        return arr
