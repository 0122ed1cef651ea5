"""Thresholds for a stated false-alarm rate per flight hour, from an extreme-value fit.

A test raises a false alarm when its nominal statistic crosses the threshold. Over a block of
``block_s`` seconds of flight that happens when the block's maximum does, so the rate per
flight hour is P(block maximum > threshold) x 3600 / block_s. Block maxima follow a
generalised extreme-value law (Fisher-Tippett-Gnedenko), so the maxima of the nominal blocks,
across all nominal segments of all flights, are fitted by one (maximum likelihood,
:func:`fit_gev`) and the threshold is its quantile for the rate asked. This extrapolates
the tail from the whole body of nominal flight instead of scaling the one largest value seen,
which the next flight is likely to exceed.

The shape xi of the law decides how far the tail reaches. A chi-square statistic of white
Gaussian residuals has xi = 0 (Gumbel); the real statistics are heavier (on ALFA's Carbon Z
the maximum-likelihood xi is 0.2-0.9: the identified models miss some nominal manoeuvres), and
a Gumbel fit there put thresholds that a held-out flight crossed. xi is therefore fitted, but
kept in [0, XI_MAX]: a fitted bounded tail (xi < 0) would put the threshold just over the
largest value seen, and xi over 0.5 (a statistic of infinite variance) comes from a few large
blocks out of some tens, where the estimate's own error is about 0.2. With fewer than
MIN_SHAPE_BLOCKS positive blocks the shape is not estimated at all but taken as XI_MAX, the
heaviest tail allowed (a test with little data, such as the airspeed's where only some flights
have a pitot, gets the more cautious threshold, not the one a few blocks happen to suggest).

The fitted shape is itself uncertain, and a threshold, a far quantile, grows steeply with it
(each 0.1 of shape about doubles the quantile crossed once in 1e5 blocks). From the 40-70
blocks of an owner's flights its standard error is 0.10-0.15, and the fitted law's own
quantile is crossed on new data more often than it states: averaged over 150 draws of 70
blocks of a known law, 1.1, 12.7 and 14.4 times the stated rate for a shape of 0, 0.15 and 0.3
(1.6, 16.7 and 24.2 times from 40 blocks; evaluation.tail_calibration). So the shape used is
the fitted one plus SHAPE_SE_MARGIN standard errors (the observed information,
:func:`standard_errors`), at most XI_MAX, with the location and scale fitted again for it;
over the same draws the rate is then 0.0, 1.2 and 2.8 times the stated one from 70 blocks
(0.0, 0.7 and 2.8 from 40). A large sample keeps its own law: the error shrinks as one over
the root of the blocks.

Many tests are zero in most blocks (the frozen-output test has no statistic while the output
moves): the law is fitted to the blocks whose maximum is positive, and the probability of a
positive block multiplies it. A test with fewer than MIN_FIT_BLOCKS positive blocks has no tail
to fit: its threshold is FEW_BLOCKS_MARGIN times its largest value, or the floor the caller
gives (the test's chi-square value), whichever is larger, and no rate is claimed for it.

The hyper-parameters: the block length (BLOCK_S: several times the tests' memory, 0.3-2 s, so
the blocks' maxima are nearly independent, and short enough to give some tens of blocks from
half an hour of flight), XI_MAX, and the rate, the user's (IdentifyOptions.false_alarms_per_hour,
shared evenly among the tests).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

BLOCK_S = 20.0  # s of flight per block
XI_MAX = 0.5  # the largest shape of the extreme-value law fitted (see the module doc)
SHAPE_SE_MARGIN = 1.0  # standard errors added to the fitted shape (identify.shape_margin)
HESSIAN_STEP = 1e-5  # of the standardised law's parameters, for the observed information
MIN_BLOCK_FRACTION = 0.5  # a block at a segment's end counts if it has half the steps
MIN_FIT_BLOCKS = 10  # positive block maxima a fit of location and scale needs
MIN_SHAPE_BLOCKS = 30  # and one of the shape too; with fewer, the shape is XI_MAX
FEW_BLOCKS_MARGIN = 2.0  # with fewer: this times the largest value seen (over the floor)
SECONDS_PER_HOUR = 3600.0
EULER_GAMMA = 0.5772156649015329
LEAST_LOG_SCALE = math.log(1e-8)  # of the fit's scale over the values' standard deviation


def block_maxima(statistic: np.ndarray, use: np.ndarray, block_steps: int) -> np.ndarray:
    """Per block of ``block_steps`` consecutive used steps (a run of ``use`` cut into blocks),
    the largest finite statistic; a block with no finite value (the test did not run) gives
    none, so it counts no exposure either. ``statistic`` is steps or steps x columns."""
    if block_steps < 1:
        raise ValueError(f"block_steps must be at least 1, not {block_steps}")
    values = np.asarray(statistic, dtype=float)
    values = values[:, None] if values.ndim == 1 else values
    edges = np.flatnonzero(np.diff(np.r_[0, np.asarray(use, dtype=int), 0]))
    rows = []
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        for first in range(start, end, block_steps):
            last = min(first + block_steps, end)
            if last - first < MIN_BLOCK_FRACTION * block_steps:
                continue
            rows.append(_nanmax(values[first:last]))
    out = np.array(rows, dtype=float).reshape(len(rows), values.shape[1])  # no column: none
    return out[:, 0] if np.ndim(statistic) == 1 else out


def _nanmax(block: np.ndarray) -> np.ndarray:
    finite = np.isfinite(block)
    filled = np.where(finite, block, -np.inf)
    return np.where(finite.any(axis=0), filled.max(axis=0), np.nan)


@dataclass(frozen=True)
class TailFit:
    """An extreme-value law (location, scale, shape xi >= 0) of the positive block maxima and
    how often a block has a positive maximum; ``scale`` is NaN where too few blocks were
    positive to fit one. ``shape`` is the one the thresholds use, ``fitted_shape`` the
    maximum-likelihood one it came from (NaN where the shape was not estimated)."""

    location: float
    scale: float
    shape: float
    positive_fraction: float
    blocks: int
    largest: float
    block_s: float
    fitted_shape: float = math.nan

    @property
    def fitted(self) -> bool:
        return math.isfinite(self.scale)

    def rate_per_hour(self, threshold: float) -> float:
        """Expected false alarms per flight hour at ``threshold``."""
        if not self.blocks or not threshold > 0:
            return math.inf if self.blocks else 0.0
        if not math.isfinite(threshold):
            return 0.0
        if not self.fitted:
            return math.nan  # no tail to read a rate from (see the module doc)
        import scipy.stats  # here, not at the top: the daemon imports this module, not the fit

        tail = float(scipy.stats.genextreme.sf(threshold, -self.shape, self.location, self.scale))
        return self.positive_fraction * tail * SECONDS_PER_HOUR / self.block_s

    def threshold(self, rate_per_hour: float, floor: float = 0.0) -> float:
        """The statistic crossed on average ``rate_per_hour`` times per flight hour, never below
        ``floor`` (the test's own least threshold: what white noise alone would need)."""
        if not self.fitted:
            return max(FEW_BLOCKS_MARGIN * self.largest, floor)
        per_block = rate_per_hour * self.block_s / SECONDS_PER_HOUR / self.positive_fraction
        if per_block >= 1.0:
            return max(0.0, floor)
        import scipy.stats

        quantile = scipy.stats.genextreme.isf(per_block, -self.shape, self.location, self.scale)
        return max(float(quantile), floor)


def fit_tail(maxima: np.ndarray, block_s: float, shape_margin: float = SHAPE_SE_MARGIN) -> TailFit:
    """The extreme-value fit of the block maxima (NaN ones dropped: blocks the test did not
    run in), its shape held in [0, XI_MAX]: a fitted xi below 0 gives the Gumbel fit (xi = 0),
    one at or over XI_MAX the fit of location and scale with xi = XI_MAX; then the shape
    raised by ``shape_margin`` of its standard errors (at most to XI_MAX) and the location and
    scale fitted again with it (see the module doc)."""
    if not block_s > 0:
        raise ValueError(f"block_s must be positive, not {block_s}")
    values = np.asarray(maxima, dtype=float)
    values = values[np.isfinite(values)]
    positive = values[values > 0]
    largest = float(values.max()) if len(values) else 0.0
    fraction = len(positive) / len(values) if len(values) else 0.0
    if len(positive) < MIN_FIT_BLOCKS or np.ptp(positive) == 0:
        return TailFit(math.nan, math.nan, math.nan, fraction, len(values), largest, block_s)
    if len(positive) >= MIN_SHAPE_BLOCKS:
        location, scale, shape = fit_gev(positive, 0.0, XI_MAX)
        fitted = shape
        if shape_margin > 0:
            error = standard_errors(positive, location, scale, shape)[2]
            cautious = min(XI_MAX, shape + shape_margin * error)
            if cautious > shape:  # the location and scale that go with that shape
                location, scale, shape = fit_gev(positive, cautious, cautious)
    else:
        location, scale, shape = fit_gev(positive, XI_MAX, XI_MAX)
        fitted = math.nan
    return TailFit(location, scale, shape, fraction, len(values), largest, block_s, fitted)


def standard_errors(
    values: np.ndarray, location: float, scale: float, shape: float
) -> tuple[float, float, float]:
    """The standard errors of a fitted (location, scale, shape xi) from the observed
    information (Coles 2001, section 3.3.3): the inverse of the negative log-likelihood's
    Hessian in (location, log scale, xi) at the fit, by central differences of its analytic
    gradient (forward in xi at xi = 0, where the likelihood stops), on the standardised values.
    Infinite where that Hessian is not positive definite (the values do not tell the law)."""
    x = np.asarray(values, dtype=float)
    centre, spread = float(np.mean(x)), float(np.std(x))
    x = (x - centre) / spread
    point = np.array([(location - centre) / spread, math.log(scale / spread), shape])
    columns = []
    for k in range(3):
        up, down = point.copy(), point.copy()
        up[k] += HESSIAN_STEP
        down[k] -= HESSIAN_STEP if k < 2 or shape >= HESSIAN_STEP else 0.0
        difference = gev_negative_log_likelihood(x, *up)[1]
        difference -= gev_negative_log_likelihood(x, *down)[1]
        columns.append(difference / (up[k] - down[k]))
    hessian = np.array(columns)
    hessian = (hessian + hessian.T) / 2.0
    if not np.all(np.isfinite(hessian)) or np.any(np.linalg.eigvalsh(hessian) <= 0):
        return math.inf, math.inf, math.inf
    variance = np.diag(np.linalg.inv(hessian))
    errors = np.sqrt(np.where(variance > 0, variance, math.inf))
    # back in the values' units: d location = spread d location', d scale = scale d log scale
    return float(errors[0] * spread), float(errors[1] * scale), float(errors[2])


def gev_negative_log_likelihood(
    values: np.ndarray, location: float, log_scale: float, shape: float
) -> tuple[float, np.ndarray]:
    """The generalised extreme-value law's negative log-likelihood of ``values`` and its
    gradient in (location, log scale, shape xi), for xi >= 0; +inf outside the support.

    With y = (x - location) / scale and z = 1 + xi y, the law's distribution function is
    exp(-t), t = z^(-1/xi) (t = exp(-y) at xi = 0), so the negative log-likelihood is
    n log scale + sum(log z + h + t) with h = log(z) / xi = -log t. The derivative of h in xi,
    (xi y / z - log z) / xi^2, loses its digits to cancellation for small xi y: there its
    series, y^2 sum_k (-1)^(k+1) (k - 1) / k (xi y)^(k-2), is used instead.
    """
    y = (values - location) / math.exp(log_scale)
    u = shape * y
    z = 1.0 + u
    if shape < 0 or not np.all(z > 0):
        return math.inf, np.full(3, np.nan)
    log_z = np.log1p(u)
    h = log_z / shape if shape > 0 else y
    t = np.exp(-h)
    value = len(values) * log_scale + float(np.sum(log_z + h + t))
    q = (1.0 + shape - t) / z  # d(log z + h + t) / dy
    small = np.abs(u) < 1e-3
    series = y * y * (-1 / 2 + u * (2 / 3 + u * (-3 / 4 + u * (4 / 5 - u * 5 / 6))))
    with np.errstate(divide="ignore", invalid="ignore"):
        direct = (u / z - log_z) / (shape * shape)
    dh = np.where(small, series, direct)
    scale = math.exp(log_scale)
    gradient = np.array(
        [
            -float(np.sum(q)) / scale,
            len(values) - float(np.sum(q * y)),
            float(np.sum(y / z + (1.0 - t) * dh)),
        ]
    )
    return value, gradient


def fit_gev(values: np.ndarray, shape_low: float, shape_high: float) -> tuple[float, float, float]:
    """The maximum-likelihood (location, scale, shape xi) of the generalised extreme-value law
    of ``values``, xi held in [shape_low, shape_high] (0 <= shape_low <= shape_high).

    The likelihood is maximised over (location, log scale, xi) of the standardised values by
    a truncated Newton search with bounds (scipy's TNC) on the analytic gradient
    (:func:`gev_negative_log_likelihood`), from the Gumbel law of the values' mean and variance
    and from the probability-weighted-moment estimate (Hosking, Wallis and Wood 1985), the
    better of the two kept: the likelihood of a three-parameter extreme-value law may have
    more than one maximum. Where the best shape is outside the bounds (a bounded tail, or one
    heavier than XI_MAX), the maximum found is on the bound: the fit of location and scale with
    xi at the bound, which is what the bounds are for.
    """
    if not 0 <= shape_low <= shape_high:
        raise ValueError(f"need 0 <= shape_low <= shape_high, got {shape_low}, {shape_high}")
    x = np.asarray(values, dtype=float)
    centre, spread = float(np.mean(x)), float(np.std(x))
    if not spread > 0:
        raise ValueError("the values must not all be equal")
    x = (x - centre) / spread
    starts = [_feasible(x, *_gumbel_start(x), shape_low)]
    if shape_high > shape_low and len(x) >= 3:  # the moments need three values
        pwm = _pwm_start(x)
        starts.append(_feasible(x, pwm[0], pwm[1], min(max(pwm[2], shape_low), shape_high)))
    best = None
    for start in starts:
        result = _minimise(x, start, shape_low, shape_high)
        if best is None or result[0] < best[0]:
            best = result
    _, (location, log_scale, shape) = best
    return centre + spread * location, spread * math.exp(log_scale), shape


def _minimise(
    x: np.ndarray, start: tuple[float, float, float], shape_low: float, shape_high: float
) -> tuple[float, tuple[float, float, float]]:
    """One bounded truncated Newton run from ``start`` (location, log scale, xi): its value and
    point. TNC, not L-BFGS-B: L-BFGS-B calls BLAS on its few numbers, and OpenBLAS's threads,
    where a process has not been held to one (fdi_service.threads), made it ten times slower
    on a loaded machine.

    The location is replaced by v, the value of h = log(z) / xi at the smallest value x_min
    (h = y at xi = 0): location = x_min - scale (e^(xi v) - 1) / xi. Every (v, log scale, xi)
    is then a law whose support holds all the values (z at x_min is e^(xi v) > 0), so no step
    of the search leaves the support, where the likelihood is zero and a line search fails.
    Should the search stop short all the same (an overflow far from the maximum),
    Nelder-Mead continues from where it stopped. The scale is kept over e^LEAST_LOG_SCALE of
    the values' spread: a statistic that is rounding noise takes a few values, many times
    each, and the likelihood of such ties grows without bound as the scale goes to 0.
    """
    import scipy.optimize

    fixed = shape_low == shape_high
    x_min = float(np.min(x))

    def objective(q: np.ndarray) -> tuple[float, np.ndarray]:
        shape = shape_low if fixed else float(q[2])
        value, gradient = _in_endpoint_terms(x, x_min, float(q[0]), float(q[1]), shape)
        return value, gradient[: len(q)]

    location, log_scale, shape = start
    gap = (x_min - location) / math.exp(log_scale)
    v = math.log1p(shape * gap) / shape if shape > 0 else gap
    q0 = np.array([v, log_scale] if fixed else [v, log_scale, shape])
    bounds = [(None, None), (LEAST_LOG_SCALE, None)]
    bounds += [] if fixed else [(shape_low, shape_high)]
    options = {"ftol": 0.0, "xtol": 0.0, "gtol": 1e-10, "maxfun": 1000}
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        result = scipy.optimize.minimize(
            objective, q0, jac=True, method="TNC", bounds=bounds, options=options
        )
        if not (result.success or _stationary(objective, result.x, bounds, len(x))):
            result = scipy.optimize.minimize(
                lambda q: objective(q)[0],
                result.x if math.isfinite(result.fun) else q0,
                method="Nelder-Mead",
                bounds=bounds,
                options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 5000},
            )
    v, log_scale = float(result.x[0]), float(result.x[1])
    shape = shape_low if fixed else float(result.x[2])
    location = x_min - math.exp(log_scale) * _expm1_over(shape, v)[0]
    return float(result.fun), (location, log_scale, shape)


