"""What the batched supervisor remembers between steps, in a few small groups.

Each group holds per-run arrays (first axis: the R runs) and knows how to start empty. The
supervisor's mode lives beside them (``BatchSupervisor.mode``) and changes only through
``transitions.fire``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_service.estimation.adaptation import InnovationWindow
from fdi_service.estimation.isolation import BankState
from fdi_service.estimation.kalman import predict_covariance, steady_state_covariance
from fdi_service.estimation.transitions import NO_CLASS
from fdi_service.model.linear_model import LinearModel


@dataclass(frozen=True)
class Steady:
    """The model's fixed quantities: the Riccati fixed point of the OKF and the inverses the
    adaptive filters need (eqs. 10, 16), computed once."""

    D: np.ndarray  # process noise G Q G^T of eq. 2
    R_pinv: np.ndarray
    H_pinv: np.ndarray
    DHt_pinv: np.ndarray
    P: np.ndarray  # P(j/j) at the fixed point
    P_scale: float  # max |P|: the tolerance of "converged"
    S_inv: np.ndarray  # inverse innovation covariance at the fixed point (eq. 18)
    K: np.ndarray  # steady-state gain (eq. 4)
    std: np.ndarray  # sqrt(diag P)

    @classmethod
    def of(cls, model: LinearModel) -> Steady:
        D = model.process_noise
        P = steady_state_covariance(model)
        prior = predict_covariance(P, model.A, D)
        S_inv = np.linalg.inv(model.H @ prior @ model.H.T + model.R)
        return cls(
            D=D,
            R_pinv=np.linalg.pinv(model.R),
            H_pinv=np.linalg.pinv(model.H),
            DHt_pinv=np.linalg.pinv(D @ model.H.T),
            P=P,
            P_scale=float(np.abs(P).max()),
            S_inv=S_inv,
            K=prior @ model.H.T @ S_inv,
            std=np.sqrt(np.diag(P)),
        )


@dataclass
class NominalFilter:
    """The OKF of every run (eqs. 1-5) and its eq. 18 statistic of the last step."""

    x: np.ndarray  # (R, n)
    P: np.ndarray  # (R, n, n)
    steady: np.ndarray  # (R,) P sits at the Riccati fixed point: the fast path applies
    fast_path: np.ndarray  # (R,) the last step took it
    innovation: np.ndarray  # (R, N)
    whitened: np.ndarray  # (R, N) S^-1 innovation, for the GLR
    nqi: np.ndarray  # (R,) eq. 18
    dof: np.ndarray  # (R,) channels behind it

    @classmethod
    def empty(cls, runs: int, steady: Steady, channels: int) -> NominalFilter:
        n = steady.P.shape[0]
        return cls(
            x=np.zeros((runs, n)),
            P=np.tile(steady.P, (runs, 1, 1)),
            steady=np.ones(runs, dtype=bool),
            fast_path=np.zeros(runs, dtype=bool),
            innovation=np.zeros((runs, channels)),
            whitened=np.zeros((runs, channels)),
            nqi=np.zeros(runs),
            dof=np.zeros(runs, dtype=int),
        )


@dataclass
class AdaptivePair:
    """The RKF (slot RKF, eqs. 6-11) and AKF (slot AKF, eqs. 12-17) of every run."""

    x: np.ndarray  # (R, 2, n)
    P: np.ndarray  # (R, 2, n, n)
    windows: InnovationWindow  # (R, 2) windows of eq. 6
    innovation: np.ndarray  # (R, 2, N)
    correction_sq: np.ndarray  # (R, 2) eq. 21 of the last step
    scale: np.ndarray  # (R, N) S* of eq. 10
    fading: np.ndarray  # (R, n) Psi* of eq. 16

    @classmethod
    def empty(cls, runs: int, steady: Steady, channels: int, window: int) -> AdaptivePair:
        n = steady.P.shape[0]
        return cls(
            x=np.zeros((runs, 2, n)),
            P=np.tile(steady.P, (runs, 2, 1, 1)),
            windows=InnovationWindow.empty((runs, 2), window, channels),
            innovation=np.zeros((runs, 2, channels)),
            correction_sq=np.full((runs, 2), np.nan),
            scale=np.ones((runs, channels)),
            fading=np.ones((runs, n)),
        )


@dataclass
class Isolation:
    """Evidence gathered from tau on: eq. 22's sums and the hypothesis bank."""

    tau: np.ndarray  # (R,) step of the detection, -1 before any
    eps_sum: np.ndarray  # (R, 2) sum of eq. 21 since tau
    eps_terms: np.ndarray  # (R,) its terms
    eps: np.ndarray  # (R, 2) eq. 22 (running mean while isolating), NaN when idle
    scale_sum: np.ndarray  # (R, N) for naming the sensor in "paper" mode
    fading_sum: np.ndarray  # (R, n) for naming the actuator in "paper" mode
    bank_backlog: np.ndarray  # (R,) history steps the bank must replay first
    bank: BankState
    schedule_step: np.ndarray  # (R,) bank steps taken on the ``BankSchedule``, -1: off it

    @classmethod
    def empty(cls, runs: int, n: int, channels: int, bank_size: int, bank_dim: int) -> Isolation:
        return cls(
            tau=np.full(runs, -1),
            eps_sum=np.zeros((runs, 2)),
            eps_terms=np.zeros(runs, dtype=int),
            eps=np.full((runs, 2), np.nan),
            scale_sum=np.zeros((runs, channels)),
            fading_sum=np.zeros((runs, n)),
            bank_backlog=np.zeros(runs, dtype=int),
            bank=BankState(
                x=np.zeros((runs, bank_size, bank_dim)),
                P=np.zeros((runs, bank_size, bank_dim, bank_dim)),
                nqi_sum=np.zeros((runs, bank_size)),
                dof_sum=np.zeros((runs, bank_size)),
            ),
            schedule_step=np.full(runs, -1, dtype=np.int64),
        )

    def leave_schedule(self, runs: np.ndarray, schedule: BankSchedule) -> None:
        """The numpy bank steps ``runs`` next: those on the schedule take its P for the
        hypotheses it carries and go on without it, as a compiled bank does at the schedule's
        end (``bank_kernels.leave_schedule``). Only a compiled batch's bank is scheduled."""
        scheduled = runs[self.schedule_step[runs] >= 0]
        if not scheduled.size:
            return
        from fdi_service.estimation.bank_kernels import leave_schedule

        for run in scheduled:
            leave_schedule(self.bank.P[run], schedule.P[self.schedule_step[run]], schedule.actuator)
            self.schedule_step[run] = -1


