"""Fault detection on the normalised quadratic innovation (paper eqs. 18-20) and beyond.

"paper": NQI(j) > chi2_{alpha, N} at any single step (eq. 20). Under no fault this fires on a
fraction alpha of steps, i.e. every two seconds at 10 Hz with alpha = 0.05.
"windowed": the sum of NQI over the last L steps is chi-square with sum-of-dof degrees of freedom
under no fault (the innovations of an optimal filter are white), so testing that sum at a per-step
probability p bounds the false alarms to at most p per step while a persistent fault accumulates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_service.estimation.chisquare import chi2_isf


def chi2_table(probability: float, max_dof: int) -> np.ndarray:
    """thresholds[d] = chi2.ppf(1 - probability, d) for d = 0..max_dof (eq. 19); d = 0 is inf."""
    dof = np.arange(max_dof + 1)
    table = np.full(max_dof + 1, np.inf)
    table[1:] = chi2_isf(probability, dof[1:])
    return table


@dataclass
class WindowedSum:
    """Sums of the last w NQI values of each batch member, for one or more window widths w.

    A short window reacts within a few steps to a large fault; a long one accumulates a small
    persistent fault. Each width is tested at probability / len(widths) (Bonferroni), so the
    per-step false-alarm probability of the combined test stays below ``probability``.
    """

    nqi: np.ndarray  # (R, max width), oldest first
    dof: np.ndarray  # (R, max width) int
    widths: tuple[int, ...]
    thresholds: tuple[np.ndarray, ...]  # chi2_table per width

    @classmethod
    def create(
        cls, runs: int, widths: int | tuple[int, ...], channels: int, probability: float
    ) -> WindowedSum:
        widths = (widths,) if isinstance(widths, int) else tuple(sorted(set(widths)))
        share = probability / len(widths)
        return cls(
            nqi=np.zeros((runs, max(widths))),
            dof=np.zeros((runs, max(widths)), dtype=int),
            widths=widths,
            thresholds=tuple(chi2_table(share, width * channels) for width in widths),
        )

    def push(self, index: np.ndarray, nqi: np.ndarray, dof: np.ndarray) -> None:
        self.nqi[index, :-1] = self.nqi[index, 1:]
        self.dof[index, :-1] = self.dof[index, 1:]
        self.nqi[index, -1] = nqi
        self.dof[index, -1] = dof

    def reset(self, index: np.ndarray) -> None:
        self.nqi[index] = 0.0
        self.dof[index] = 0

    def statistic(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per member: the window sum, threshold and width of the window closest to (or over)
        its alarm threshold."""
        best_stat = best_thr = best_width = None
        for width, table in zip(self.widths, self.thresholds, strict=True):
            stat = self.nqi[index, -width:].sum(axis=-1)
            thr = table[self.dof[index, -width:].sum(axis=-1)]
            if best_stat is None:
                best_stat, best_thr, best_width = stat, thr, np.full(stat.shape, width)
                continue
            with np.errstate(invalid="ignore"):  # 0 * inf for a window without data: False
                closer = stat * best_thr > best_stat * thr
            best_stat = np.where(closer, stat, best_stat)
            best_thr = np.where(closer, thr, best_thr)
            best_width = np.where(closer, width, best_width)
        return best_stat, best_thr, best_width