def _stationary(
    objective: Callable[[np.ndarray], tuple[float, np.ndarray]],
    q: np.ndarray,
    bounds: list[tuple[float | None, float | None]],
    count: int,
) -> bool:
    """Whether ``q`` is a maximum of the likelihood as far as its rounding tells: its value
    finite and its gradient, projected on the bounds, under 1e-7 per value. The search ends
    with a failed line search when it finds no decrease below the rounding of the sum, which
    at the maximum is the normal end."""
    value, gradient = objective(q)
    if not math.isfinite(value):
        return False
    low = np.array([-math.inf if b[0] is None else b[0] for b in bounds])
    high = np.array([math.inf if b[1] is None else b[1] for b in bounds])
    held = ((q <= low) & (gradient > 0)) | ((q >= high) & (gradient < 0))
    return bool(np.max(np.abs(np.where(held, 0.0, gradient))) <= 1e-7 * count)


def _in_endpoint_terms(
    x: np.ndarray, x_min: float, v: float, log_scale: float, shape: float
) -> tuple[float, np.ndarray]:
    """The negative log-likelihood and its gradient in (v, log scale, xi) of
    :func:`_minimise` (the chain rule through location = x_min - scale E(xi, v),
    E = (e^(xi v) - 1) / xi)."""
    scale = math.exp(log_scale)
    e, de_dshape = _expm1_over(shape, v)
    value, g = gev_negative_log_likelihood(x, x_min - scale * e, log_scale, shape)
    d_location = np.array([-scale * math.exp(shape * v), -scale * e, -scale * de_dshape])
    return value, g[0] * d_location + np.array([0.0, g[1], g[2]])


