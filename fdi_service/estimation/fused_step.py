"""The supervisor's whole compiled step (numba ``njit``): every run in a compiled case, nominal,
handling a fault or isolating one, in one kernel that reads the state by name from one struct
(``held_arguments.Held``).

The per-run pieces are ``step_kernels``' (the OKF, the tests, the RKF/AKF pair, the history)
and ``bank_kernels``' (the hypothesis bank and its covariance schedule). They meet here, in one
kernel, because numba compiles each kernel with every kernel it calls linked in and optimises
the whole again: a run's begin and end, the RKF/AKF step and the active filter's view, shared by
the nominal and the isolating runs, are then compiled once instead of once per top kernel.
"""

from __future__ import annotations

import numpy as np

from fdi_service.estimation.bank_kernels import bank_replay, present_all, run_bank_step
from fdi_service.estimation.kernels import kernel
from fdi_service.estimation.step_kernels import (
    ALARM,
    CLEARED,
    DECIDED,
    LEFT_ISOLATING,
    SCREENED,
    STARTED,
    adaptive_pair,
    begin_run,
    begin_screened_run,
    case,
    detect,
    end_run,
    isolating_pair,
    leave_out_unusable,
    report_active,
    screen,
    start_isolation,
    unstack,
    window_push,
    window_statistic,
)
from fdi_service.estimation.transitions import ISOLATING, NOMINAL


