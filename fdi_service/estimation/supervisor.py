r"""The RAKF supervisor of Fig. B-1 as a batched state machine over the table of
``estimation/transitions.py``: every change of mode goes through its ``fire``.

    NOMINAL --detector alarm at tau--> ISOLATING --m steps, decision--> SENSOR_FAULT (RKF)
                                                                   \-> ACTUATOR_FAULT (AKF)
    SENSOR_FAULT / ACTUATOR_FAULT --nominal model consistent again--> NOMINAL (OKF)
    the screens (dropout, stuck, restored) leave or take back a channel, and keep the mode

One object steps R independent runs at once (R = 1 live and in replay, R = 250 per process in
the Monte Carlo), so what is measured is what flies. Pure numpy: no I/O, no clocks.

Clearing test (the paper's faults end at j = 600, but it does not say how to come back): while a
fault is handled, the nominal filter is restarted each step from the active filter's estimate;
its NQI then asks "would the nominal model explain this step?". When the sum of that NQI over
the last ``clear_window`` steps is below chi2.ppf(1 - clear_probability, dof), the fault has
cleared and the OKF takes over again from the active filter's estimate.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np

from fdi_service.estimation.adaptation import (
    InnovationWindow,
    fading_factors,
    scale_factors,
    scaled_noise,
)
from fdi_service.estimation.config import SupervisorConfig
from fdi_service.estimation.detection import WindowedSum, chi2_table
from fdi_service.estimation.glr import BiasGLR
from fdi_service.estimation.history import History
from fdi_service.estimation.isolation import (
    HypothesisBank,
    actuator_from_fading,
    paper_criterion,
)
from fdi_service.estimation.kalman import (
    predict_covariance,
    predict_state,
    transpose,
    update,
)
from fdi_service.estimation.state import (
    AdaptivePair,
    BankSchedule,
    Inputs,
    Isolation,
    KernelOutputs,
    NominalFilter,
    Screens,
    Steady,
    Verdict,
)
from fdi_service.estimation.transitions import (
    ACTUATOR,
    ACTUATOR_FAULT,
    AKF,
    CLASSES,
    ISOLATING,
    MODES,
    NO_CLASS,
    NOMINAL,
    RKF,
    SENSOR,
    SENSOR_FAULT,
    EventType,
    FaultClass,
    fire,
    screen_counts,
    screen_details,
)
from fdi_service.estimation.types import BatchStep, FaultEvent, StepResult
from fdi_service.model.linear_model import LinearModel


class BatchSupervisor:
    """Fig. B-1 for R runs in lock-step: ``step(z (R, N), u (R, p)) -> BatchStep``.

    ``u`` is u(j-1), the input applied over the interval that ends at this measurement. NaN in
    ``z`` marks a missing channel; an infinite measurement rejects that run's step and leaves
    its state untouched. NaN (or an infinite or absurd value) in ``u`` is an unknown input: held
    at its last known value, with the error of holding it added to the process noise.
    """

    def __init__(
        self,
        model: LinearModel,
        config: SupervisorConfig | None = None,
        runs: int = 1,
        compiled: bool = True,
    ) -> None:
        self.compiled = compiled  # False: numpy only, the oracle the compiled step is tested on
        # the compiled step's shell (compiled_step), None on the numpy path, which then never
        # imports numba (its import alone costs a process more memory than the whole numpy path)
        self.kernels: Any = _compiled_step() if compiled else None
        # the general step's measurement updates: compiled too, unless numpy only
        self.update = self.kernels.compiled_update if compiled else update
        self.model = model
        self.config = config or SupervisorConfig.from_config()
        self.config.validate()
        self.runs = runs
        cfg, N = self.config, model.n_measurements
        self.fixed = Steady.of(model)
        self.paper_thresholds = chi2_table(cfg.alpha, N)
        self.glr: BiasGLR | None = None
        if cfg.detector == "paper":
            self.detector = WindowedSum.create(runs, 1, N, cfg.alpha)
        else:
            # the per-step false-alarm probability is shared by every test (Bonferroni)
            tests = len(cfg.detector_windows) + (1 if cfg.glr_window else 0)
            share = cfg.false_alarm_probability / tests
            self.detector = WindowedSum.create(
                runs, cfg.detector_windows, N, share * len(cfg.detector_windows)
            )
            if cfg.glr_window:
                self.glr = BiasGLR.create(
                    model, self.fixed.K, self.fixed.S_inv, runs, cfg.glr_window, share, compiled
                )
        self.clearing = WindowedSum.create(runs, cfg.clear_window, N, cfg.clear_probability)
        self.bank = HypothesisBank(
            model,
            cfg.actuator_bias_std,
            cfg.actuator_bias_initial_std,
            cfg.actuator_effectiveness_std,
            cfg.actuator_effectiveness_initial_std,
        )
        self.channel_names = tuple(model.measurement_names) + tuple(model.input_names)
        n = model.n_states
        self.bank_schedule = BankSchedule.empty(  # a bank's longest life: its replay, then m
            self._history_length() + cfg.isolation_steps + 1,
            self.bank.inputs(), n, n + HypothesisBank.EXTRA, N, on=runs > 1,
        )  # fmt: skip
        self.reset()
        if compiled:
            self._load_kernels()

    def _load_kernels(self) -> None:
        """Compile or load the kernels now, not at the first step that needs them: before the
        first measurement, and for no run, they change nothing."""
        N, kernels = self.model.n_measurements, self.kernels
        z, u = np.zeros((self.runs, N)), np.zeros((self.runs, self.model.n_inputs))
        kernels.run_steady(self, self.constants, z, u)
        kernels.steady_runs(self, z, u)
        kernels.report_view(self, 0)  # the active filter's view, which no step has read yet
        present = np.arange(N) > 0  # and the general step's update, one channel left out
        self.update(self.okf.x[:1], self.okf.P[:1], z[:1], present, self.model.H, self.model.R)

    @cached_property
    def constants(self) -> Any:
        """What the kernels take of the model and the tests (``compiled_step.Constants``)."""
        from fdi_service.estimation.compiled_step import Constants

        return Constants.of(self)

    # ----------------------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget everything: the next step initialises from its measurement."""
        R, n, N, p = self.runs, self.model.n_states, self.model.n_measurements, self.model.n_inputs
        cfg = self.config
        self.j = 0
        # the arrays below are all new: what the kernels keep of them is forgotten
        self.kernel_arguments = self.kernels.KernelArguments() if self.compiled else None
        if getattr(self, "mode", None) is None:
            self.mode = np.full(R, NOMINAL, dtype=np.int8)
        fire(self.mode, slice(None), "restart")  # every run back to NOMINAL
        self.verdict = Verdict.empty(R)
        self.okf = NominalFilter.empty(R, self.fixed, N)
        self.pair = AdaptivePair.empty(R, self.fixed, N, cfg.adaptation_window)
        self.iso = Isolation.empty(R, n, N, self.bank.size, n + HypothesisBank.EXTRA)
        self.screens = Screens.empty(R, N)
        self.history = History.empty(R, self._history_length(), n, N, p)
        self.everyone = np.arange(R)
        self.all_present = np.ones((R, N), dtype=bool)
        self.quiet = False  # every run on the quiet path (see _quiet)
        self.kernel_out = KernelOutputs.empty(R, n, N)  # what the steady kernel writes for us
        self.scratch_age = np.zeros(R, dtype=np.int64)  # the GLR's age when there is no GLR
        self.inputs = Inputs.empty(R, p, cfg.unknown_input_std)
        self.input_var: np.ndarray | None = None  # (R, p) error variance of held inputs
        self.input_noise: np.ndarray | None = None  # (R, n, n) B diag(input_var) B^T
        self.detector.reset(np.arange(R))
        self.clearing.reset(np.arange(R))
        if self.glr is not None:
            self.glr.reset(np.arange(R))

    def _history_length(self) -> int:
        """Steps the history ring keeps: what the bank looks back over (one step more, as its
        replay runs a step after the alarm), and eq. 6's window seed."""
        cfg = self.config
        longest_test = max(max(cfg.detector_windows), cfg.glr_window)
        return max(cfg.bank_lookback + longest_test + 1, cfg.adaptation_window - 1)

    # ----------------------------------------------------------------------------- step
    def step(self, z: np.ndarray, u: np.ndarray) -> BatchStep:
        R, N, p = self.runs, self.model.n_measurements, self.model.n_inputs
        z = np.ascontiguousarray(z, dtype=float).reshape(R, N)
        u = np.ascontiguousarray(u, dtype=float).reshape(R, p)
        if not self.compiled:
            return self.general_step(z, u)
        events = self.steady_step(z, u)
        if events is not None:
            return self._collect(self.j - 1, self.kernel_out.usable, [None] * R, events)
        steady = self.kernels.steady_runs(self, z, u) if R > 1 else None
        if steady is None or not steady.size:
            return self.general_step(z, u)
        # the runs in a compiled case compiled, the others in numpy, in the same step
        flagged = self.kernels.run_steady(self, self.constants, z, u, steady)
        self._note_screens()
        events = self._finish_steady(self.j, flagged, z, u)
        return self.general_step(z, u, done=steady, events=events)

    def steady_step(self, z: np.ndarray, u: np.ndarray) -> list[tuple[int, FaultEvent]] | None:
        """The compiled step (``step_kernels.steady_step``) when every run is in a compiled
        case (``step_kernels.case``), finished here for the runs it flags; None (nothing done)
        otherwise. z (R, N) and u (R, p) C-contiguous floats."""
        flagged = self.kernels.run_steady(self, self.constants, z, u)
        if flagged < 0:
            return None
        j = self.j
        self.j += 1
        self.quiet = False  # the numpy quiet path is the oracle's; this one needs no flag
        self._note_screens()
        return self._finish_steady(j, flagged, z, u)

    def _note_screens(self) -> None:
        """After a kernel step, whether any screen counts a channel (the numpy paths' flags):
        only a SCREENED run can have started or ended a count."""
        screens = self.screens
        if self.kernel_out.screened[0] or screens.any_missing or screens.any_frozen:
            screens.any_missing = bool(screens.missing_steps.any())
            screens.any_frozen = bool(screens.frozen_steps.any())

    def _finish_steady(self, j, flagged, z, u) -> list[tuple[int, FaultEvent]]:
        """The runs the kernel flagged: the numpy work of an alarm, a decision (an isolating
        run the kernel flagged DECIDED) or a clearing."""
        self.input_var = self.input_noise = None  # every input of these runs was known
        events: list[tuple[int, FaultEvent]] = []
        if flagged:
            from fdi_service.estimation.step_kernels import CLEARED, DECIDED

            flags = self.kernel_out.flags
            self._steady_alarms(j, z, u, events)
            decided = np.flatnonzero(flags == DECIDED)
            if decided.size:
                self._decide(j, decided, events)
            self._clear(j, np.flatnonzero(flags == CLEARED), events)
        return events

    def _steady_alarms(self, j, z, u, events) -> None:
        """The runs that raised an alarm: the transition and its events. The kernel started
        the isolation of those with every channel usable (STARTED); for one whose screens
        leave a channel out (ALARM) numpy does as the general step does: the start of its
        isolation (from the history before this step), its first adaptive and isolation step
        without that channel, then its history entry."""
        from fdi_service.estimation.step_kernels import ALARM, STARTED

        out = self.kernel_out
        detected = np.flatnonzero((out.flags == STARTED) | (out.flags == ALARM))
        if not detected.size:
            return
        alarmed = np.flatnonzero(out.flags == ALARM)
        if alarmed.size:
            x_before, P_before = out.x_before[alarmed], out.P_before[alarmed]
            self._start_isolation(j, alarmed, x_before, P_before, out.span[alarmed])
        self._detected(j, detected, events)
        if alarmed.size:
            present = out.usable[alarmed]
            self._adaptive_step(alarmed, z[alarmed], present, u[alarmed])
            self._add_isolation_terms(j, alarmed, z, out.usable, u)
            self.history.push(
                alarmed,
                x=x_before,
                P=P_before,
                z=np.where(present, z[alarmed], 0.0),
                present=present,
                u=u[alarmed],
                u_var=0.0,
                innovation=self.okf.innovation[alarmed],
            )
        self._decide_when_full(j, detected, events)

    def general_step(self, z: np.ndarray, u: np.ndarray, done=None, events=None) -> BatchStep:
        """The numpy step of any case (z, u as in ``steady_step``), for every run but those
        ``done`` (indices) by the compiled kernel this step, whose ``events`` it adds to."""
        j = self.j
        self.j += 1
        if self.kernel_arguments is not None:  # the numpy step replaces some arrays
            self.kernel_arguments.forget()
        if done is None and self._quiet(z, u):
            self.inputs.observe(u)
            self.input_var = self.input_noise = None
            return self._quiet_step(j, z, u)
        rejected = self._rejections(z)
        ok = np.array([reason is None for reason in rejected])
        stepped = np.zeros(self.runs, dtype=bool)
        if done is not None:
            stepped[done] = True
        u = self._known_inputs(u, ~ok | stepped)  # a stepped run has learnt its inputs
        present = np.isfinite(z)
        if done is not None:
            present[done] = self.kernel_out.usable[done]
        events = [] if events is None else events
        fresh = ok & ~self.verdict.initialised
        if fresh.any():
            self._initialise(np.flatnonzero(fresh), z, present)
        running = np.flatnonzero(ok & ~fresh & ~stepped)
        if running.size:
            self._track_dropouts(j, running, present, events)
            present = self._screen_frozen(j, running, z, present, events)
            self._advance(j, running, z, present, u, events)
        self.quiet = bool(
            self.verdict.initialised.all()
            and (self.mode == NOMINAL).all()
            and self.okf.steady.all()
            and (self.verdict.age > self.config.startup_holdoff_steps).all()
            and not (self.screens.any_missing or self.screens.any_frozen)
        )
        return self._collect(j, present, rejected, events)

    def _quiet(self, z: np.ndarray, u: np.ndarray) -> bool:
        """The common case in flight, which needs no per-run bookkeeping: every run nominal,
        past its hold-off, at the Riccati fixed point, with every channel present, in range and
        moving, and every input in range. (NaN fails the range test.)"""
        limit = self.config.max_abs_value
        return (
            self.quiet
            and bool(np.abs(z).max() <= limit)
            and bool(np.abs(u).max() <= limit)
            and not (z == self.screens.last_z).any()
        )

    def _quiet_step(self, j: int, z: np.ndarray, u: np.ndarray) -> BatchStep:
        """Same numbers as the general step in the quiet case, with whole-array operations."""
        model, everyone = self.model, self.everyone
        self.verdict.age += 1
        x_before, P_before = self.okf.x, self.okf.P
        self.okf.x, innovation, self.okf.whitened, self.okf.nqi = self._steady_okf(x_before, z, u)
        self.okf.innovation = innovation
        self.okf.dof[:] = model.n_measurements
        self.okf.fast_path[:] = True
        self.screens.last_z = z.copy()
        events: list[tuple[int, FaultEvent]] = []
        self._detect(j, slice(None), x_before, P_before, events)  # a slice: views, no copies
        if events:  # a detection: the adaptive filters and the bank start this very step
            alarmed = everyone[self.mode != NOMINAL]
            self._adaptive_step(alarmed, z[alarmed], self.all_present[alarmed], u[alarmed])
            isolating = everyone[self.mode == ISOLATING]
            self._isolate(j, isolating, z, self.all_present, u, events)
            self.quiet = False
        self.history.push(
            everyone,
            x=x_before,
            P=P_before,
            z=z,
            present=self.all_present,
            u=u,
            u_var=0.0,
            innovation=innovation,
        )
        if not events:
            return self._batch_step(
                j,
                estimate=self.okf.x.copy(),
                estimate_std=np.tile(self.fixed.std, (self.runs, 1)),
                innovation=innovation.copy(),
                fault_class=self.verdict.fault_class.copy(),
                channel=self.verdict.channel.copy(),
                missing=~self.all_present,
                rejected=[None] * self.runs,
                events=events,
            )
        return self._collect(j, self.all_present, [None] * self.runs, events)

    def _known_inputs(self, u: np.ndarray, refused: np.ndarray) -> np.ndarray:
        """An unknown input (NaN, infinite or beyond ``max_abs_value``) is not a fault and not
        a reason to refuse the step: it is held at its last known value, and the error of
        holding it, B diag(var) B^T, is added to the process noise of every filter (OKF, RKF,
        AKF, the bank) this step. A refused step leaves the inputs' record as it was."""
        u, self.input_var = self.inputs.fill(u, self.config.max_abs_value, refused)
        self.input_noise = None
        if self.input_var is not None:
            B = self.model.B
            self.input_noise = np.einsum("ik,rk,jk->rij", B, self.input_var, B)
        return u

    def _rejections(self, z: np.ndarray) -> list[str | None]:
        """Why each run's step is refused, or None. NaN in z is a missing channel, not a fault;
        an infinite or absurdly large value (beyond ``max_abs_value``, where eq. 6 would
        overflow) is refused, naming the channel."""
        limit = self.config.max_abs_value
        bad_z = np.abs(z) > limit  # inf too; NaN compares False (a missing channel)
        reasons: list[str | None] = [None] * self.runs
        if not bad_z.any():
            return reasons
        for run in np.flatnonzero(bad_z.any(axis=1)):
            names = [self.model.measurement_names[i] for i in np.flatnonzero(bad_z[run])]
            reasons[run] = f"measurement {', '.join(names)} infinite or beyond +-{limit:g}"
        return reasons

    def _initialise(self, runs: np.ndarray, z: np.ndarray, present: np.ndarray) -> None:
        """x(0/0) = H^+ z(0) over the channels present, P(0/0) = P_ss + H^+ R H^+T.

        x(0/0) carries the first measurement's noise, so its covariance is added to the
        steady-state one: the first innovations are then consistent and slow states (altitude)
        do not look biased to the detector while they settle. The filter runs the full
        covariance update until P reaches the Riccati fixed point, then the fast path.
        """
        Hm = self.model.H * present[runs][:, :, None]
        H_pinv = np.linalg.pinv(Hm)
        self.okf.x[runs] = np.einsum("rij,rj->ri", H_pinv, np.where(present[runs], z[runs], 0))
        self.screens.seen[runs] = present[runs]
        self.okf.P[runs] = self.fixed.P + H_pinv @ self.model.R @ transpose(H_pinv)
        self.okf.steady[runs] = False
        self.verdict.initialised[runs] = True
        self.okf.innovation[runs] = 0.0

    def _nominal_filter(self, runs, x_before, z, present, u) -> None:
        """The OKF step (eqs. 1-5, 18) for ``runs``; results go to x, P, nqi, dof, innovation.

        While every channel is present and P sits at the Riccati fixed point, P and the gain
        do not change from step to step, so the steady-state gain is used and the covariance
        recursion skipped: the same numbers, without the matrix work. Any missing channel
        takes the full update, and the run returns to the fast path once P has converged; so
        does an unknown input, whose error adds to the process noise.
        """
        model = self.model
        full = present.all(axis=1) & self.okf.steady[runs]
        if self.input_noise is not None:
            full &= ~self.inputs.unknown_steps[runs].any(axis=1)
        fast, slow = runs[full], runs[~full]
        self.okf.fast_path[runs] = full
        if fast.size:
            x, innovation, whitened, nqi = self._steady_okf(x_before[full], z[full], u[full])
            self.okf.x[fast], self.okf.whitened[fast], self.okf.nqi[fast] = x, whitened, nqi
            self.okf.dof[fast] = model.n_measurements
            self.okf.innovation[fast] = innovation
        if slow.size:
            x_prior = predict_state(x_before[~full], model.A, u[~full] @ model.B.T)
            P_prior = predict_covariance(self.okf.P[slow], model.A, self.fixed.D)
            if self.input_noise is not None:
                P_prior = P_prior + self.input_noise[slow]
            result = self.update(x_prior, P_prior, z[~full], present[~full], model.H, model.R)
            self.okf.x[slow], self.okf.P[slow] = result.x, result.P
            self.okf.nqi[slow], self.okf.dof[slow] = result.nqi, result.dof.astype(int)
            self.okf.innovation[slow] = result.innovation
            gap = np.abs(result.P - self.fixed.P).max(axis=(1, 2))
            self.okf.steady[slow] = gap <= 1e-9 * self.fixed.P_scale

    def _steady_okf(self, x_before, z, u) -> tuple[np.ndarray, ...]:
        """The OKF at its Riccati fixed point (eqs. 1-5 with the steady gain), and eq. 18:
        posterior x, innovation, whitened innovation S^-1 Delta and NQI, for rows of runs."""
        model = self.model
        x_prior = x_before @ model.A.T + u @ model.B.T
        innovation = z - x_prior @ model.H.T
        whitened = innovation @ self.fixed.S_inv
        nqi = np.sum(innovation * whitened, axis=1)
        return x_prior + innovation @ self.fixed.K.T, innovation, whitened, nqi

    def _advance(self, j, runs, z, present, u, events) -> None:
        self.verdict.age[runs] += 1
        mode = self.mode[runs]
        x_before = self.okf.x[runs].copy()
        handling = mode != NOMINAL
        if handling.any():
            x_before[handling] = self._active_estimate(runs[handling])
        P_before = self.okf.P[runs].copy()
        self._nominal_filter(runs, x_before, z[runs], present[runs], u[runs])

        # the detector starts collecting evidence only after the start-up hold-off, so the
        # initial transient never enters its windows
        watching = (mode == NOMINAL) & (self.verdict.age[runs] > self.config.startup_holdoff_steps)
        if watching.any():
            self._detect(j, runs[watching], x_before[watching], P_before[watching], events)
        adaptive = runs[self.mode[runs] != NOMINAL]
        if adaptive.size:
            self._adaptive_step(adaptive, z[adaptive], present[adaptive], u[adaptive])
        isolating = runs[self.mode[runs] == ISOLATING]
        if isolating.size:
            self._isolate(j, isolating, z, present, u, events)
        handled = runs[(mode == SENSOR_FAULT) | (mode == ACTUATOR_FAULT)]
        if handled.size:
            self._check_cleared(j, handled, events)
        self.history.push(
            runs,
            x=x_before,
            P=P_before,
            z=np.where(present[runs], z[runs], 0.0),
            present=present[runs],
            u=u[runs],
            u_var=0.0 if self.input_var is None else self.input_var[runs],
            innovation=self.okf.innovation[runs],
        )

    # ------------------------------------------------------------------ detection (eqs 18-20)
    def _detect(self, j, runs, x_before, P_before, events) -> None:
        self.detector.push(runs, self.okf.nqi[runs], self.okf.dof[runs])
        statistic, threshold, span = self.detector.statistic(runs)
        if self.glr is not None:
            statistic, threshold, span = self._bias_test(runs, statistic, threshold, span)
        self.verdict.statistic[runs], self.verdict.statistic_threshold[runs] = statistic, threshold
        alarm = statistic > threshold
        if alarm.any():
            detected = self.everyone[runs][alarm]
            self._alarm(j, detected, x_before[alarm], P_before[alarm], span[alarm], events)

    def _alarm(self, j, detected, x_before, P_before, span, events) -> None:
        """Eq. 20 fired for ``detected``: start isolating, and say so."""
        self._start_isolation(j, detected, x_before, P_before, span)
        self._detected(j, detected, events)

    def _detected(self, j, detected, events) -> None:
        """The transition of ``detected``, whose isolation has started, and its events."""
        fire(self.mode, detected, "detected")
        statistic = self.verdict.statistic[detected]
        threshold = self.verdict.statistic_threshold[detected]
        for run, stat, thr in zip(detected, statistic, threshold, strict=True):
            detail = f"test statistic {stat:.1f} > {thr:.1f}"
            events.append((int(run), self._event("detected", j, run, detail)))

    def _bias_test(self, runs, statistic, threshold, span) -> tuple[np.ndarray, ...]:
        """Add the GLR bias test; report whichever test is closer to (or over) its threshold,
        with how many steps back its evidence reaches (window width, or GLR onset age).

        The GLR signatures assume the steady-state gain, so a run off the fast path (a channel
        missing, P not converged) restarts its GLR instead of testing a wrong signature.
        """
        usable = self.okf.fast_path[runs]
        if usable.all():
            glr_stat, _, glr_age = self.glr.push(runs, self.okf.whitened[runs])
            return self._closer(statistic, threshold, span, glr_stat, glr_age)
        self.glr.reset(runs[~usable])
        if not usable.any():
            return statistic, threshold, span
        glr_stat = np.zeros(runs.size)
        glr_age = np.ones(runs.size, dtype=int)
        glr_stat[usable], _, glr_age[usable] = self.glr.push(
            runs[usable], self.okf.whitened[runs[usable]]
        )
        return self._closer(statistic, threshold, span, glr_stat, glr_age)

    def _closer(self, statistic, threshold, span, glr_stat, glr_age) -> tuple[np.ndarray, ...]:
        """Per run, the NQI-window or the GLR figures, whichever is nearer its threshold."""
        glr_thr = self.glr.threshold
        with np.errstate(invalid="ignore"):  # 0 * inf for a window without data: False
            closer = glr_stat * threshold > statistic * glr_thr
        return (
            np.where(closer, glr_stat, statistic),
            np.where(closer, glr_thr, threshold),
            np.where(closer, glr_age, span),
        )

    def _start_isolation(self, j, runs, x_before, P_before, span) -> None:
        """RKF and AKF start from the nominal posterior before tau; the bank from further back:
        ``bank_lookback`` steps before the oldest step the alarming test drew on (``span``),
        so that a slow fault (a drift found by the long window) is judged from before it began.

        The bank's replay of those steps is the costliest work of the supervisor, so it runs at
        the next step (which replays one step more): the step that raises the alarm, and so the
        "detected" alert, is not held up by it. (``step_kernels.start_isolation`` is its
        compiled twin, for one run; the transition is the caller's.)
        """
        self.iso.tau[runs] = j
        if self.glr is not None:
            self.glr.reset(runs)
        self.pair.x[runs] = x_before[:, None, :]
        self.pair.P[runs] = P_before[:, None, :, :]
        width = self.config.adaptation_window
        seed = min(width - 1, self.history.x.shape[1])
        values = np.zeros((runs.size, width, self.model.n_measurements))
        seen = np.zeros_like(values, dtype=bool)
        if seed:
            # the last M - 1 slots: the adaptive step's push shifts them to the front and puts
            # this step's innovation last, so eq. 6 sees M samples from tau on
            values[:, -seed:] = self.history.ordered("innovation", runs)[:, -seed:]
            seen[:, -seed:] = self.history.ordered("present", runs)[:, -seed:]
            valid = np.arange(seed)[None, :] >= (seed - self.history.depth(runs))[:, None]
            seen[:, -seed:] &= valid[:, :, None]
        self.pair.windows.values[runs] = values[:, None]
        self.pair.windows.present[runs] = seen[:, None]
        self.iso.eps_sum[runs] = 0.0
        self.iso.eps_terms[runs] = 0
        self.iso.eps[runs] = np.nan
        self.iso.scale_sum[runs] = 0.0
        self.iso.fading_sum[runs] = 0.0
        back = np.minimum(span - 1 + self.config.bank_lookback, self.history.depth(runs))
        self.iso.bank_backlog[runs] = back + 1  # by the next step, this step is in the history too

    def _start_bank(self, runs, back: int) -> None:
        """Start the bank ``back`` steps ago and replay the history up to the last step."""
        start = self.history.x.shape[1] - back
        past = {
            name: self.history.ordered(name, runs)[:, start:]
            for name in ("x", "P", "z", "present", "u", "u_var")
        }
        state = self.bank.start(past["x"][:, 0], past["P"][:, 0])
        for slot in range(back):
            z, present, u = past["z"][:, slot], past["present"][:, slot], past["u"][:, slot]
            self.bank.step(state, z, present, u, past["u_var"][:, slot])
        self.iso.bank.store(runs, state)
        self.iso.schedule_step[runs] = -1  # every hypothesis carries its own P

    def _bank_step(self, j, runs, z, present, u) -> None:
        """Replay the backlog of runs detected at the last step, then step every started bank."""
        if self.config.isolation == "paper":
            return  # eq. 22 needs no bank
        started = runs[self.iso.tau[runs] < j]
        due = started[self.iso.bank_backlog[started] > 0]
        for steps_back in np.unique(self.iso.bank_backlog[due]):
            group = due[self.iso.bank_backlog[due] == steps_back]
            self._start_bank(group, int(steps_back))
        self.iso.bank_backlog[due] = 0
        if not started.size:
            return
        self.iso.leave_schedule(started, self.bank_schedule)
        state = self.iso.bank.subset(started)
        zs = np.where(present[started], z[started], 0.0)
        u_var = None if self.input_var is None else self.input_var[started]
        self.bank.step(state, zs, present[started], u[started], u_var)
        self.iso.bank.store(started, state)

    # ------------------------------------------------------------ adaptive filters (6-17)
    def _adaptive_step(self, runs, z, present, u) -> None:
        model = self.model
        x_prior = predict_state(self.pair.x[runs], model.A, (u @ model.B.T)[:, None, :])
        APA = model.A @ self.pair.P[runs] @ model.A.T
        if self.input_noise is not None:  # the error of a held input, as in the OKF
            APA = APA + self.input_noise[runs][:, None]
        predicted_z = np.einsum("ij,rkj->rki", model.H, x_prior)
        innovation = np.where(present[:, None, :], z[:, None, :] - predicted_z, 0.0)
        windows = self.pair.windows
        window = InnovationWindow(windows.values[runs], windows.present[runs])
        window.push(innovation, np.broadcast_to(present[:, None, :], innovation.shape))
        windows.values[runs], windows.present[runs] = window.values, window.present
        sample_cov, counts = window.sample_covariance()
        P_nominal = APA[:, RKF] + self.fixed.D
        predicted = model.H @ P_nominal @ model.H.T
        s_star = scale_factors(sample_cov[:, RKF], counts[:, RKF], predicted, self.fixed.R_pinv)
        propagated = model.H @ APA[:, AKF] @ model.H.T
        phi_star = fading_factors(
            sample_cov[:, AKF],
            counts[:, AKF],
            propagated,
            model.R,
            self.fixed.H_pinv,
            self.fixed.DHt_pinv,
            np.diag(self.fixed.D),
        )
        P_prior = np.stack([P_nominal, APA[:, AKF] + scaled_noise(self.fixed.D, phi_star)], axis=1)
        P_prior = 0.5 * (P_prior + transpose(P_prior))
        R_eff = np.stack(
            [
                scaled_noise(model.R, s_star),
                np.broadcast_to(model.R, s_star.shape + s_star.shape[-1:]),
            ],
            axis=1,
        )
        result = self.update(x_prior, P_prior, z[:, None, :], present[:, None, :], model.H, R_eff)
        self.pair.x[runs], self.pair.P[runs] = result.x, result.P
        self.pair.innovation[runs] = result.innovation
        self.pair.scale[runs], self.pair.fading[runs] = s_star, phi_star
        self.pair.correction_sq[runs] = np.sum(result.correction**2, axis=-1)

    # --------------------------------------------------------------- isolation (eqs 21-22)
    def _isolate(self, j, runs, z, present, u, events) -> None:
        self._add_isolation_terms(j, runs, z, present, u)
        self._decide_when_full(j, runs, events)

    def _add_isolation_terms(self, j, runs, z, present, u) -> None:
        """One more step of evidence: eq. 21 into eq. 22's running mean, the sums that name
        the channel in "paper" mode, the bank (``step_kernels.add_isolation_terms``)."""
        self.iso.eps_sum[runs] += self.pair.correction_sq[runs]
        self.iso.scale_sum[runs] += self.pair.scale[runs]
        self.iso.fading_sum[runs] += self.pair.fading[runs]
        self._bank_step(j, runs, z, present, u)
        self.iso.eps_terms[runs] += 1
        steps = self.iso.eps_terms[runs]  # terms of eq. 22 so far (accepted steps k = tau..j)
        self.iso.eps[runs] = self.iso.eps_sum[runs] / steps[:, None]

    def _decide_when_full(self, j, runs, events) -> None:
        """Decide the runs whose eq. 22 window of m + 1 terms is full."""
        done = runs[self.iso.eps_terms[runs] == self.config.isolation_steps + 1]
        if done.size:
            self._decide(j, done, events)

    def _decide(self, j, runs, events) -> None:
        m = self.config.isolation_steps
        self.iso.eps[runs] = paper_criterion(self.iso.eps_sum[runs], m)
        if self.config.isolation == "paper":
            actuator = self.iso.eps[runs, AKF] < self.iso.eps[runs, RKF]
            sensor_channel = np.argmax(self.iso.scale_sum[runs], axis=-1)
            actuator_channel = self.model.n_measurements + actuator_from_fading(
                self.iso.fading_sum[runs] / (m + 1), self.model.B
            )
            channel = np.where(actuator, actuator_channel, sensor_channel)
            confidence = np.full(runs.size, np.nan)
        else:
            sums = self.iso.bank
            best, confidence = self.bank.decide(sums.nqi_sum[runs], sums.dof_sum[runs])
            actuator, channel = self.bank.names_actuator[best], self.bank.channels[best]
        for transition, chosen in (("isolated_sensor", ~actuator), ("isolated_actuator", actuator)):
            if chosen.any():
                fire(self.mode, runs[chosen], transition)
        self.verdict.fault_class[runs] = np.where(actuator, ACTUATOR, SENSOR)
        self.verdict.channel[runs] = channel
        self.verdict.fault_steps[runs] = 0
        self.iso.schedule_step[runs] = -1  # their banks are done: off the schedule
        self.clearing.reset(runs)
        for run, conf in zip(runs, confidence, strict=True):
            detail = f"using {MODES[self.mode[run]].filter.upper()}"
            confidence_or_none = None if np.isnan(conf) else float(conf)
            events.append((int(run), self._event("isolated", j, run, detail, confidence_or_none)))

    # ------------------------------------------------------------------------ clearing
    def _check_cleared(self, j, runs, events) -> None:
        self.clearing.push(runs, self.okf.nqi[runs], self.okf.dof[runs])
        self.verdict.fault_steps[runs] += 1
        statistic, threshold, _ = self.clearing.statistic(runs)
        self.verdict.statistic[runs], self.verdict.statistic_threshold[runs] = statistic, threshold
        cleared = runs[
            (self.verdict.fault_steps[runs] >= self.config.clear_window) & (statistic < threshold)
        ]
        self._clear(j, cleared, events)

    def _clear(self, j, cleared, events) -> None:
        """The nominal model explains ``cleared`` again: back to the OKF from the active
        filter's estimate."""
        if not cleared.size:
            return
        self.okf.x[cleared] = self._active_estimate(cleared)
        fire(self.mode, cleared, "cleared")
        for run in cleared:
            events.append(
                (int(run), self._event("cleared", j, run, "nominal model consistent again"))
            )
        self.verdict.fault_class[cleared] = NO_CLASS
        self.verdict.channel[cleared] = -1
        self.iso.eps[cleared] = np.nan
        self.pair.scale[cleared] = 1.0
        self.pair.fading[cleared] = 1.0
        self.detector.reset(cleared)

    # --------------------------------------------------------------------- dropouts
    def _track_dropouts(self, j, runs, present, events) -> None:
        """A channel absent for ``dropout_steps`` steps is a sensor dropout; back is cleared.

        Only a channel that has delivered data since start-up can drop out: an aircraft that
        never sends a channel (no AOA_SSA, say) runs without it and is not in alarm for it.
        """
        self.screens.seen[runs] |= present[runs]
        if not self.screens.any_missing and present[runs].all():
            return
        lost = ~present[runs] & self.screens.seen[runs]
        limit = self.config.dropout_steps
        self._count_condition(j, runs, lost, self.screens.missing_steps, limit, "dropout", events)
        self.screens.any_missing = bool(self.screens.missing_steps.any())

    def _screen_frozen(self, j, runs, z, present, events) -> np.ndarray:
        """A channel repeating the very same value for ``frozen_steps`` steps is stuck.

        Real sensor noise never repeats a value bit for bit for a second; a frozen channel is
        left out of every filter until it moves again. Returns the channels usable this step.
        """
        limit = self.config.frozen_steps
        if not limit:
            return present
        repeat = present[runs] & (z[runs] == self.screens.last_z[runs])
        self.screens.last_z[runs] = np.where(present[runs], z[runs], np.nan)
        if not (self.screens.any_frozen or repeat.any()):
            return present
        self._count_condition(j, runs, repeat, self.screens.frozen_steps, limit, "stuck", events)
        self.screens.any_frozen = bool(self.screens.frozen_steps.any())
        usable = present.copy()
        usable[runs] &= self.screens.frozen_steps[runs] < limit
        return usable

    def _count_condition(self, j, runs, condition, counter, limit, name, events) -> None:
        """Count consecutive steps of a per-channel condition; fire the screen's transition
        (``dropout`` or ``stuck``) when it reaches ``limit`` and ``restored`` when it ends.
        Screens keep the mode: the channel leaves (rejoins) the filters, nothing more."""
        now, fired, back = screen_counts(counter[runs], condition, limit)
        counter[runs] = now
        details = screen_details(name, limit)
        raised, ended = np.nonzero(fired), np.nonzero(back)
        for (positions, channels), transition, detail in (
            (raised, name, details[0]),
            (ended, "restored", details[1]),
        ):
            if not positions.size:
                continue
            kind = fire(self.mode, runs[positions], transition).event
            for run, channel in zip(runs[positions], channels, strict=True):
                events.append((int(run), self._channel_event(kind, j, run, channel, detail)))

    def _channel_event(self, kind: EventType, j, run, channel, detail) -> FaultEvent:
        return FaultEvent(
            type=kind,
            step=j,
            fault_class=FaultClass.SENSOR,
            channel=self.model.measurement_names[channel],
            nqi=float(self.okf.nqi[run]),
            eps_rkf=None,
            eps_akf=None,
            confidence=None if kind is EventType.RESTORED else 1.0,
            detail=detail,
            mode=MODES[self.mode[run]],
        )

    # ---------------------------------------------------------------------- results
    def adaptive_view(self) -> tuple[np.ndarray, np.ndarray]:
        """The RKF and AKF estimates (R, 2, n) and their eq. 21 statistic (R, 2) of the last
        step, NaN for runs where they are idle (nominal). For figures and evaluation."""
        idle = (self.mode == NOMINAL)[:, None]
        estimates = np.where(idle[:, :, None], np.nan, self.pair.x)
        return estimates, np.where(idle, np.nan, self.pair.correction_sq)

    def _active_estimate(self, runs) -> np.ndarray:
        mode = self.mode[runs]
        adaptive = np.where(mode == ACTUATOR_FAULT, AKF, RKF)
        estimate = self.pair.x[runs, adaptive]
        return np.where((mode == NOMINAL)[:, None], self.okf.x[runs], estimate)

    def _active_variance(self) -> np.ndarray:
        """The diagonal of the active filter's P per run (what the result's std needs; the
        whole matrices of every run would be copied for it)."""
        adaptive = np.where(self.mode == ACTUATOR_FAULT, AKF, RKF)
        chosen = np.diagonal(self.pair.P, axis1=-2, axis2=-1)[self.everyone, adaptive]
        okf = np.diagonal(self.okf.P, axis1=-2, axis2=-1)
        return np.where((self.mode == NOMINAL)[:, None], okf, chosen)

    def _event(self, kind: str, j, run, detail, confidence=None) -> FaultEvent:
        """The event of a mode transition, built after it fired (``mode`` is the new one)."""
        kind = EventType(kind)
        named = kind is not EventType.DETECTED
        channel = int(self.verdict.channel[run])
        eps = self.iso.eps[run]
        return FaultEvent(
            type=kind,
            step=j,
            fault_class=CLASSES[int(self.verdict.fault_class[run])] if named else None,
            channel=self.channel_names[channel] if channel >= 0 and named else None,
            nqi=float(self.okf.nqi[run]),
            eps_rkf=None if np.isnan(eps[RKF]) else float(eps[RKF]),
            eps_akf=None if np.isnan(eps[AKF]) else float(eps[AKF]),
            confidence=confidence,
            detail=detail,
            mode=MODES[self.mode[run]],
        )

    def _collect(self, j, present, rejected, events) -> BatchStep:
        everyone, mode = self.everyone, self.mode
        adaptive = np.where(mode == ACTUATOR_FAULT, AKF, RKF)
        innovation = np.where(
            (mode == NOMINAL)[:, None],
            self.okf.innovation,
            self.pair.innovation[everyone, adaptive],
        )
        fault_class = self.verdict.fault_class.copy()
        channel = self.verdict.channel.copy()
        if self.screens.any_missing or self.screens.any_frozen:
            dropped = self.screens.missing_steps >= self.config.dropout_steps
            if self.config.frozen_steps:
                dropped |= self.screens.frozen_steps >= self.config.frozen_steps
            # no isolated fault, but a channel dropped out or stuck: report that channel
            only_dropped = (fault_class == NO_CLASS) & dropped.any(axis=1)
            fault_class[only_dropped] = SENSOR
            channel[only_dropped] = np.argmax(dropped[only_dropped], axis=1)
        return self._batch_step(
            j,
            estimate=self._active_estimate(everyone),
            estimate_std=np.sqrt(np.maximum(self._active_variance(), 0.0)),
            innovation=np.where(present, innovation, np.nan),
            fault_class=fault_class,
            channel=channel,
            missing=~present,
            rejected=rejected,
            events=events,
        )

    def _batch_step(self, j: int, **per_step: Any) -> BatchStep:
        """A BatchStep of this step's fresh arrays: the per-step ones given, the rest copied
        from the supervisor's state."""
        return BatchStep(
            step=j,
            mode=self.mode.copy(),
            nqi=self.okf.nqi.copy(),
            nqi_threshold=self.paper_thresholds[self.okf.dof],
            statistic=self.verdict.statistic.copy(),
            statistic_threshold=self.verdict.statistic_threshold.copy(),
            scale_factors=self.pair.scale.copy(),
            fading_factors=self.pair.fading.copy(),
            eps=self.iso.eps.copy(),
            channel_names=self.channel_names,
            inputs_unknown=self.inputs.unknown_steps > 0,
            **per_step,
        )


