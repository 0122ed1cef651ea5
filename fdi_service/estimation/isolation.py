"""Telling a sensor fault from an actuator fault, and naming it.

Paper (Section 3.2): run the RKF and the AKF side by side from the detection step tau and compare
eps* of eq. 22, the mean squared correction |x(k/k) - x(k/k-1)|^2 over k = tau..tau+m. The smaller
one wins: RKF means sensor fault, AKF means actuator fault.

Default (ours): a bank of hypothesis filters, each of which explains one fault exactly:
- "sensor i": the same Kalman filter with channel i left out. If only sensor i is wrong, its
  innovations are white with the nominal covariance again.
- "actuator j": the state augmented with an unknown bias d_j on input j (a random walk), which
  covers loss of effectiveness, stuck, hard-over and floating surfaces: all of them add B_j d_j(k)
  to the dynamics for some unknown d_j(k).
- "none": the nominal filter itself, so that the confidence can say when no fault explains the
  data better than the nominal model (a false alarm).
The bank starts from the detecting filter's state a few steps before the detection and scores
each hypothesis by the chi-square tail probability of its summed NQI over its degrees of
freedom: a right hypothesis has white, nominal innovations and a probability of order one; a
wrong one, against a real fault, a vanishing one. The most probable fault hypothesis names the
class and the channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_service.estimation.chisquare import chi2_logsf, normal_logsf
from fdi_service.estimation.kalman import predict_covariance, predict_state, update
from fdi_service.estimation.types import FaultClass
from fdi_service.model.linear_model import LinearModel


def paper_criterion(correction_sq_sum: np.ndarray, m: int) -> np.ndarray:
    """eps* of eq. 22: the sum of eq. 21 over k = tau..tau+m (m + 1 terms), divided by m."""
    return correction_sq_sum / m


def actuator_from_fading(mean_fading: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Index of the input whose B column best matches the excess fading pattern (phi* - 1).

    Used to name the actuator in "paper" mode, where only eq. 22 and Psi* are available.
    """
    weights = np.abs(B) / np.maximum(np.linalg.norm(B, axis=0), 1e-300)
    score = (mean_fading - 1.0) @ weights
    score[..., np.linalg.norm(B, axis=0) == 0] = -np.inf
    return np.argmax(score, axis=-1)


def log_sum_exp(log_p: np.ndarray) -> np.ndarray:
    """log(sum(exp(log_p))) over the last axis, scaled by its largest term so that nothing
    overflows or underflows. scipy.special.logsumexp does the same, but handling its arguments
    costs more than the sum at the step that names a fault, where the alert waits."""
    top = np.max(log_p, axis=-1, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):  # every term -inf: the log of 0 is -inf, as it should be
        return top[..., 0] + np.log(np.sum(np.exp(log_p - top), axis=-1))


