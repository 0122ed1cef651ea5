"""The maximum-likelihood fit of the generalised extreme-value law behind the thresholds:
it recovers a known law, reaches the likelihood's maximum at least as well as scipy's generic
fit, and holds its shape in the bounds the way the thresholds need."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from fdi_service.identification.thresholds import (
    XI_MAX,
    fit_gev,
    gev_negative_log_likelihood,
    standard_errors,
)


def _nll(values: np.ndarray, location: float, scale: float, shape: float) -> float:
    """scipy's own negative log-likelihood (its c is -xi), to judge both fits by one rule."""
    return float(scipy.stats.genextreme.nnlf((-shape, location, scale), values))


def _scipy_bounded(values: np.ndarray) -> tuple[float, float, float]:
    """scipy's fit with the shape held in [0, XI_MAX] as the thresholds hold it: a fit below 0
    gives the Gumbel fit, one at or over XI_MAX the fit with xi = XI_MAX."""
    c, location, scale = scipy.stats.genextreme.fit(values)
    if -c < 0:
        location, scale = scipy.stats.gumbel_r.fit(values)
        return location, scale, 0.0
    if -c >= XI_MAX:
        _, location, scale = scipy.stats.genextreme.fit(values, f0=-XI_MAX)
        return location, scale, XI_MAX
    return location, scale, -c


@pytest.mark.parametrize("shape", [0.05, 0.2, 0.4])
def test_a_large_sample_gives_back_its_law_within_the_standard_error(shape: float) -> None:
    rng = np.random.default_rng(17)
    values = scipy.stats.genextreme.rvs(-shape, 10.0, 2.0, size=4000, random_state=rng)
    location, scale, fitted = fit_gev(values, 0.0, XI_MAX)
    errors = standard_errors(values, location, scale, fitted)
    for estimate, truth, error in zip(
        (location, scale, fitted), (10.0, 2.0, shape), errors, strict=True
    ):
        assert error < 0.1 * max(truth, 1.0)  # the sample is large enough to tell
        assert abs(estimate - truth) < 3.0 * error


def test_the_gradient_is_the_likelihoods() -> None:
    """Against differences of the likelihood, at xi = 0 and near it (one-sided in xi there:
    xi < 0 is outside the fit), where the derivative in xi uses its series."""
    values = scipy.stats.genextreme.rvs(-0.2, 1.0, 0.5, size=50, random_state=3)
    for shape in (0.0, 1e-7, 1e-3, 0.2):  # the values' own law has xi = 0.2
        point = np.array([1.0, math.log(0.5), shape])
        value, gradient = gev_negative_log_likelihood(values, *point)
        for i in range(3):
            step = np.zeros(3)
            step[i] = 1e-6
            up = gev_negative_log_likelihood(values, *(point + step))[0]
            if i == 2 and shape < 1e-6:
                assert gradient[i] == pytest.approx((up - value) / 1e-6, rel=1e-4)
                continue
            down = gev_negative_log_likelihood(values, *(point - step))[0]
            assert gradient[i] == pytest.approx((up - down) / 2e-6, rel=1e-5, abs=1e-6)
    assert gev_negative_log_likelihood(values, 10.0, 0.0, 0.5)[0] == math.inf  # 10 - 2 > min


@pytest.mark.parametrize("seed", range(12))
def test_the_fit_reaches_the_maximum_at_least_as_well_as_scipys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    size = int(rng.choice([30, 60, 200, 1000]))
    c = float(rng.uniform(-1.0, 0.5))  # bounded tails, Gumbel-like and heavier than XI_MAX
    values = scipy.stats.genextreme.rvs(c, 5.0, float(rng.uniform(0.5, 50)), size=size,
                                        random_state=rng)  # fmt: skip
    ours = fit_gev(values, 0.0, XI_MAX)
    assert 0.0 <= ours[2] <= XI_MAX
    assert _nll(values, *ours) <= _nll(values, *_scipy_bounded(values)) + 1e-9


def test_the_bounds_give_the_gumbel_fit_and_the_capped_one() -> None:
    rng = np.random.default_rng(5)
    bounded = rng.uniform(0.0, 10.0, size=300)  # xi < 0: the Gumbel fit
    location, scale, shape = fit_gev(bounded, 0.0, XI_MAX)
    assert shape == 0.0
    assert (location, scale) == pytest.approx(scipy.stats.gumbel_r.fit(bounded), rel=1e-7)
    wild = scipy.stats.genextreme.rvs(-1.0, 10.0, 2.0, size=300, random_state=rng)
    location, scale, shape = fit_gev(wild, 0.0, XI_MAX)  # xi near 1: held at XI_MAX
    assert shape == XI_MAX
    _, their_location, their_scale = scipy.stats.genextreme.fit(wild, f0=-XI_MAX)
    assert _nll(wild, location, scale, shape) <= _nll(wild, their_location, their_scale, XI_MAX)
    assert (location, scale) == pytest.approx((their_location, their_scale), rel=1e-3)
    fixed = fit_gev(wild, XI_MAX, XI_MAX)
    assert fixed == pytest.approx((location, scale, XI_MAX), rel=1e-7)


def test_the_fit_does_not_depend_on_the_units() -> None:
    """A statistic of 1e-5 (a whitened difference of nearly equal units) is fitted as the same
    law a million times larger would be; a generic fit that starts from unit scale is not."""
    values = scipy.stats.genextreme.rvs(-0.3, 2.0, 0.7, size=65, random_state=11)
    large = fit_gev(values, 0.0, XI_MAX)
    small = fit_gev(values * 1e-5, 0.0, XI_MAX)
    assert small == pytest.approx((large[0] * 1e-5, large[1] * 1e-5, large[2]), rel=1e-6)


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="all be equal"):
        fit_gev(np.full(20, 3.0), 0.0, XI_MAX)
    with pytest.raises(ValueError, match="shape_low"):
        fit_gev(np.arange(20.0), 0.4, 0.2)


def test_the_shapes_standard_error_is_the_spread_of_its_fits() -> None:
    """The observed information's standard error of the shape from one sample of 60 blocks,
    against the spread of the shapes fitted to many such samples of a known law (of shape 0.25,
    inside the bounds, so that no fit is clamped): the margin the thresholds add (fit_tail) is
    the size of the error a fit of that many blocks makes."""
    rng = np.random.default_rng(23)
    errors, fits = [], []
    for _ in range(30):
        values = scipy.stats.genextreme.rvs(-0.25, 10.0, 2.0, size=60, random_state=rng)
        location, scale, fitted = fit_gev(values, 0.0, 0.9)
        errors.append(standard_errors(values, location, scale, fitted)[2])
        fits.append(fitted)
    assert np.all(np.isfinite(errors))
    assert np.median(errors) == pytest.approx(np.std(fits), rel=0.3)
