"""R-adaptation (scale factors, eqs. 6-11) and Q-adaptation (fading factors, eqs. 12-17).

Both compare the innovation sample covariance over a sliding window (eq. 6) with its theoretical
value and keep only the diagonal, floored at one (eqs. 9-10, 15-16): a factor can only inflate a
covariance, never shrink it below the nominal model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_service.estimation.kalman import transpose


@dataclass
class InnovationWindow:
    """The last M innovations of each batch member, with which channels each one had (eq. 6)."""

    values: np.ndarray  # (..., M, N), zero where missing
    present: np.ndarray  # (..., M, N) bool

    @classmethod
    def empty(cls, batch_shape: tuple[int, ...], width: int, channels: int) -> InnovationWindow:
        return cls(
            values=np.zeros((*batch_shape, width, channels)),
            present=np.zeros((*batch_shape, width, channels), dtype=bool),
        )

    def push(self, innovation: np.ndarray, present: np.ndarray) -> None:
        """Drop the oldest innovation of every member and append the newest."""
        self.values[..., :-1, :] = self.values[..., 1:, :]
        self.present[..., :-1, :] = self.present[..., 1:, :]
        self.values[..., -1, :] = np.where(present, innovation, 0.0)
        self.present[..., -1, :] = present

    def sample_covariance(self) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 6: (1/M) sum Delta Delta^T, each entry averaged over the samples that had both
        channels. Returns the covariance and the count of samples behind each entry."""
        weight = self.present.astype(float)
        counts = transpose(weight) @ weight
        sums = transpose(self.values) @ self.values
        return sums / np.maximum(counts, 1.0), counts


def scale_factors(
    sample_cov: np.ndarray,
    counts: np.ndarray,
    predicted_cov: np.ndarray,
    R_pinv: np.ndarray,
) -> np.ndarray:
    """Measurement noise scale factors s*_i (eqs. 8-10).

    S = (S_Delta - H P(j/j-1) H^T) R^-1 (eq. 8), s*_i = max(1, S_ii) (eq. 10). ``predicted_cov``
    is H P(j/j-1) H^T, ``R_pinv`` the (pseudo-)inverse of R: a channel with zero noise gets
    factor one, as it cannot be scaled. Channels with no sample in the window keep factor one.
    """
    S = (sample_cov - predicted_cov) @ R_pinv
    diagonal = np.diagonal(S, axis1=-2, axis2=-1)
    has_data = np.diagonal(counts, axis1=-2, axis2=-1) > 0
    return np.where(has_data, np.fmax(1.0, diagonal), 1.0)  # fmax: a NaN entry becomes 1


def fading_factors(
    sample_cov: np.ndarray,
    counts: np.ndarray,
    propagated_cov: np.ndarray,
    R: np.ndarray,
    H_pinv: np.ndarray,
    DHt_pinv: np.ndarray,
    process_noise_diag: np.ndarray,
) -> np.ndarray:
    """Process noise fading factors phi*_i (eqs. 13-16).

    Psi = H^+ [S_Delta - H A P(j-1/j-1) A^T H^T - R] (G Q G^T H^T)^+ (eq. 13), phi*_i =
    max(1, Psi_ii) (eq. 16). ``propagated_cov`` is H A P A^T H^T. With H = I this is eq. 14
    exactly. For a non-square H the Moore-Penrose inverses make eq. 13 well posed: H^+ is the
    least-squares left inverse when H has full column rank (more sensors than states) and the
    minimum-norm one otherwise. A state with no process noise (zero diagonal of G Q G^T) keeps
    factor one: there is nothing to fade.
    """
    innovation_excess = sample_cov - propagated_cov - R
    Psi = H_pinv @ innovation_excess @ DHt_pinv
    diagonal = np.diagonal(Psi, axis1=-2, axis2=-1)
    has_noise = process_noise_diag > 1e-15 * max(float(np.max(process_noise_diag)), 1e-300)
    enough = np.any(np.diagonal(counts, axis1=-2, axis2=-1) > 0, axis=-1, keepdims=True)
    return np.where(has_noise & enough, np.fmax(1.0, diagonal), 1.0)


def scaled_noise(covariance: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """F^1/2 C F^1/2 for diagonal F: S* R in eq. 11, Psi* G Q G^T in eq. 17.

    Equals the paper's product F C when C is diagonal, and stays symmetric positive
    semi-definite when it is not.
    """
    root = np.sqrt(factors)
    return root[..., :, None] * covariance * root[..., None, :]
