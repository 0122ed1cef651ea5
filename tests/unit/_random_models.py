"""Random stable linear models for testing compiled kernels against their numpy references."""

from __future__ import annotations

import numpy as np

from fdi_service.model.linear_model import LinearModel


def random_model(rng: np.random.Generator) -> LinearModel:
    """A random stable model: n states, N sensors, p inputs."""
    n, N, p = rng.integers(2, 7), rng.integers(1, 7), rng.integers(1, 4)
    A = rng.normal(size=(n, n))
    A *= rng.uniform(0.5, 0.98) / max(abs(np.linalg.eigvals(A)))
    return LinearModel(
        A=A,
        B=rng.normal(size=(n, p)),
        G=np.eye(n),
        H=rng.normal(size=(N, n)),
        Q=np.diag(rng.uniform(1e-4, 1e-2, n)),
        R=np.diag(rng.uniform(1e-3, 1e-1, N)),
        dt=0.1,
        state_names=tuple(f"x{i}" for i in range(n)),
        input_names=tuple(f"u{i}" for i in range(p)),
        measurement_names=tuple(f"z{i}" for i in range(N)),
    )