@dataclass(frozen=True)
class BankSchedule:
    """The covariances the bank's hypotheses without an input ("none", each sensor left out)
    go through from a start P(0) with every channel and input present: the same for every run
    that starts there, so computed once and shared; a run on it steps only its states for
    those hypotheses. The first bank to start at the OKF's fixed point sets P(0)
    (``bank_kernels.start_schedule``), and each step is computed by the first run that needs
    it (``extend_schedule``), in place. That first run pays a little more than without the
    schedule (measured on one run: 30 % more per isolating step), so a single aircraft's
    supervisor, which has no other run to share with, keeps it off."""

    origin: np.ndarray  # (n, n) the P(0) it starts from
    P: np.ndarray  # (L+1, K, n+2, n+2): P after k steps
    gain: np.ndarray  # (L, K, n+2, N) of step k
    whitening: np.ndarray  # (L, K, N, N) P_Delta^-1 of step k
    built: np.ndarray  # (1,) steps computed so far; -1 before P(0) is set, -2 off
    actuator: np.ndarray  # (K,) each hypothesis' input, -1 for those it carries

    @classmethod
    def empty(
        cls, steps: int, actuator: np.ndarray, n: int, size: int, N: int, on: bool = True
    ) -> BankSchedule:
        K, steps = actuator.size, steps if on else 1
        return cls(
            origin=np.zeros((n, n)),
            P=np.zeros((steps + 1, K, size, size)),
            gain=np.zeros((steps, K, size, N)),
            whitening=np.zeros((steps, K, N, N)),
            built=np.full(1, -1 if on else -2, dtype=np.int64),
            actuator=actuator,
        )

    def arguments(self) -> tuple[np.ndarray, ...]:
        """What the bank kernels take, in their order."""
        return self.origin, self.P, self.gain, self.whitening, self.built


@dataclass
class Screens:
    """Per-channel counters of the dropout and stuck screens: the one owner of "absent"."""

    missing_steps: np.ndarray  # (R, N) consecutive steps a seen channel was missing
    seen: np.ndarray  # (R, N) channels that delivered data at least once
    frozen_steps: np.ndarray  # (R, N) consecutive steps of the very same value
    last_z: np.ndarray  # (R, N) last value of each channel (NaN when missing)
    any_missing: bool = False
    any_frozen: bool = False

    @classmethod
    def empty(cls, runs: int, channels: int) -> Screens:
        return cls(
            missing_steps=np.zeros((runs, channels), dtype=int),
            seen=np.zeros((runs, channels), dtype=bool),
            frozen_steps=np.zeros((runs, channels), dtype=int),
            last_z=np.full((runs, channels), np.nan),
        )


