"""The paper's adaptive pair for one aircraft on a time-varying model: the R-adaptive filter
(RKF, eqs. 6-11) and the Q-adaptive filter (AKF, eqs. 12-17) run side by side from a
detection, compared by eq. 22, and kept running after the decision. (Pure numpy, no I/O.)

The ZAGI's supervisor (fdi_service.estimation.supervisor) runs the pair on a batch of runs of
one constant model. This is the same pair for one aircraft whose model changes every step: an
identified response model (fdi_service.estimation.response) with its attitude kinematics, so
``step`` takes A(k) (the state's transition), F(k) (its Jacobian, which carries the covariance)
and H = I with the step's present rows. Both are built from the same pure functions
(fdi_service.estimation.kalman, fdi_service.estimation.adaptation), so on a constant model
with H = I the pair here and the ZAGI's numpy pair compute the same numbers and decisions
(tests/unit/test_adaptive_pair.py holds the two side by side).

- RKF: R is replaced by S* R (eq. 11), the scale factors s*_i = max(1, S_ii) of eq. 10 from the
  innovation sample covariance over the last M steps (eq. 6). A faulty measurement's factor grows
  with its fault, so the filter leans on the model and the other measurements for that quantity
  instead of following the fault: monitoring goes on after a sensor fault.
- AKF: G Q G^T is replaced by Psi* G Q G^T (eq. 17), the fading factors of eq. 16.
- eq. 21: each filter's squared correction |x(k/k) - x(k/k-1)|^2 per step; eq. 22: its sum over
  k = tau..tau+m divided by m. The smaller one says which filter fits: RKF a sensor fault, AKF
  an actuator fault.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from fdi_service.estimation.adaptation import (
    InnovationWindow,
    fading_factors,
    scale_factors,
    scaled_noise,
)
from fdi_service.estimation.isolation import paper_criterion
from fdi_service.estimation.kalman import forget_states, predict_state, symmetrise, update
from fdi_service.estimation.transitions import AKF, RKF, Filter


@dataclass(frozen=True)
class PairStep:
    """The pair after one step (NaN before it has run)."""

    estimate: np.ndarray  # x(k/k) per filter, (2, n): rows RKF, AKF
    variance: np.ndarray  # diag P(k/k) per filter, (2, n)
    scale_factors: np.ndarray  # s*_i of eq. 10 (RKF)
    fading_factors: np.ndarray  # phi*_i of eq. 16 (AKF)
    eps: np.ndarray  # eq. 22 so far (the running mean of eq. 21 since tau), RKF and AKF
    terms: int  # steps in it

    @property
    def fits(self) -> Filter:
        """The filter of the smaller eq. 22 (a tie: the RKF, as the ZAGI's paper mode); the
        same whether the sum is divided by its terms or, as eq. 22 literally, by one fewer."""
        return Filter.AKF if self.eps[AKF] < self.eps[RKF] else Filter.RKF


class AdaptivePair:
    """RKF and AKF on one aircraft's model, started at a detection (see the module doc).

    ``process_noise`` is G Q G^T and ``noise`` R (n x n, H = I: each state is measured by its
    own channel); ``angles`` marks the states whose innovations wrap at +-pi; ``window`` is M
    of eqs. 6-8 and 12-14. The pair runs until stopped; eq. 22 is over the steps so far.
    """

    def __init__(
        self,
        b: np.ndarray,
        process_noise: np.ndarray,
        noise: np.ndarray,
        window: int,
        angles: np.ndarray | None = None,
    ) -> None:
        n = b.shape[0]
        self.b = b
        self.process_noise = process_noise
        self.noise = noise
        self.window = window
        self.angles = np.zeros(n, dtype=bool) if angles is None else np.asarray(angles, bool)
        self._h = np.eye(n)
        self._noise_pinv = np.linalg.pinv(noise)
        self._process_pinv = np.linalg.pinv(process_noise)  # (G Q G^T H^T)^+ with H = I
        self._process_diag = np.diag(process_noise).copy()
        # the nominal filter's last M - 1 steps (z, present, x(k/k-1)): eq. 6's window is full
        # from tau on; their innovations are formed when the pair starts
        self._nominal: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque(
            maxlen=max(window - 1, 0)
        )
        self.running = False
        self._x = np.zeros((2, n))
        self._p = np.zeros((2, n, n))
        self._windows = InnovationWindow.empty((2,), window, n)
        self._eps_sum = np.zeros(2)
        self._terms = 0

    @property
    def n(self) -> int:
        return self.b.shape[0]

    @property
    def estimates(self) -> np.ndarray:
        """x(k/k) of the RKF and the AKF (rows), as of the last step or the start."""
        return self._x

    def note_nominal(self, z: np.ndarray, present: np.ndarray, prior: np.ndarray) -> None:
        """A step of the nominal filter: its measurements z, which of them were present, and
        its prediction x(k/k-1), the innovation's parts (kept as they are: the caller does not
        change them afterwards)."""
        self._nominal.append((z, present, prior))

    def forget_nominal(self) -> None:
        """The nominal filter started again: its earlier steps seed nothing."""
        self._nominal.clear()

    def start(self, x_before: np.ndarray, p_before: np.ndarray) -> None:
        """Both filters from the nominal posterior of the step before tau; eq. 6's window seeded
        with the nominal filter's innovations before tau, as the ZAGI's supervisor does."""
        self.running = True
        self._x = np.broadcast_to(x_before, (2, self.n)).copy()
        self._p = np.broadcast_to(p_before, (2, self.n, self.n)).copy()
        self._windows = InnovationWindow.empty((2,), self.window, self.n)
        seed = [(self.innovation(z, seen, prior), seen) for z, seen, prior in self._nominal]
        for slot, (innovation, present) in enumerate(seed):
            at = self.window - len(seed) + slot  # the last slots: step's push shifts them left
            self._windows.values[:, at] = innovation
            self._windows.present[:, at] = present
        self._eps_sum = np.zeros(2)
        self._terms = 0

    def forget(self, states: list[int], variance: float) -> None:
        """Both filters forget ``states`` (kalman.forget_states), and eq. 6's window their
        innovations: they were of the source that was replaced."""
        self._p = forget_states(self._p, states, variance)
        self._windows.values[..., states] = 0.0
        self._windows.present[..., states] = False

    def stop(self) -> None:
        """Back to the nominal filter alone (a fault cleared, a restart)."""
        self.running = False

    def step(
        self,
        a: np.ndarray,
        slope: np.ndarray,
        z: np.ndarray,
        present: np.ndarray,
        u: np.ndarray,
        added_noise: np.ndarray | None = None,
    ) -> PairStep:
        """One step of both filters: x(k/k-1) = A(k) x + B u(k-1), P by F(k) (eqs. 1, 5, 17),
        the adaptive factors (eqs. 6-10, 12-16), the update with S* R (eq. 11) or plain R.
        ``a`` and ``slope`` are one matrix for both filters or one per filter (2, n, n).
        ``added_noise``: per measurement, the variance this step's source adds to R (a
        substitute read from another unit), in the factors as in the update."""
        propagated = slope @ self._p @ np.swapaxes(slope, -1, -2)  # F P F^T per filter
        x_prior = predict_state(self._x, a, self.b @ u)
        innovation = self.innovation(z, present, x_prior)
        self._windows.push(innovation, np.broadcast_to(present, innovation.shape))
        sample_cov, counts = self._windows.sample_covariance()
        p_nominal = propagated[RKF] + self.process_noise
        noise, noise_pinv = self.noise, self._noise_pinv
        if added_noise is not None:
            noise = noise + np.diag(added_noise)
            noise_pinv = np.linalg.pinv(noise)
        s_star = scale_factors(sample_cov[RKF], counts[RKF], p_nominal, noise_pinv)
        phi_star = fading_factors(
            sample_cov[AKF],
            counts[AKF],
            propagated[AKF],
            noise,
            self._h,
            self._process_pinv,
            self._process_diag,
        )
        p_prior = symmetrise(
            np.stack([p_nominal, propagated[AKF] + scaled_noise(self.process_noise, phi_star)])
        )
        noise = np.stack([scaled_noise(noise, s_star), noise])
        measured = x_prior + innovation  # z with the angles unwrapped to the prediction
        result = update(x_prior, p_prior, measured, np.broadcast_to(present, (2, self.n)),
                        self._h, noise)  # fmt: skip
        self._x, self._p = result.x, result.P
        self._eps_sum += np.sum(result.correction**2, axis=-1)  # eq. 21
        self._terms += 1
        return PairStep(
            estimate=self._x.copy(),
            variance=np.diagonal(self._p, axis1=-2, axis2=-1).copy(),
            scale_factors=s_star,
            fading_factors=phi_star,
            eps=self._eps_sum / self._terms,
            terms=self._terms,
        )

    def criterion(self) -> np.ndarray:
        """eq. 22 over the terms so far (m + 1 terms once the isolating interval is over);
        NaN before the pair has run a step."""
        if not self._terms:
            return np.full(2, math.nan)
        return paper_criterion(self._eps_sum, max(self._terms - 1, 1))

    def innovation(self, z: np.ndarray, present: np.ndarray, x_prior: np.ndarray) -> np.ndarray:
        """z - x(k/k-1) (H = I; per filter for stacked priors), 0 where absent, the angles
        wrapped to +-pi."""
        raw = np.where(present, z, 0.0) - x_prior
        wrapped = (raw + math.pi) % (2 * math.pi) - math.pi
        return np.where(present, np.where(self.angles, wrapped, raw), 0.0)


__all__ = ["AdaptivePair", "PairStep"]
