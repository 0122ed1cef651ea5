"""Fault detection on the NQI, paper eqs. 18-20 (fdi_service/estimation/detection.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from fdi_service.estimation.detection import WindowedSum, chi2_table


def test_chi2_table_eq19_paper_threshold():
    table = chi2_table(0.05, 9)
    # Section 4: "the threshold value is taken to be 16.9" for N = 9, alpha = 0.05
    assert table[9] == pytest.approx(16.919, abs=1e-3)
    assert table[0] == np.inf
    for dof in range(1, 10):
        # P{chi2 > threshold} = alpha (eq. 19)
        assert chi2.sf(table[dof], dof) == pytest.approx(0.05, rel=1e-9)


def test_width_one_is_the_per_step_test_of_eq20():
    detector = WindowedSum.create(runs=1, widths=1, channels=3, probability=0.05)
    everyone = np.arange(1)
    threshold = chi2.isf(0.05, 3)
    for value, alarm in ((threshold - 1e-6, False), (threshold + 1e-6, True), (0.1, False)):
        detector.push(everyone, np.array([value]), np.array([3]))
        stat, thr, _ = detector.statistic(everyone)
        assert stat[0] == pytest.approx(value)
        assert thr[0] == pytest.approx(threshold)
        assert bool(stat[0] > thr[0]) is alarm


def test_width_one_threshold_follows_the_channels_present():
    detector = WindowedSum.create(runs=1, widths=1, channels=3, probability=0.05)
    detector.push(np.arange(1), np.array([4.0]), np.array([1]))
    _, thr, _ = detector.statistic(np.arange(1))
    assert thr[0] == pytest.approx(chi2.isf(0.05, 1))


def test_windowed_sum_by_hand_picks_the_width_nearest_alarm():
    detector = WindowedSum.create(runs=1, widths=(5, 2), channels=3, probability=0.01)
    assert detector.widths == (2, 5)
    everyone = np.arange(1)
    for value in (1.0, 1.0, 1.0, 1.0, 10.0):
        detector.push(everyone, np.array([value]), np.array([3]))
    stat, thr, _ = detector.statistic(everyone)
    short = (11.0, chi2.isf(0.005, 6))  # Bonferroni: 0.01 / 2 per width
    long = (14.0, chi2.isf(0.005, 15))
    expected = max(short, long, key=lambda pair: pair[0] / pair[1])
    assert (stat[0], thr[0]) == pytest.approx(expected)


def test_partial_window_uses_the_degrees_of_freedom_seen():
    detector = WindowedSum.create(runs=1, widths=50, channels=4, probability=1e-3)
    everyone = np.arange(1)
    detector.push(everyone, np.array([3.0]), np.array([4]))
    detector.push(everyone, np.array([2.0]), np.array([2]))
    stat, thr, _ = detector.statistic(everyone)
    assert stat[0] == pytest.approx(5.0)
    assert thr[0] == pytest.approx(chi2.isf(1e-3, 6))


def test_push_and_reset_touch_only_the_runs_given():
    detector = WindowedSum.create(runs=3, widths=3, channels=2, probability=0.01)
    detector.push(np.arange(3), np.array([1.0, 2.0, 3.0]), np.array([2, 2, 2]))
    detector.push(np.array([1]), np.array([10.0]), np.array([2]))
    stat, _, _ = detector.statistic(np.arange(3))
    np.testing.assert_allclose(stat, [1.0, 12.0, 3.0])
    detector.reset(np.array([2]))
    stat, thr, _ = detector.statistic(np.arange(3))
    np.testing.assert_allclose(stat, [1.0, 12.0, 0.0])
    assert thr[2] == np.inf


def test_false_alarm_rate_is_bounded_under_no_fault():
    # Under no fault the NQI of an optimal filter is chi2(N), white. The combined test of two
    # widths (Bonferroni) must alarm on at most `probability` of the steps, and on more than
    # one width's share (the widths are not redundant).
    rng = np.random.default_rng(7)
    runs, N, probability = 20000, 3, 0.05
    detector = WindowedSum.create(runs, (1, 6), N, probability)
    everyone = np.arange(runs)
    for _ in range(6):
        detector.push(everyone, rng.chisquare(N, runs), np.full(runs, N))
    stat, thr, _ = detector.statistic(everyone)
    rate = np.mean(stat > thr)
    assert probability / 2 < rate < probability + 0.005


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.floats(0.0, 100.0), min_size=1, max_size=30),
    st.lists(st.integers(1, 6), min_size=1, max_size=3),
    st.integers(0, 2**32 - 1),
)
def test_statistic_is_a_plain_window_sum(values, widths, seed):
    rng = np.random.default_rng(seed)
    dofs = rng.integers(0, 4, len(values))
    detector = WindowedSum.create(1, tuple(widths), 3, 0.01)
    for value, dof in zip(values, dofs, strict=True):
        detector.push(np.arange(1), np.array([value]), np.array([dof]))
    stat, thr, _ = detector.statistic(np.arange(1))
    candidates = []
    share = 0.01 / len(set(widths))
    for width in sorted(set(widths)):
        s = sum(values[-width:])
        d = int(sum(dofs[-width:]))
        candidates.append((s, chi2.isf(share, d) if d else np.inf))
    assert any(stat[0] == pytest.approx(s) and thr[0] == pytest.approx(t) for s, t in candidates)
    # The reported pair is the one closest to (or furthest over) its threshold.
    finite = [s / t for s, t in candidates if np.isfinite(t)]
    if finite and np.isfinite(thr[0]) and thr[0] > 0:
        assert stat[0] / thr[0] == pytest.approx(max(finite))
