"""Batched linear Kalman filter steps (paper eqs. 1-5), with missing measurement rows.

Every function works on stacks: leading axes are batch axes (runs, filters), the last one or two
are the vector or matrix. Model matrices broadcast. Nothing here allocates state between calls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from fdi_service.model.linear_model import LinearModel


def transpose(matrix: np.ndarray) -> np.ndarray:
    """Swap the last two axes of a stack of matrices."""
    return np.swapaxes(matrix, -1, -2)


def symmetrise(matrix: np.ndarray) -> np.ndarray:
    return 0.5 * (matrix + transpose(matrix))


def predict_state(x: np.ndarray, A: np.ndarray, Bu: np.ndarray) -> np.ndarray:
    """Extrapolation x(j/j-1) = A x(j-1/j-1) + B u(j-1) (text under eq. 2)."""
    return np.einsum("...ij,...j->...i", A, x) + Bu


def predict_covariance(P: np.ndarray, A: np.ndarray, process_noise: np.ndarray) -> np.ndarray:
    """P(j/j-1) = A P(j-1/j-1) A^T + G Q G^T (eq. 5); process_noise is G Q G^T (or eq. 17's)."""
    return symmetrise(A @ P @ transpose(A) + process_noise)


def forget_states(P: np.ndarray, states: list[int], variance: float) -> np.ndarray:
    """P (or a stack of them) with what it knew of ``states`` forgotten: their rows and columns
    cleared and their variance set to ``variance``, so the next measurement of each sets it
    afresh (a state whose source changed: what the old source told must not linger)."""
    P = P.copy()
    P[..., states, :] = 0.0
    P[..., :, states] = 0.0
    P[..., states, states] = variance
    return P


def robust_solve(S: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve S X = rhs for a stack of symmetric S; a singular member falls back to lstsq."""
    try:
        return np.linalg.solve(S, rhs)
    except np.linalg.LinAlgError:
        flat_S = S.reshape(-1, *S.shape[-2:])
        flat_rhs = np.broadcast_to(rhs, (*S.shape[:-2], *rhs.shape[-2:])).reshape(
            -1, *rhs.shape[-2:]
        )
        out = np.empty_like(flat_rhs)
        for index, (member, right) in enumerate(zip(flat_S, flat_rhs, strict=True)):
            try:
                out[index] = np.linalg.solve(member, right)
            except np.linalg.LinAlgError:
                out[index] = np.linalg.lstsq(member, right, rcond=None)[0]
        return out.reshape(*S.shape[:-2], *rhs.shape[-2:])


def masked_noise(R: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """R with missing rows/columns replaced by identity, so they drop out of eq. 4 exactly."""
    present = mask.astype(float)
    keep = present[..., :, None] * present[..., None, :]
    return R * keep + np.eye(mask.shape[-1]) * (1.0 - present)[..., None, :]


@dataclass(frozen=True)
class Update:
    """Result of one measurement update (eqs. 1-4 and 18)."""

    x: np.ndarray  # x(j/j)
    P: np.ndarray  # P(j/j), Joseph form
    innovation: np.ndarray  # Delta(j), eq. 3 (0 where missing)
    nqi: np.ndarray  # Delta^T P_Delta^-1 Delta, eq. 18
    dof: np.ndarray  # number of channels present
    correction: np.ndarray  # x(j/j) - x(j/j-1) = K Delta, used by eq. 21


def update(
    x_prior: np.ndarray,
    P_prior: np.ndarray,
    z: np.ndarray,
    mask: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
) -> Update:
    """Measurement update with the rows in ``mask`` only.

    Gain K = P H^T P_Delta^-1 (eq. 2, or eq. 11 when R is the scaled S* R), innovation eq. 3,
    its covariance eq. 4, estimate eq. 1. The covariance uses the Joseph form
    (I - K H) P (I - K H)^T + K R K^T, which stays symmetric positive definite under rounding.
    Missing rows get a zero row in H and an identity block in R, which removes them exactly.
    """
    n = x_prior.shape[-1]
    present = mask.astype(float)
    Hm = H * present[..., :, None]
    Rm = masked_noise(R, mask)
    innovation = np.where(mask, z, 0.0) - np.einsum("...ij,...j->...i", Hm, x_prior)
    PHt = P_prior @ transpose(Hm)
    S = symmetrise(Hm @ PHt + Rm)
    rhs = np.concatenate([transpose(PHt), innovation[..., None]], axis=-1)
    solution = robust_solve(S, rhs)
    gain = transpose(solution[..., :n])
    nqi = np.einsum("...i,...i->...", innovation, solution[..., n])
    correction = np.einsum("...ij,...j->...i", gain, innovation)
    I_KH = np.eye(n) - gain @ Hm
    P = symmetrise(I_KH @ P_prior @ transpose(I_KH) + gain @ Rm @ transpose(gain))
    return Update(
        x=x_prior + correction,
        P=P,
        innovation=innovation,
        nqi=nqi,
        dof=present.sum(axis=-1),
        correction=correction,
    )


def steady_state_covariance(model: LinearModel) -> np.ndarray:
    """Posterior covariance of the nominal filter in steady state (discrete Riccati equation),
    the natural P(0/0) for a filter that starts from a measurement."""
    D = model.process_noise
    try:
        prior = scipy.linalg.solve_discrete_are(model.A.T, model.H.T, D, model.R)
    except (np.linalg.LinAlgError, ValueError):
        H_pinv = np.linalg.pinv(model.H)
        prior = H_pinv @ model.R @ H_pinv.T + 10.0 * D + 1e-6 * np.eye(model.n_states)
    S = model.H @ prior @ model.H.T + model.R
    gain = np.linalg.solve(S, model.H @ prior).T
    posterior = prior - gain @ model.H @ prior
    return 0.5 * (posterior + posterior.T)
