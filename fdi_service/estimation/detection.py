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
from scipy.stats import chi2


def chi2_table(probability: float, max_dof: int) -> np.ndarray:
    """thresholds[d] = chi2.ppf(1 - probability, d) for d = 0..max_dof (eq. 19); d = 0 is inf."""
    dof = np.arange(max_dof + 1)
    table = np.full(max_dof + 1, np.inf)
    table[1:] = chi2.isf(probability, dof[1:])
    return table


@dataclass
class WindowedSum:
    """Running sum of the last ``width`` NQI values of each batch member and their dof."""

    nqi: np.ndarray  # (R, width)
    dof: np.ndarray  # (R, width) int
    thresholds: np.ndarray  # chi2_table for the window

    @classmethod
    def create(cls, runs: int, width: int, channels: int, probability: float) -> WindowedSum:
        return cls(
            nqi=np.zeros((runs, width)),
            dof=np.zeros((runs, width), dtype=int),
            thresholds=chi2_table(probability, width * channels),
        )

    def push(self, index: np.ndarray, nqi: np.ndarray, dof: np.ndarray) -> None:
        self.nqi[index, :-1] = self.nqi[index, 1:]
        self.dof[index, :-1] = self.dof[index, 1:]
        self.nqi[index, -1] = nqi
        self.dof[index, -1] = dof

    def reset(self, index: np.ndarray) -> None:
        self.nqi[index] = 0.0
        self.dof[index] = 0

    def statistic(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The window sums and their thresholds for the members in ``index``."""
        total_dof = self.dof[index].sum(axis=-1)
        return self.nqi[index].sum(axis=-1), self.thresholds[total_dof]

    def filled(self, index: np.ndarray) -> np.ndarray:
        """Members whose every slot holds a step with at least one channel."""
        return np.all(self.dof[index] > 0, axis=-1)
