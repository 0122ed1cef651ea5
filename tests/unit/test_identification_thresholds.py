"""Thresholds for a stated false-alarm rate: an extreme-value fit of nominal block maxima put
where the known distribution of synthetic statistics says."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from fdi_service.evaluation.tail_calibration import true_rates
from fdi_service.identification.thresholds import (
    MIN_FIT_BLOCKS,
    XI_MAX,
    TailFit,
    block_maxima,
    fit_gev,
    fit_tail,
    standard_errors,
    threshold_for_rate,
)

BLOCK_S = 20.0


def _per_block(rate_per_hour: float) -> float:
    return rate_per_hour * BLOCK_S / 3600.0


def test_chi_square_statistics_get_the_threshold_their_law_gives() -> None:
    """A white chi-square(3) statistic at every step (the residual test of white residuals):
    P(block max > t) = 1 - F(t)^n, so the rate per hour at t is known exactly."""
    rng = np.random.default_rng(7)
    steps = 200  # 20 s at 0.1 s
    statistic = rng.chisquare(3, size=steps * 3000)
    maxima = block_maxima(statistic, np.ones(len(statistic), bool), steps)
    assert maxima.shape == (3000,)
    for rate in (0.1, 1.0):
        truth = scipy.stats.chi2.ppf((1.0 - _per_block(rate)) ** (1.0 / steps), 3)
        assert threshold_for_rate(maxima, BLOCK_S, rate) == pytest.approx(truth, rel=0.1)


def test_gumbel_and_heavy_tailed_maxima_get_their_quantile() -> None:
    rng = np.random.default_rng(3)
    gumbel = scipy.stats.gumbel_r.rvs(10.0, 2.0, size=2000, random_state=rng)
    truth = scipy.stats.gumbel_r.isf(_per_block(0.1), 10.0, 2.0)
    assert threshold_for_rate(gumbel, BLOCK_S, 0.1) == pytest.approx(truth, rel=0.05)
    heavy = scipy.stats.genextreme.rvs(-0.3, 10.0, 2.0, size=2000, random_state=rng)
    fit = fit_tail(heavy, BLOCK_S)
    assert fit.shape == pytest.approx(0.3, abs=0.08)
    truth = scipy.stats.genextreme.isf(_per_block(0.1), -0.3, 10.0, 2.0)
    assert fit.threshold(0.1) == pytest.approx(truth, rel=0.2)
    assert fit.rate_per_hour(fit.threshold(0.1)) == pytest.approx(0.1, rel=1e-6)


def test_a_bounded_tail_is_not_trusted_and_a_very_heavy_one_is_capped() -> None:
    rng = np.random.default_rng(5)
    bounded = rng.uniform(0.0, 10.0, size=500)  # a fitted xi < 0 would stop just over 10
    fit = fit_tail(bounded, BLOCK_S)
    assert fit.fitted_shape == 0.0 and 0.0 < fit.shape < 0.1  # Gumbel, and its error
    assert fit.threshold(0.1) > 15.0
    wild = scipy.stats.genextreme.rvs(-1.0, 10.0, 2.0, size=500, random_state=rng)
    assert fit_tail(wild, BLOCK_S).shape == 0.5


def test_blocks_mostly_zero_share_the_rate_by_how_often_they_are_positive() -> None:
    """Half the blocks without a statistic above zero (a frozen-output test while the output
    moves): P(max > t) = 0.5 x the positive blocks' tail."""
    rng = np.random.default_rng(11)
    positive = scipy.stats.gumbel_r.rvs(5.0, 1.0, size=1000, random_state=rng)
    maxima = np.r_[positive, np.zeros(1000)]
    truth = scipy.stats.gumbel_r.isf(_per_block(0.1) / 0.5, 5.0, 1.0)
    fit = fit_tail(maxima, BLOCK_S)
    assert fit.positive_fraction == 0.5 and fit.blocks == 2000
    assert fit.threshold(0.1) == pytest.approx(truth, rel=0.05)


def test_too_few_positive_blocks_give_the_floor_and_claim_no_rate() -> None:
    maxima = np.r_[np.zeros(50), np.linspace(1.0, 2.0, MIN_FIT_BLOCKS - 1)]
    fit = fit_tail(maxima, BLOCK_S)
    assert not fit.fitted and math.isnan(fit.rate_per_hour(30.0))
    assert threshold_for_rate(maxima, BLOCK_S, 0.1, floor=27.6) == 27.6
    assert threshold_for_rate(maxima, BLOCK_S, 0.1) == pytest.approx(4.0)  # 2 x the largest


