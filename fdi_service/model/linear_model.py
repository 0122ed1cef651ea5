"""The discrete linear model the filters run on (paper eq. A-3).

x(j+1) = A x(j) + B u(j) + G w(j),   z(j) = H x(j) + V(j),   w ~ N(0, Q), V ~ N(0, R).

States and inputs are perturbations about the trim point in the body-fixed stability frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STATE_NAMES: tuple[str, ...] = ("u", "w", "q", "theta", "h", "beta", "p", "r", "phi")
INPUT_NAMES: tuple[str, ...] = ("elevator", "throttle", "aileron", "rudder")

STATE_LABELS: dict[str, str] = {
    "u": "forward velocity",
    "w": "vertical velocity",
    "q": "pitch rate",
    "theta": "pitch attitude",
    "h": "altitude",
    "beta": "sideslip",
    "p": "roll rate",
    "r": "yaw rate",
    "phi": "roll attitude",
}


@dataclass(frozen=True)
class Trim:
    """Operating point the model is linearised about (SI units, radians)."""

    airspeed: float = 12.0
    alpha: float = 0.0
    theta: float = 0.0
    elevator: float = 0.0
    throttle: float = 0.0
    aileron: float = 0.0
    rudder: float = 0.0
    altitude: float = 0.0

    def inputs(self) -> np.ndarray:
        return np.array([self.elevator, self.throttle, self.aileron, self.rudder])


@dataclass(frozen=True)
class LinearModel:
    """Discrete-time linear model with its noise covariances.

    ``A`` (n x n), ``B`` (n x p), ``G`` (n x n_w), ``H`` (N x n), ``Q`` (n_w x n_w), ``R`` (N x N).
    ``measurement_names`` name the rows of H (the sensor channels).
    """

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    H: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dt: float
    state_names: tuple[str, ...] = STATE_NAMES
    input_names: tuple[str, ...] = INPUT_NAMES
    measurement_names: tuple[str, ...] = STATE_NAMES
    trim: Trim = field(default_factory=Trim)
    name: str = "model"

    def __post_init__(self) -> None:
        n = self.A.shape[0]
        checks = {
            "A": (self.A.shape == (n, n)),
            "B": (self.B.ndim == 2 and self.B.shape[0] == n),
            "G": (self.G.ndim == 2 and self.G.shape[0] == n),
            "H": (self.H.ndim == 2 and self.H.shape[1] == n),
            "Q": (self.Q.shape == (self.G.shape[1], self.G.shape[1])),
            "R": (self.R.shape == (self.H.shape[0], self.H.shape[0])),
        }
        for key, ok in checks.items():
            if not ok:
                raise ValueError(f"linear model {self.name!r}: matrix {key} has wrong shape")
        for key in ("A", "B", "G", "H", "Q", "R"):
            if not np.all(np.isfinite(getattr(self, key))):
                raise ValueError(f"linear model {self.name!r}: matrix {key} is not finite")
        if not self.dt > 0:
            raise ValueError(f"linear model {self.name!r}: dt must be > 0, got {self.dt}")
        if np.linalg.matrix_rank(self.H) != min(self.H.shape):
            raise ValueError(f"linear model {self.name!r}: H must have full rank")
        if len(self.state_names) != n or len(self.input_names) != self.B.shape[1]:
            raise ValueError(f"linear model {self.name!r}: state/input names do not match A/B")
        if len(self.measurement_names) != self.H.shape[0]:
            raise ValueError(f"linear model {self.name!r}: measurement names do not match H")

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_measurements(self) -> int:
        return self.H.shape[0]

    @property
    def process_noise(self) -> np.ndarray:
        """G Q G^T, the state-space process noise covariance."""
        return self.G @ self.Q @ self.G.T
