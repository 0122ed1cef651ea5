"""Synthetic flights for the command path's tests: the signals its regressors need."""

from __future__ import annotations

import numpy as np

from fdi_service.estimation.command_path import REGRESSORS, needed_signals


def smooth_signals(rng: np.random.Generator, steps: int) -> dict[str, np.ndarray]:
    """Each signal the regressors need as a smoothed random walk's steps, scaled to unit
    spread, and the autopilot in AUTO (mode 10) throughout."""
    signals = {}
    for name in needed_signals(REGRESSORS):
        walk = np.cumsum(rng.normal(0.0, 1.0, steps))
        smooth = np.convolve(np.diff(walk, prepend=0.0), np.ones(3) / 3, mode="same")
        signals[name] = smooth / (smooth.std() or 1.0)
    signals["mode"] = np.full(steps, 10.0)
    return signals
