"""The tests' comparison of results computed two ways (tests/_compare.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from _compare import assert_close, assert_equal, assert_same


@dataclass
class Score:
    step: int | None
    channel: str
    rmse: float


def test_floats_agree_to_the_tolerance_and_the_rest_exactly():
    got = {"a": [Score(3, "q", 0.19749856185786346)], "n": np.int64(4), "x": np.array([1.0])}
    want = {"a": [Score(3, "q", 0.1974985618578635)], "n": 4, "x": np.array([1.0 + 1e-15])}
    assert_same(got, want)
    assert_same([math.nan, math.inf, None], [math.nan, math.inf, None])


@pytest.mark.parametrize(
    ("got", "want", "where"),
    [
        (Score(3, "q", 0.2), Score(4, "q", 0.2), "result.step"),
        (Score(3, "q", 0.2), Score(3, "p", 0.2), "result.channel"),
        (Score(3, "q", 0.2), Score(3, "q", 0.2 * (1 + 1e-6)), "result.rmse"),
        ({"a": 1}, {"b": 1}, "keys"),
        ([1, 2], [1, 2, 3], "length"),
        (1, 1.0, "result"),  # a count is not a number that happens to be equal
        (True, 1, "result"),
        (np.array([1, 2]), np.array([1, 3]), "result"),
        (np.array([1.0, math.nan]), np.array([1.0, 2.0]), "result"),
        (math.inf, -math.inf, "result"),
    ],
)
def test_a_difference_is_named(got, want, where):
    with pytest.raises(AssertionError, match=where):
        assert_same(got, want)


@pytest.mark.parametrize(
    ("got", "want"),
    [
        ([1.0, 2.0], [1.0, 2.0 + 1e-7]),
        ([np.nan, np.inf, -np.inf], [np.nan, np.inf, -np.inf]),
        ([[0.0, 1e-10]], [[1e-10, 0.0]]),  # the absolute tolerance
        (3.0, [3.0, 3.0]),  # broadcast, as assert_allclose takes it
    ],
)
def test_assert_close_passes_what_assert_allclose_passes(got, want):
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    assert_close(got, want, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    ("got", "want"),
    [
        ([1.0, 2.0], [1.0, 2.001]),
        ([np.nan, 1.0], [1.0, 1.0]),
        ([np.inf], [-np.inf]),
        ([1.0, 1.0, 1.0], [1.0, 1.0]),
    ],
)
def test_assert_close_fails_what_assert_allclose_fails(got, want):
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    with pytest.raises(AssertionError):
        assert_close(got, want, rtol=1e-6, atol=1e-9)


def test_assert_equal_is_assert_array_equal():
    a = np.array([[1.0, np.nan], [2.0, 3.0]])
    assert_equal(a, a.copy())  # NaN where the other has NaN
    with pytest.raises(AssertionError):
        assert_equal(a, a.T)
