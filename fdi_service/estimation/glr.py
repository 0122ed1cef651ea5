"""Generalised likelihood ratio test for a step bias (Willsky and Jones, 1976), beyond the paper.

The NQI sums of eq. 18 spend N degrees of freedom per step on every direction the innovation
could take. A bias that appears at an unknown step theta on one sensor channel, or on one input,
instead leaves a known *signature* G(t) in the innovations of the steady-state filter:

    g(t) = s + H e(t),   e(t) -> e(t) - K g(t),   e(t + 1) = A e(t) + b,

with s = e_i, b = 0, e(0) = 0 for a bias on channel i and s = 0, b = e(0) = B_j for a bias on
input j. Matched-filtering the whitened innovations against each signature gives, per onset age a,
c_a = sum_t G(t)^T S^-1 Delta(theta + t) and the statistic c_a^2 / d_a with
d_a = sum_t G(t)^T S^-1 G(t), chi-square with one degree of freedom under no fault. Testing one
direction instead of N makes a persistent bias visible several times sooner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_service.estimation.chisquare import chi2_isf
from fdi_service.model.linear_model import LinearModel


def signatures(model: LinearModel, gain: np.ndarray, length: int) -> tuple[np.ndarray, list[str]]:
    """Innovation signatures (hypotheses, length, N) of a unit step bias, and their names."""
    n, N = model.n_states, model.n_measurements
    sources: list[tuple[str, np.ndarray, np.ndarray]] = [
        (name, np.eye(N)[i], np.zeros(n)) for i, name in enumerate(model.measurement_names)
    ]
    sources += [
        (model.input_names[j], np.zeros(N), model.B[:, j])
        for j in range(model.n_inputs)
        if np.linalg.norm(model.B[:, j]) > 0
    ]
    out = np.zeros((len(sources), length, N))
    for h, (_, sensor, dynamics) in enumerate(sources):
        error = dynamics.copy()
        for t in range(length):
            g = sensor + model.H @ error
            out[h, t] = g
            error = model.A @ (error - gain @ g) + dynamics
    return out, [name for name, _, _ in sources]


@dataclass
class BiasGLR:
    """Running GLR statistics of R runs for every hypothesis and onset age up to ``length``."""

    signature: np.ndarray  # (Hyp, L, N)
    information: np.ndarray  # (Hyp, L): d_a
    correlation: np.ndarray  # (R, Hyp, L): c_a
    age: np.ndarray  # (R,) steps since the last reset
    threshold: float
    names: list[str]
    compiled: bool = True  # False: numpy only (push_reference), numba never imported

    def __post_init__(self) -> None:
        flat = self.signature.reshape(-1, self.signature.shape[-1])
        self.flat_signature = np.ascontiguousarray(flat)
        self.channel_signature = np.ascontiguousarray(flat.T)  # (N, Hyp * L), for the kernel
        self.inverse_information = np.ascontiguousarray(1.0 / self.information)

    @classmethod
    def create(
        cls,
        model: LinearModel,
        gain: np.ndarray,
        S_inv: np.ndarray,
        runs: int,
        length: int,
        probability: float,
        compiled: bool = True,
    ) -> BiasGLR:
        signature, names = signatures(model, gain, length)
        per_step = np.einsum("hti,ij,htj->ht", signature, S_inv, signature)
        tests = signature.shape[0] * length
        return cls(
            signature=signature,
            information=np.cumsum(per_step, axis=1),
            correlation=np.zeros((runs, signature.shape[0], length)),
            age=np.zeros(runs, dtype=np.int64),
            threshold=float(chi2_isf(probability / tests, 1)),
            names=names,
            compiled=compiled,
        )

    def reset(self, runs: np.ndarray) -> None:
        self.correlation[runs] = 0.0
        self.age[runs] = 0

    def push(self, runs: np.ndarray | slice, whitened: np.ndarray) -> tuple[np.ndarray, ...]:
        """Add S^-1 Delta(j) of ``runs``; return the largest statistic, its hypothesis and its
        onset age in steps (1: the bias began at this step). Compiled (``kernels.glr_step``)
        unless ``compiled`` is False; :meth:`push_reference` is the same in numpy."""
        if not self.compiled:
            return self.push_reference(runs, whitened)
        from fdi_service.estimation.kernels import glr_step

        correlation = self.correlation[runs]  # a copy for index arrays, a view for slices
        age = self.age[runs]
        result = glr_step(
            correlation,
            age,
            np.ascontiguousarray(whitened, dtype=float),
            self.channel_signature,
            self.inverse_information,
        )
        if not isinstance(runs, slice):
            self.correlation[runs], self.age[runs] = correlation, age
        return result

    def push_reference(self, runs: np.ndarray | slice, whitened: np.ndarray) -> tuple:
        """:meth:`push` in numpy: the test oracle of the kernel."""
        hypotheses, length, _ = self.signature.shape
        projection = (whitened @ self.flat_signature.T).reshape(-1, hypotheses, length)
        correlation = self.correlation[runs]  # a copy for index arrays, a view for slices
        correlation[:, :, 1:] = correlation[:, :, :-1] + projection[:, :, 1:]
        correlation[:, :, 0] = projection[:, :, 0]
        if not isinstance(runs, slice):
            self.correlation[runs] = correlation
        self.age[runs] += 1
        statistic = (correlation**2 * self.inverse_information).reshape(len(correlation), -1)
        young = self.age[runs] < length
        if young.any():  # onsets before the last reset are not in the window
            valid = np.arange(length) < self.age[runs, None]
            statistic = np.where(np.tile(valid, (1, hypotheses)), statistic, 0.0)
        best = np.argmax(statistic, axis=1)
        return statistic[np.arange(len(best)), best], best // length, best % length + 1