def tail_log_probability(nqi_sum: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """log P(chi2(dof) > nqi_sum) per hypothesis (last axis), without underflow.

    chi2.logsf is exact but returns -inf once the sum is far in the tail (about 1500 for 200
    degrees of freedom). A run where that happens for any hypothesis is scored with the
    Wilson-Hilferty normal approximation of the cube root for all its hypotheses, so that the
    ranking within the run stays monotone instead of mixing two scales.
    """
    dof = np.maximum(dof, 1)
    log_p = chi2_logsf(nqi_sum, dof)
    lost = ~np.all(np.isfinite(log_p), axis=-1)
    if lost.any():
        k = dof[lost]
        score = (np.cbrt(nqi_sum[lost] / k) - (1 - 2 / (9 * k))) / np.sqrt(2 / (9 * k))
        log_p[lost] = normal_logsf(score)
    return log_p


@dataclass(frozen=True)
class Hypothesis:
    fault_class: FaultClass | None  # None: no fault
    index: int  # measurement channel index (sensor) or input index (actuator); -1 for none
    name: str


@dataclass
class BankState:
    """Hypothesis filters of a set of runs: (r, K, n+2) states and their consistency scores."""

    x: np.ndarray
    P: np.ndarray
    nqi_sum: np.ndarray  # (r, K)
    dof_sum: np.ndarray  # (r, K)

    def subset(self, runs: np.ndarray) -> BankState:
        """The rows of ``runs`` (copies)."""
        return BankState(self.x[runs], self.P[runs], self.nqi_sum[runs], self.dof_sum[runs])

    def store(self, runs: np.ndarray, rows: BankState) -> None:
        """Write ``rows`` back into the rows of ``runs``."""
        self.x[runs], self.P[runs] = rows.x, rows.P
        self.nqi_sum[runs], self.dof_sum[runs] = rows.nqi_sum, rows.dof_sum


class HypothesisBank:
    """1 + N sensor + (inputs with a non-zero B column) actuator hypothesis filters, batched.

    An actuator hypothesis on input j models the input the aircraft really gets as
    (1 + theta_j) u_j(k) + d_j with two unknown, slowly varying parameters appended to the
    state: loss of effectiveness is theta = f - 1, d = 0; stuck, hard-over and floating are
    theta = -1 with d the position. Both enter the dynamics through B_j, theta multiplied by the
    commanded u_j(k), so the augmented filter is linear but time-varying.
    """

    EXTRA = 2  # theta_j and d_j; inert padding for the other hypotheses

    def __init__(
        self,
        model: LinearModel,
        bias_std: float,
        bias_initial_std: float,
        effectiveness_std: float = 0.01,
        effectiveness_initial_std: float = 1.0,
    ) -> None:
        n, N = model.n_states, model.n_measurements
        actuators = [j for j in range(model.n_inputs) if np.linalg.norm(model.B[:, j]) > 0]
        self.hypotheses = (
            [Hypothesis(None, -1, "none")]
            + [
                Hypothesis(FaultClass.SENSOR, i, name)
                for i, name in enumerate(model.measurement_names)
            ]
            + [Hypothesis(FaultClass.ACTUATOR, j, model.input_names[j]) for j in actuators]
        )
        K = len(self.hypotheses)
        size = n + self.EXTRA
        self.A = np.zeros((K, size, size))
        self.A[:, :n, :n] = model.A
        self.A[:, n:, n:] = np.eye(self.EXTRA)
        self.process_noise = np.zeros((K, size, size))
        self.process_noise[:, :n, :n] = model.process_noise
        self.pad_variance = np.ones((K, self.EXTRA))
        self.used = np.ones((K, N), dtype=bool)
        self.actuator_rows: list[int] = []
        self.actuator_inputs: list[int] = []
        for k, hypothesis in enumerate(self.hypotheses):
            if hypothesis.fault_class is FaultClass.SENSOR:
                self.used[k, hypothesis.index] = False
            elif hypothesis.fault_class is FaultClass.ACTUATOR:
                self.A[k, :n, n + 1] = model.B[:, hypothesis.index]  # d_j
                self.process_noise[k, n, n] = effectiveness_std**2
                self.process_noise[k, n + 1, n + 1] = bias_std**2
                self.pad_variance[k] = (effectiveness_initial_std**2, bias_initial_std**2)
                self.actuator_rows.append(k)
                self.actuator_inputs.append(hypothesis.index)
        self.H = np.concatenate([model.H, np.zeros((N, self.EXTRA))], axis=1)
        self.model = model
        # what choosing each hypothesis names: an actuator, and the channel (measurement i, or
        # N + input j, as the supervisor numbers them)
        self.names_actuator = np.array(
            [h.fault_class is FaultClass.ACTUATOR for h in self.hypotheses]
        )
        self.channels = np.array(
            [h.index + N * a for h, a in zip(self.hypotheses, self.names_actuator, strict=True)]
        )

    @property
    def size(self) -> int:
        return len(self.hypotheses)

    def inputs(self) -> np.ndarray:
        """(K,) the input each hypothesis' theta_j, d_j act on; -1 for the others."""
        actuator = np.full(self.size, -1, dtype=np.int64)
        actuator[self.actuator_rows] = self.actuator_inputs
        return actuator

    def start(self, x: np.ndarray, P: np.ndarray) -> BankState:
        """Every hypothesis starts from the detecting filter's x(j/j), P(j/j) (r runs)."""
        runs, n = x.shape
        K, size = self.size, n + self.EXTRA
        bank_x = np.zeros((runs, K, size))
        bank_x[:, :, :n] = x[:, None, :]
        bank_P = np.zeros((runs, K, size, size))
        bank_P[:, :, :n, :n] = P[:, None, :, :]
        bank_P[:, :, n, n] = self.pad_variance[:, 0]
        bank_P[:, :, n + 1, n + 1] = self.pad_variance[:, 1]
        zeros = np.zeros((runs, K))
        return BankState(bank_x, bank_P, zeros, zeros.copy())

    def transition(self, u: np.ndarray) -> np.ndarray:
        """Per-run transition matrices (r, K, n+2, n+2): theta_j enters through B_j u_j(k)."""
        n = self.model.n_states
        A = np.broadcast_to(self.A, (u.shape[0], *self.A.shape)).copy()
        for row, j in zip(self.actuator_rows, self.actuator_inputs, strict=True):
            A[:, row, :n, n] = u[:, j, None] * self.model.B[:, j]
        return A

    def step(
        self,
        state: BankState,
        z: np.ndarray,
        present: np.ndarray,
        u: np.ndarray,
        u_var: np.ndarray | None = None,
    ) -> None:
        """Advance every hypothesis filter one step (in place) and add to its score.

        ``u_var`` (r, p): variance of the error of inputs that were unknown (held) this step;
        it adds B diag(u_var) B^T to every hypothesis' process noise, as in the other filters.
        """
        n = self.model.n_states
        B = self.model.B
        Bu = np.zeros((u.shape[0], n + self.EXTRA))
        Bu[:, :n] = u @ B.T
        A = self.transition(u)
        x_prior = predict_state(state.x, A, Bu[:, None, :])
        P_prior = predict_covariance(state.P, A, self.process_noise)
        if u_var is not None and u_var.any():
            P_prior[:, :, :n, :n] += np.einsum("ik,rk,jk->rij", B, u_var, B)[:, None]
        mask = present[:, None, :] & self.used
        result = update(x_prior, P_prior, z[:, None, :], mask, self.H, self.model.R)
        state.x, state.P = result.x, result.P
        state.nqi_sum = state.nqi_sum + result.nqi
        state.dof_sum = state.dof_sum + result.dof

    @staticmethod
    def decide(nqi_sum: np.ndarray, dof_sum: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Most probable fault hypothesis per run (index into ``hypotheses``, never "none")
        from the banks' sums (``BankState.nqi_sum``, ``dof_sum``), and a confidence in [0, 1]:
        its share of the tail probabilities of all hypotheses, "none" included. Near 1 when
        nothing else explains the data; small for a false alarm, where the nominal model
        explains the data as well as any fault does."""
        log_p = tail_log_probability(nqi_sum, dof_sum)
        faults = log_p[:, 1:]
        best = 1 + np.argmax(faults, axis=-1)
        best_log_p = np.take_along_axis(log_p, best[:, None], axis=-1)[:, 0]
        confidence = np.exp(best_log_p - log_sum_exp(log_p))
        return best, confidence
