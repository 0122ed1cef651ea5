"""Thresholds for a stated false-alarm rate per flight hour, from an extreme-value fit.

A test raises a false alarm when its nominal statistic crosses the threshold. Over a block of
``block_s`` seconds of flight that happens when the block's maximum does, so the rate per
flight hour is P(block maximum > threshold) x 3600 / block_s. Block maxima follow a
generalised extreme-value law (Fisher-Tippett-Gnedenko), so the maxima of the nominal blocks,
across all nominal segments of all flights, are fitted by one (maximum likelihood,
scipy.stats.genextreme) and the threshold is its quantile for the rate asked. This extrapolates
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
from dataclasses import dataclass

import numpy as np

BLOCK_S = 20.0  # s of flight per block
XI_MAX = 0.5  # the largest shape of the extreme-value law fitted (see the module doc)
MIN_BLOCK_FRACTION = 0.5  # a block at a segment's end counts if it has half the steps
MIN_FIT_BLOCKS = 10  # positive block maxima a fit of location and scale needs
MIN_SHAPE_BLOCKS = 30  # and one of the shape too; with fewer, the shape is XI_MAX
FEW_BLOCKS_MARGIN = 2.0  # with fewer: this times the largest value seen (over the floor)
SECONDS_PER_HOUR = 3600.0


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
    out = np.array(rows).reshape(-1, values.shape[1])
    return out[:, 0] if np.ndim(statistic) == 1 else out


def _nanmax(block: np.ndarray) -> np.ndarray:
    finite = np.isfinite(block)
    filled = np.where(finite, block, -np.inf)
    return np.where(finite.any(axis=0), filled.max(axis=0), np.nan)


@dataclass(frozen=True)
class TailFit:
    """An extreme-value law (location, scale, shape xi >= 0) of the positive block maxima and
    how often a block has a positive maximum; ``scale`` is NaN where too few blocks were
    positive to fit one."""

    location: float
    scale: float
    shape: float
    positive_fraction: float
    blocks: int
    largest: float
    block_s: float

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

    def threshold(self, rate_per_hour: float) -> float:
        """The statistic crossed on average ``rate_per_hour`` times per flight hour."""
        if not self.fitted:
            return FEW_BLOCKS_MARGIN * self.largest
        per_block = rate_per_hour * self.block_s / SECONDS_PER_HOUR / self.positive_fraction
        if per_block >= 1.0:
            return 0.0
        import scipy.stats

        return float(scipy.stats.genextreme.isf(per_block, -self.shape, self.location, self.scale))


def fit_tail(maxima: np.ndarray, block_s: float) -> TailFit:
    """The extreme-value fit of the block maxima (NaN ones dropped: blocks the test did not
    run in), its shape held in [0, XI_MAX] (scipy's ``c`` is -xi)."""
    import scipy.stats

    if not block_s > 0:
        raise ValueError(f"block_s must be positive, not {block_s}")
    values = np.asarray(maxima, dtype=float)
    values = values[np.isfinite(values)]
    positive = values[values > 0]
    largest = float(values.max()) if len(values) else 0.0
    fraction = len(positive) / len(values) if len(values) else 0.0
    if len(positive) < MIN_FIT_BLOCKS or np.ptp(positive) == 0:
        return TailFit(math.nan, math.nan, math.nan, fraction, len(values), largest, block_s)
    shape = XI_MAX
    if len(positive) >= MIN_SHAPE_BLOCKS:
        c, location, scale = scipy.stats.genextreme.fit(positive)
        shape = -c
    if shape < 0.0:
        shape, (location, scale) = 0.0, scipy.stats.gumbel_r.fit(positive)
    elif shape >= XI_MAX:
        shape = XI_MAX
        _, location, scale = scipy.stats.genextreme.fit(positive, f0=-XI_MAX)
    return TailFit(
        float(location), float(scale), float(shape), fraction, len(values), largest, block_s
    )


def threshold_for_rate(
    maxima: np.ndarray, block_s: float, rate_per_hour: float, floor: float = 0.0
) -> float:
    """The threshold for ``rate_per_hour`` expected false alarms per flight hour, from the
    maxima of nominal blocks of ``block_s`` seconds (see the module doc); never below
    ``floor`` (the test's chi-square value, what white noise alone would need)."""
    if not rate_per_hour > 0:
        raise ValueError(f"rate_per_hour must be positive, not {rate_per_hour}")
    return max(fit_tail(maxima, block_s).threshold(rate_per_hour), floor)
