"""The paper's discrete linear plant: x(j+1) = A x(j) + B u(j) + G w(j), w ~ N(0, Q) (eq. A-3).

The same matrices the filter runs on (``fdi_service.model.load_model``), so with the applied
inputs the plant and the filter's model agree step for step.
"""

from __future__ import annotations

import numpy as np

from fdi_service.model.linear_model import LinearModel


class LinearPlant:
    """Perturbation state about trim; ``step`` takes applied *absolute* controls."""

    def __init__(self, model: LinearModel, seed: int = 0, process_noise: bool = True):
        self.model = model
        self.x = np.zeros(model.n_states)
        self._rng = np.random.default_rng([seed, 1])
        self._q_chol = _chol(model.Q)
        self._noise = process_noise

    def state9(self) -> np.ndarray:
        return self.x.copy()

    def process_noise_sample(self) -> np.ndarray:
        """w(j), drawn every step (also when switched off) so the stream does not shift."""
        w = self._q_chol @ self._rng.standard_normal(self.model.Q.shape[0])
        return w if self._noise else np.zeros_like(w)

    def step(self, applied_controls: np.ndarray) -> None:
        u = np.asarray(applied_controls, dtype=float) - self.model.trim.inputs()
        m = self.model
        self.x = m.A @ self.x + m.B @ u + m.G @ self.process_noise_sample()

    def truth(self) -> dict:
        return {}


def _chol(cov: np.ndarray) -> np.ndarray:
    """A square root of a covariance that may be singular (eigen-decomposition)."""
    vals, vecs = np.linalg.eigh((cov + cov.T) / 2)
    return vecs @ np.diag(np.sqrt(np.clip(vals, 0.0, None)))