@dataclass
class KernelOutputs:
    """What the compiled steady step writes for the shell beside the state: each run's flag
    (``step_kernels``' codes), and for a run it flags the nominal posterior before the step and
    the alarm's span; the channels it used; how many runs it SCREENED; and the view of the
    filter in use (estimate, std, innovation; ``step_kernels.report_active``)."""

    flags: np.ndarray  # (R,) int8
    x_before: np.ndarray  # (R, n)
    P_before: np.ndarray  # (R, n, n)
    span: np.ndarray  # (R,) steps the alarm's test spans
    usable: np.ndarray  # (R, N) bool
    screened: np.ndarray  # (1,) the SCREENED runs of the last kernel step
    active: tuple[np.ndarray, np.ndarray, np.ndarray]  # (R, n), (R, n), (R, N)

    @classmethod
    def empty(cls, runs: int, n: int, channels: int) -> KernelOutputs:
        return cls(
            flags=np.zeros(runs, dtype=np.int8),
            x_before=np.zeros((runs, n)),
            P_before=np.zeros((runs, n, n)),
            span=np.zeros(runs, dtype=np.int64),
            usable=np.ones((runs, channels), dtype=bool),
            screened=np.zeros(1, dtype=np.int64),
            active=(np.zeros((runs, n)), np.zeros((runs, n)), np.zeros((runs, channels))),
        )


@dataclass
class Verdict:
    """Where each run stands: age, the fault named, and the test figures of the last step."""

    initialised: np.ndarray  # (R,) the first measurement has been used
    age: np.ndarray  # (R,) steps since initialisation
    fault_class: np.ndarray  # (R,) FDI_FAULT_CLASS codes
    channel: np.ndarray  # (R,) index into channel_names, -1 for none
    fault_steps: np.ndarray  # (R,) steps since isolation (the clearing window fills)
    statistic: np.ndarray  # (R,) the detector's (or clearing test's) statistic
    statistic_threshold: np.ndarray  # (R,)

    @classmethod
    def empty(cls, runs: int) -> Verdict:
        return cls(
            initialised=np.zeros(runs, dtype=bool),
            age=np.zeros(runs, dtype=int),
            fault_class=np.full(runs, NO_CLASS),
            channel=np.full(runs, -1),
            fault_steps=np.zeros(runs, dtype=int),
            statistic=np.zeros(runs),
            statistic_threshold=np.full(runs, np.inf),
        )


@dataclass
class Inputs:
    """What the supervisor knows of each input u(j-1): the last value it was told and for how
    many steps it has been unknown since.

    An unknown input (missing, late, or out of range) is not guessed. It is propagated at its
    last known value with an error variance ``unknown_var`` beyond any change the input can
    make, so that the step's measurement, not the guess, tells what the input did: the part of
    the innovation the input explains (through H B) goes into the estimate and not into the
    NQI. The variance of the input's past changes is no such bound: commands move in steps
    (doublets, manoeuvres), and a sample lost on a step's edge was 6 to 8 of those standard
    deviations away from the held value. The filters add the error as
    B diag(var) B^T to their process noise (eq. 2 with the input's error).
    """

    last: np.ndarray  # (R, p) last known input
    unknown_steps: np.ndarray  # (R, p) steps since it was last known
    unknown_var: float  # error variance of an unknown input (model units squared)

    @classmethod
    def empty(cls, runs: int, inputs: int, unknown_std: float) -> Inputs:
        return cls(
            last=np.zeros((runs, inputs)),
            unknown_steps=np.zeros((runs, inputs), dtype=int),
            unknown_var=unknown_std**2,
        )

    def observe(self, u: np.ndarray) -> None:
        """Every input of every run known (the quiet path)."""
        self.last = np.array(u, dtype=float)

    def fill(
        self, u: np.ndarray, limit: float, skip: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The input to propagate with (unknown entries held) and the variance of its error
        (None when every input is known). Runs in ``skip`` (refused steps) keep their record."""
        if not (skip.any() or self.unknown_steps.any()) and np.abs(u).max() <= limit:
            self.observe(u)  # every input known, as on the quiet path
            return self.last.copy(), None
        known = (np.abs(u) <= limit) & ~skip[:, None]  # NaN and inf fail
        self.last = np.where(known, u, self.last)
        unknown = ~known & ~skip[:, None]
        self.unknown_steps = np.where(
            known, 0, np.where(unknown, self.unknown_steps + 1, self.unknown_steps)
        )
        if not unknown.any():
            return self.last.copy(), None
        return self.last.copy(), np.where(unknown, self.unknown_var, 0.0)