def _compiled_step() -> Any:
    """The compiled step's shell, imported (with numba) only by a compiled supervisor."""
    from fdi_service.estimation import compiled_step, kernels

    kernels.warm()
    return compiled_step


class Supervisor:
    """The single-aircraft supervisor: ``step(measurement, control) -> StepResult``.

    measurement is z(j) (N,), perturbations about trim, NaN for a missing channel; control is
    u(j-1) (p,), the input applied since the previous step. The first step initialises.
    """

    def __init__(
        self, model: LinearModel, config: SupervisorConfig | None = None, compiled: bool = True
    ) -> None:
        self._batch = BatchSupervisor(model, config, runs=1, compiled=compiled)

    @property
    def model(self) -> LinearModel:
        return self._batch.model

    @property
    def config(self) -> SupervisorConfig:
        return self._batch.config

    def reset(self) -> None:
        self._batch.reset()

    def step(self, measurement: np.ndarray, control: np.ndarray) -> StepResult:
        measurement = np.ascontiguousarray(measurement, dtype=float)
        control = np.ascontiguousarray(control, dtype=float)
        model = self._batch.model
        if measurement.shape != (model.n_measurements,):
            raise ValueError(
                f"measurement must have shape ({model.n_measurements},), got {measurement.shape}"
            )
        if control.shape != (model.n_inputs,):
            raise ValueError(f"control must have shape ({model.n_inputs},), got {control.shape}")
        z, u = measurement.reshape(1, -1), control.reshape(1, -1)
        batch = self._batch
        events = batch.steady_step(z, u) if batch.compiled else None
        if events is None:
            return batch.general_step(z, u).result(0)
        if batch.kernel_out.screened[0]:  # a channel left out: the general view
            return batch._collect(batch.j - 1, batch.kernel_out.usable, [None], events).result(0)
        return batch.kernels.steady_result(batch, batch.j - 1, tuple(e for _, e in events))