def _expm1_over(shape: float, v: float) -> tuple[float, float]:
    """E = (e^(xi v) - 1) / xi (v at xi = 0) and its derivative in xi,
    (xi v e^(xi v) - (e^(xi v) - 1)) / xi^2, by its series
    v^2 (1/2 + u/3 + u^2/8 + u^3/30 + u^4/144), u = xi v, where the difference cancels."""
    u = shape * v
    e = math.expm1(u) / shape if shape > 0 else v
    if abs(u) < 1e-3:
        return e, v * v * (1 / 2 + u * (1 / 3 + u * (1 / 8 + u * (1 / 30 + u / 144))))
    return e, (u * math.exp(u) - math.expm1(u)) / (shape * shape)


def _gumbel_start(x: np.ndarray) -> tuple[float, float]:
    """Location and log scale of the Gumbel law with the values' mean and variance."""
    scale = math.sqrt(6.0) / math.pi * float(np.std(x))
    return float(np.mean(x)) - EULER_GAMMA * scale, math.log(scale)


def _pwm_start(x: np.ndarray) -> tuple[float, float, float]:
    """Location, log scale and shape xi from the probability-weighted moments (Hosking, Wallis
    and Wood 1985), in their approximation of the shape (held in [-0.9, 0.9], where its gamma
    functions are finite); the Gumbel start where they give no law."""
    s = np.sort(x)
    n = len(s)
    ranks = np.arange(n, dtype=float)
    b0 = float(np.mean(s))
    b1 = float(np.sum(ranks / (n - 1) * s)) / n
    b2 = float(np.sum(ranks * (ranks - 1) / ((n - 1) * (n - 2)) * s)) / n
    if 3 * b2 - b0 == 0:
        return (*_gumbel_start(x), 0.0)
    c = (2 * b1 - b0) / (3 * b2 - b0) - math.log(2) / math.log(3)
    k = min(max(7.8590 * c + 2.9554 * c * c, -0.9), 0.9)  # Hosking's k is -xi
    if abs(k) < 1e-6:
        return (*_gumbel_start(x), 0.0)
    scale = (2 * b1 - b0) * k / (math.gamma(1 + k) * (1 - 2.0**-k))
    if not scale > 0 or not math.isfinite(scale):
        return (*_gumbel_start(x), 0.0)
    location = b0 + scale * (math.gamma(1 + k) - 1) / k
    return location, math.log(scale), -k


def _feasible(
    x: np.ndarray, location: float, log_scale: float, shape: float
) -> tuple[float, float, float]:
    """The start with its scale widened, where needed, so that every value is inside the
    law's support (x > location - scale / xi): the likelihood is zero outside it."""
    if shape > 0 and location - math.exp(log_scale) / shape >= float(np.min(x)):
        log_scale = math.log(1.5 * shape * (location - float(np.min(x))))
    return location, log_scale, shape


def threshold_for_rate(
    maxima: np.ndarray, block_s: float, rate_per_hour: float, floor: float = 0.0
) -> float:
    """The threshold for ``rate_per_hour`` expected false alarms per flight hour, from the
    maxima of nominal blocks of ``block_s`` seconds (see the module doc); never below
    ``floor`` (the test's chi-square value, what white noise alone would need)."""
    if not rate_per_hour > 0:
        raise ValueError(f"rate_per_hour must be positive, not {rate_per_hour}")
    return fit_tail(maxima, block_s).threshold(rate_per_hour, floor)
