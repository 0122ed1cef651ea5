"""How often a threshold fitted from some tens of blocks is crossed on new data.

    python -m fdi_service.evaluation.tail_calibration [--draws 150] [--seed 0] [--margins 1,0]

For laws of block maxima with a known tail (extreme-value shapes 0, 0.15 and 0.3) and for 40 and
70 blocks (the 13-24 min of nominal flight an owner's first flights give in 20-s blocks), each
draw's blocks are fitted as ``identify`` fits a test's (identification.thresholds.fit_tail) and
its threshold for a command path test's share of the rate is read; the law's own tail beyond it
is the rate that threshold gives on new flights. Printed: the mean of that true rate over the
stated one (what the expected false alarms on new flights follow), its median and the share of
draws over 2 and 10 times, for each margin of the shape's standard error (``--margins``).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.stats

from fdi_service.identification import thresholds

BLOCK_S = thresholds.BLOCK_S
RATE_PER_HOUR = 0.1 / 16  # one test's share of 0.1 per flight hour among a carbonz's 16
SHAPES = (0.0, 0.15, 0.3)
BLOCKS = (40, 70)


@dataclass(frozen=True)
class Calibration:
    """True rates over the stated one at the fitted thresholds, one per draw."""

    shape: float
    blocks: int
    margin: float
    ratios: np.ndarray

    def row(self) -> str:
        r = self.ratios
        return (
            f"{self.shape:5.2f} {self.blocks:6d} {self.margin:6.1f} {r.mean():8.2f} "
            f"{np.median(r):8.2f} {np.mean(r > 2):7.2f} {np.mean(r > 10):7.2f}"
        )


def true_rates(
    shape: float,
    blocks: int,
    draws: int,
    seed: int,
    margin: float = thresholds.SHAPE_SE_MARGIN,
    rate_per_hour: float = RATE_PER_HOUR,
) -> np.ndarray:
    """Per draw of ``blocks`` maxima of the law (location 10, scale 2, ``shape``): the rate per
    flight hour at which the law crosses the threshold fitted from them (the shape raised by
    ``margin`` standard errors), over the stated ``rate_per_hour``."""
    law = (-shape, 10.0, 2.0)  # scipy's c is -xi
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        maxima = scipy.stats.genextreme.rvs(*law, size=blocks, random_state=rng)
        threshold = thresholds.fit_tail(maxima, BLOCK_S, margin).threshold(rate_per_hour)
        crossed = scipy.stats.genextreme.sf(threshold, *law) * 3600.0 / BLOCK_S
        out.append(crossed / rate_per_hour)
    return np.array(out)


def calibrations(
    draws: int,
    seed: int,
    margins: Sequence[float],
    block_counts: Sequence[int] = BLOCKS,
    rate_per_hour: float = RATE_PER_HOUR,
) -> list[Calibration]:
    """Every law, number of blocks and margin of the table; the margins on the same draws."""
    return [
        Calibration(
            shape, blocks, margin, true_rates(shape, blocks, draws, seed, margin, rate_per_hour)
        )
        for blocks in block_counts
        for shape in SHAPES
        for margin in margins
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fdi_service.evaluation.tail_calibration", description=__doc__
    )
    parser.add_argument("--draws", type=int, default=150, help="draws per row (default 150)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--margins", default=f"{thresholds.SHAPE_SE_MARGIN:g},0",
        help="standard errors added to the fitted shape, each a row (default: the default and 0)",
    )  # fmt: skip
    parser.add_argument(
        "--blocks", default=",".join(map(str, BLOCKS)),
        help="numbers of blocks fitted, each a set of rows (default: %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--rate", type=float, default=RATE_PER_HOUR,
        help="the stated false alarms per flight hour of the one test (default: %(default)g, a "
        "command path test's share; a redundant pair's on ALFA is 0.01 / 12)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    try:
        margins = [float(m) for m in args.margins.split(",")]
    except ValueError:
        parser.error(f"--margins takes numbers separated by commas, not {args.margins!r}")
    try:
        block_counts = [int(b) for b in args.blocks.split(",")]
    except ValueError:
        parser.error(f"--blocks takes whole numbers separated by commas, not {args.blocks!r}")
    if any(b < 1 for b in block_counts):
        parser.error(f"--blocks must be at least 1, not {args.blocks!r}")
    if not 0 < args.rate < math.inf:
        parser.error(f"--rate must be a positive number, not {args.rate!r}")
    if any(not m >= 0 for m in margins):
        parser.error(f"--margins must be >= 0, not {args.margins!r}")
    if args.draws < 1:
        parser.error(f"--draws must be at least 1, not {args.draws}")
    print(f"true false-alarm rate / stated ({args.rate:g} per flight hour), {args.draws} draws")
    print(f"{'shape':>5s} {'blocks':>6s} {'margin':>6s} {'mean':>8s} {'median':>8s} "
          f"{'P(>2x)':>7s} {'P(>10x)':>7s}")  # fmt: skip
    for calibration in calibrations(args.draws, args.seed, margins, block_counts, args.rate):
        print(calibration.row(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