@kernel()
def steady_step(runs, check, j, z, u, held):
    """The whole supervisor step of ``runs`` in a compiled case (see ``step_kernels.case``;
    with ``check`` it is checked first, for every one of them), in place.

        Nominal runs: OKF (eqs. 1-5, steady gain), NQI (eq. 18), windowed sums (eqs. 19-20) and
        the GLR, whichever is nearer its threshold. One that raises an alarm at step j starts
        its isolation from the history before this step (``start_isolation``), takes its first
        RKF/AKF and isolation step and is flagged STARTED; one whose screens leave a channel out
        is flagged ALARM and left out of the history, for the shell to do all that (its RKF/AKF
        without the channel). Isolating runs: the OKF from the RKF's estimate, the RKF/AKF pair
        (eqs. 6-17), eq. 22's running mean of eq. 21 and the sums naming the channel, the bank
        (replaying its backlog first); flagged LEFT_ISOLATING, or DECIDED once their window of
        m + 1 terms is full, for the shell's decision. Runs handling a fault: the OKF restarted
        from the active filter's estimate for the clearing test, and the RKF/AKF pair; flagged
        CLEARED when the clearing test passes. Every run but an ALARM one then joins the
        history. ``held.model.matrices`` holds A, B, H, K, S_inv, D, R, R_pinv, H_pinv,
        DHt_pinv (``unstack``). The active filter's estimate, its std and innovation go to
        ``held.out.active_*`` (the OKF's std is the fixed point's, ``model.steady_std``). A
        SCREENED run's screens count first, and its OKF and history use the channels they
        leave (``out.usable``, R x N; every channel for the other runs); ``out.screened[0]``
        counts those runs. Returns the number of flagged runs, or -1 (nothing touched) when a
        run checked is in no compiled case.

    The state comes in one struct, ``held`` (``held_arguments.Held`` of the
    ``held_arguments.KernelState`` that ``compiled_step.kernel_state`` builds), read group by
    group: one argument to unbox at each call instead of 90.
    """
    limits, model, verdict, okf, pair = held.limits, held.model, held.verdict, held.okf, held.pair
    iso, screens, inputs, history, out = held.iso, held.screens, held.inputs, held.history, held.out
    mode, flags, usable = verdict.mode, out.flags, out.usable
    kinds = np.zeros(z.shape[0], dtype=np.int8)  # each run's case, found once
    for r in runs:
        kinds[r] = case(
            r, z, u, limits.max_abs_value, verdict.initialised, mode, inputs.unknown_steps,
            screens.last_z, screens.seen, screens.missing_steps, screens.frozen_steps,
            screens.dropout_limit, screens.frozen_limit,
        )  # fmt: skip
        if check and not kinds[r]:
            return -1
    N = z.shape[1]
    A, B, H, K, S_inv, D, R, R_pinv, H_pinv, DHt_pinv = unstack(model.matrices, okf.x, z, u)
    detector, glr, clearing = held.detector, held.glr, held.clearing
    glr_work = np.empty(glr.correlation.shape[1] * glr.correlation.shape[2])
    flags[:] = 0
    flagged = 0
    out.screened[0] = 0
    for r in runs:
        screened = kinds[r] == SCREENED
        out.screened[0] += screened
        for i in range(N):
            usable[r, i] = True
        if screened:
            screen(
                r, z, screens.last_z, screens.seen, screens.missing_steps, screens.frozen_steps,
                screens.frozen_limit, usable[r],
            )  # fmt: skip
            nqi, dof = begin_screened_run(
                r, z, u, A, B, H, K, S_inv, D, R, model.fixed_P, model.P_scale, verdict.age,
                out.x_before, out.P_before, okf.x, okf.P, okf.steady, okf.innovation,
                okf.whitened, okf.nqi, okf.dof, okf.fast_path, inputs.last, usable[r],
            )  # fmt: skip
        else:
            nqi, dof = begin_run(
                r, z, u, A, B, H, K, S_inv, D, R, model.fixed_P, model.P_scale, mode,
                verdict.age, out.x_before, out.P_before, okf.x, okf.P, okf.steady,
                okf.innovation, okf.whitened, okf.nqi, okf.dof, okf.fast_path, pair.x,
                screens.last_z, screens.seen, inputs.last,
            ), N  # fmt: skip
        if mode[r] == NOMINAL and verdict.age[r] > limits.holdoff:  # start-up transient out
            reach = detect(
                r, nqi, dof, detector.nqi, detector.dof, detector.widths, detector.tables,
                glr.threshold, glr.correlation, glr.age, glr.signature, glr.inverse_information,
                glr_work, okf.whitened, okf.fast_path, verdict.statistic, verdict.threshold,
            )  # fmt: skip
            if verdict.statistic[r] > verdict.threshold[r]:
                flagged += 1
                if not usable[r].all():  # its adaptive pair without them: the shell's
                    flags[r], out.span[r] = ALARM, reach
                    continue
                flags[r] = STARTED
                start_isolation(
                    r, j, reach, limits.lookback, out.x_before, out.P_before, iso.tau,
                    glr.correlation, glr.age, pair.x, pair.P, pair.window_values,
                    pair.window_present, history.innovation, history.present, history.count,
                    iso.eps_sum, iso.eps_terms, iso.eps, iso.scale_sum, iso.fading_sum,
                    iso.bank_backlog,
                )  # fmt: skip
        if flags[r] == STARTED or mode[r] == ISOLATING:
            isolating_pair(
                r, z, u, A, B, H, D, R, R_pinv, H_pinv, DHt_pinv, model.has_noise, pair.x,
                pair.P, pair.window_values, pair.window_present, pair.innovation,
                pair.correction_sq, pair.scale, pair.fading, iso.eps_sum, iso.scale_sum,
                iso.fading_sum, iso.eps_terms, iso.eps,
            )  # fmt: skip
        if mode[r] == ISOLATING:
            isolate(r, j, z, u, B, R, limits.use_bank, iso, history, held.bank, held.schedule,
                    model.fixed_P, model.P_scale)  # fmt: skip
            full = iso.eps_terms[r] == limits.isolation_steps + 1
            flags[r] = DECIDED if full else LEFT_ISOLATING
            flagged += 1
        elif mode[r] != NOMINAL:
            adaptive_pair(
                pair.x[r], pair.P[r], pair.window_values[r], pair.window_present[r], z[r], u[r],
                A, B, H, D, R, R_pinv, H_pinv, DHt_pinv, model.has_noise,
                pair.innovation[r], pair.correction_sq[r], pair.scale[r], pair.fading[r],
            )  # fmt: skip
            window_push(clearing.nqi[r], clearing.dof[r], nqi, N)
            verdict.fault_steps[r] += 1
            stat, thr, _ = window_statistic(
                clearing.nqi[r], clearing.dof[r], clearing.widths, clearing.tables
            )
            verdict.statistic[r], verdict.threshold[r] = stat, thr
            if verdict.fault_steps[r] >= limits.clear_window and stat < thr:
                flags[r] = CLEARED
                flagged += 1
        if flags[r] != STARTED:  # a started run's view is the shell's, after its transition
            report_active(
                r, mode[r], okf.x, okf.P, okf.steady, okf.innovation, pair.x, pair.P,
                pair.innovation, model.steady_std, out.active_x, out.active_std,
                out.active_innovation,
            )  # fmt: skip
        end_run(
            r, z, u, out.x_before, out.P_before, okf.innovation, history.x, history.P,
            history.z, history.present, history.u, history.u_var, history.innovation,
            history.count,
        )  # fmt: skip
        if screened:
            leave_out_unusable(r, z, history.z, history.present, history.count, usable[r])
    return flagged


@kernel(inline=True)
def isolate(r, j, z, u, B, R, use_bank, iso, history, bank, schedule, fixed_P, P_scale):
    """The bank's step of isolating run r after its first step (eq. 22's isolation with the
    bank): its backlog replayed from the history first, then this step, every channel present
    and every input known (the steady case)."""
    if not use_bank or iso.tau[r] >= j:
        return
    if iso.bank_backlog[r] > 0:
        bank_replay(
            r, iso.bank_backlog[r], bank.x, bank.P, bank.nqi_sum, bank.dof_sum, history.x,
            history.P, history.z, history.present, history.u, history.u_var, history.count,
            B, R, bank.A, bank.Q, bank.used, bank.H, bank.actuator, bank.pad_variance,
            schedule.origin, schedule.P, schedule.gain, schedule.whitening, schedule.built,
            schedule.step, fixed_P, P_scale,
        )  # fmt: skip
        iso.bank_backlog[r] = 0
    run_bank_step(
        r, bank.x, bank.P, bank.nqi_sum, bank.dof_sum, z[r], present_all(z[r]), u[r],
        np.zeros(u.shape[1]), B, R, bank.A, bank.Q, bank.used, bank.H, bank.actuator,
        schedule.P, schedule.gain, schedule.whitening, schedule.built, schedule.step,
    )  # fmt: skip