def test_block_maxima_cut_each_segment_and_skip_untested_and_short_blocks() -> None:
    statistic = np.arange(30, dtype=float)
    statistic[10:13] = math.nan  # the test did not run at the start of the second block
    use = np.ones(30, bool)
    use[20] = False  # a segment boundary: 0-19, 21-29
    maxima = block_maxima(statistic, use, 10)
    np.testing.assert_array_equal(maxima, [9.0, 19.0, 29.0])  # 21-29: 9 steps >= half a block
    short = block_maxima(statistic, np.r_[np.ones(14, bool), np.zeros(16, bool)], 10)
    np.testing.assert_array_equal(short, [9.0])  # 10-13: 4 steps, under half a block
    untested = block_maxima(np.full(20, math.nan), np.ones(20, bool), 10)
    assert np.isnan(untested).all() and fit_tail(untested, BLOCK_S).blocks == 0
    columns = block_maxima(np.column_stack([statistic, -statistic]), use, 10)
    assert columns.shape == (3, 2)
    assert block_maxima(np.zeros((30, 0)), use, 10).shape == (3, 0)  # no test: blocks of none


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="rate_per_hour"):
        threshold_for_rate(np.ones(20), BLOCK_S, 0.0)
    with pytest.raises(ValueError, match="block_s"):
        fit_tail(np.ones(20), 0.0)
    with pytest.raises(ValueError, match="block_steps"):
        block_maxima(np.ones(20), np.ones(20, bool), 0)


def test_few_blocks_take_the_heaviest_tail_allowed_instead_of_estimating_it() -> None:
    rng = np.random.default_rng(2)
    few = scipy.stats.gumbel_r.rvs(10.0, 2.0, size=20, random_state=rng)
    fit = fit_tail(few, BLOCK_S)
    assert fit.shape == XI_MAX
    assert fit.threshold(0.1) > scipy.stats.gumbel_r.isf(_per_block(0.1), 10.0, 2.0)


def test_a_shape_fitted_from_some_tens_of_blocks_is_raised_by_its_standard_error() -> None:
    """A tail fitted from 40 blocks as a Gumbel one may be a heavier one the blocks cannot tell
    from it: the shape used is the fitted one plus its standard error, the location and scale
    fitted again with it, so the threshold is higher than the fitted law's own."""
    rng = np.random.default_rng(4)
    blocks = scipy.stats.gumbel_r.rvs(10.0, 2.0, size=40, random_state=rng)
    fit = fit_tail(blocks, BLOCK_S)
    location, scale, fitted = fit_gev(blocks, 0.0, XI_MAX)
    error = standard_errors(blocks, location, scale, fitted)[2]
    assert fit.fitted_shape == pytest.approx(fitted, rel=1e-9, abs=1e-12)
    assert 0.05 < error < 0.3 and fit.shape == pytest.approx(min(fitted + error, XI_MAX))
    assert (fit.location, fit.scale) == pytest.approx(fit_gev(blocks, fit.shape, fit.shape)[:2])
    plain = TailFit(location, scale, fitted, fit.positive_fraction, 40, fit.largest, BLOCK_S)
    assert fit.threshold(0.1) > plain.threshold(0.1)
    assert fit.rate_per_hour(fit.threshold(0.1)) == pytest.approx(0.1, rel=1e-6)
    as_fitted = fit_tail(blocks, BLOCK_S, shape_margin=0.0)  # [identify] shape_margin = 0
    assert (as_fitted.location, as_fitted.scale, as_fitted.shape) == pytest.approx(
        (location, scale, fitted), rel=1e-9, abs=1e-12
    )


def test_the_shapes_error_brings_new_flights_near_the_stated_rate() -> None:
    """The rate a threshold gives on new flights is the law's tail beyond it. Over 40 draws of
    70 blocks (about the 24 min of ALFA flight) of a known law of shape 0.15, the fitted law's
    own quantile is crossed on average many times as often as stated (the far tail grows
    steeply with the shape, which 70 blocks fix to about 0.1); with the shape's standard
    error added, about as often as stated, and never more often in any draw."""
    with_error = true_rates(0.15, 70, draws=40, seed=0)
    without = true_rates(0.15, 70, draws=40, seed=0, margin=0.0)
    assert np.mean(with_error) < 2.0 and np.mean(without) > 4.0 * np.mean(with_error)
    assert np.all(with_error <= without * (1.0 + 1e-9))  # equal where the shape is at the cap


def test_the_calibration_table_takes_its_block_counts_and_rate(capsys):
    from fdi_service.evaluation import tail_calibration

    argv = ["--draws", "3", "--blocks", "15,25", "--rate", "0.001", "--margins", "1"]
    assert tail_calibration.main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("true false-alarm rate / stated (0.001 per flight hour), 3 draws")
    rows = [line.split() for line in out[2:]]
    assert [(row[0], row[1]) for row in rows] == [
        (f"{shape:.2f}", blocks) for blocks in ("15", "25") for shape in tail_calibration.SHAPES
    ]
    with pytest.raises(SystemExit):
        tail_calibration.main(["--blocks", "0"])
    assert "--blocks must be at least 1" in capsys.readouterr().err
