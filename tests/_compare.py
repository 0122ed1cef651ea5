"""Comparing results computed two ways: decisions exactly, numbers to a tolerance.

The compiled kernels sum with ``fastmath={"reassoc", "contract"}``, so a sum's order (and its
last bits) follows the CPU's vector width and the batch width. A test that compares a whole
result across code paths, CPUs or batch sizes therefore needs: integers, strings, booleans,
``None`` and the structure (keys, lengths, types of decision) equal, and floats equal to a
relative tolerance. :func:`assert_same` walks a nested result and does that.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

RTOL = 1e-9  # a few thousand rounding errors of a float64 sum, far below any decision margin
ATOL = 1e-12


def assert_same(
    got: Any, want: Any, rtol: float = RTOL, atol: float = ATOL, where: str = "result"
) -> None:
    """Assert ``got`` equals ``want``: exact for everything but floats, close for floats.

    Walks mappings (same keys), sequences (same length), dataclasses (field by field) and numpy
    arrays (same shape; float arrays to the tolerance with NaN equal to NaN, the rest exactly).
    ``where`` names the part that differs in the message.
    """
    if dataclasses.is_dataclass(got) and not isinstance(got, type):
        assert type(got) is type(want), f"{where}: {type(got)} != {type(want)}"
        for field in dataclasses.fields(got):
            name = field.name
            assert_same(getattr(got, name), getattr(want, name), rtol, atol, f"{where}.{name}")
    elif isinstance(got, Mapping):
        assert isinstance(want, Mapping), f"{where}: a mapping against {type(want)}"
        assert list(got) == list(want), f"{where}: keys {list(got)} != {list(want)}"
        for key in got:
            assert_same(got[key], want[key], rtol, atol, f"{where}[{key!r}]")
    elif isinstance(got, np.ndarray) or isinstance(want, np.ndarray):
        _assert_same_array(np.asarray(got), np.asarray(want), rtol, atol, where)
    elif isinstance(got, (list, tuple)):
        assert isinstance(want, (list, tuple)), f"{where}: a sequence against {type(want)}"
        assert len(got) == len(want), f"{where}: length {len(got)} != {len(want)}"
        for i, (a, b) in enumerate(zip(got, want, strict=True)):
            assert_same(a, b, rtol, atol, f"{where}[{i}]")
    elif _is_float(got) or _is_float(want):
        assert _is_float(got) and _is_float(want), f"{where}: {got!r} against {want!r}"
        assert _close(float(got), float(want), rtol, atol), f"{where}: {got!r} != {want!r}"
    else:
        assert _kind(got) == _kind(want), f"{where}: {type(got)} != {type(want)}"
        assert got == want, f"{where}: {got!r} != {want!r}"


def _is_float(value: Any) -> bool:
    return isinstance(value, (float, np.floating))


def _kind(value: Any) -> type:
    """The type a decision is compared by (a numpy integer counts as an int, an enum as itself)."""
    if isinstance(value, enum.Enum):
        return type(value)
    if isinstance(value, (bool, np.bool_)):
        return bool
    if isinstance(value, (int, np.integer)):
        return int
    return type(value)


def _close(a: float, b: float, rtol: float, atol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= atol + rtol * abs(b)


def _assert_same_array(got: np.ndarray, want: np.ndarray, rtol: float, atol: float, where: str):
    assert got.shape == want.shape, f"{where}: shape {got.shape} != {want.shape}"
    if got.dtype.kind in "fc" or want.dtype.kind in "fc":
        assert got.dtype.kind in "fc" and want.dtype.kind in "fc", f"{where}: dtypes differ"
        np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, err_msg=where)
    else:
        np.testing.assert_array_equal(got, want, err_msg=where)


def assert_close(actual: Any, desired: Any, rtol: float, atol: float = 0.0) -> None:
    """``np.testing.assert_allclose(actual, desired, rtol, atol)`` at a tenth of its cost a call,
    for the comparisons made at every step of a loop: a float array of the same shape within
    ``atol + rtol * |desired|`` everywhere (or equal where it is NaN or infinite) passes at once;
    anything else is left to ``assert_allclose`` itself, which decides and says what differs."""
    a, b = np.asarray(actual), np.asarray(desired)
    if a.shape == b.shape and a.dtype == b.dtype == np.float64:
        with np.errstate(invalid="ignore"):  # inf - inf: the equal infinities pass below
            within = np.isfinite(b) & (np.abs(a - b) <= atol + rtol * np.abs(b))
        if within.all() or (within | (a == b) | (np.isnan(a) & np.isnan(b))).all():
            return
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=atol)


def assert_equal(actual: np.ndarray, desired: np.ndarray) -> None:
    """``np.testing.assert_array_equal`` at a tenth of its cost a call: arrays equal element
    by element pass at once; anything else (NaN included) is left to it."""
    if not np.array_equal(actual, desired):
        np.testing.assert_array_equal(actual, desired)
