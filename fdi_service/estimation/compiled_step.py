"""The shell of the compiled steady step: hands the supervisor's arrays to
``fused_step.steady_step`` and builds the light single-run result; and ``compiled_update``,
the general step's measurement update when the supervisor is compiled.

The arrays the kernels take are looked up once, in named groups (``kernel_state``,
``held_arguments.KernelState``), and kept (``KernelArguments``): the next step hands the same
state again instead of looking up some 90 arrays a call, in one numba struct
(``held_arguments``: one argument to unbox instead of 90; ``Kept``). Some numpy paths replace
arrays rather than write into them (``reset``, the quiet step, the inputs' record), and a stale
reference would step a copy, so ``reset`` and the general step forget the state. The work numpy
does for the runs a kernel flags (the transitions, an alarm of a run whose screens leave a
channel out, the decision, the clearing) writes in place; the tests check after every step that
the kept state holds the supervisor's arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fdi_service.estimation import held_arguments as ha
from fdi_service.estimation.detection import WindowedSum
from fdi_service.estimation.fused_step import steady_step
from fdi_service.estimation.held_arguments import Held, held
from fdi_service.estimation.isolation import HypothesisBank
from fdi_service.estimation.kalman import Update
from fdi_service.estimation.step_kernels import (
    masked_updates,
    ready_runs,
    report_active,
)
from fdi_service.estimation.transitions import AKF, CLASSES, MODES, RKF
from fdi_service.estimation.types import StepResult

if TYPE_CHECKING:
    from fdi_service.estimation.supervisor import BatchSupervisor


@dataclass(frozen=True)
class Constants:
    """What the kernel needs of the model and the tests, in the shapes it takes."""

    matrices: np.ndarray  # A, B, H, K, S_inv, D, R, R_pinv, H_pinv, DHt_pinv, flat, C order
    has_noise: np.ndarray  # (n,) states with process noise (eq. 16 fades only those)
    detector: tuple[np.ndarray, np.ndarray]  # widths, inf-padded chi-square tables
    clearing: tuple[np.ndarray, np.ndarray]
    glr_threshold: float
    glr_signature: np.ndarray
    glr_inverse_information: np.ndarray
    no_glr: np.ndarray  # (R, 0, 0): the kernel's "no GLR configured"
    bank: tuple[np.ndarray, ...]  # the hypotheses' A, Q, used channels, H, input, pad variance

    @classmethod
    def of(cls, supervisor: BatchSupervisor) -> Constants:
        model, fixed, glr = supervisor.model, supervisor.fixed, supervisor.glr
        noise = np.diag(fixed.D)
        matrices = (model.A, model.B, model.H, fixed.K, fixed.S_inv, fixed.D, model.R)
        matrices += (fixed.R_pinv, fixed.H_pinv, fixed.DHt_pinv)
        return cls(
            matrices=np.concatenate([np.ravel(matrix, order="C") for matrix in matrices]),
            has_noise=noise > 1e-15 * max(float(noise.max()), 1e-300),
            detector=padded_tables(supervisor.detector),
            clearing=padded_tables(supervisor.clearing),
            glr_threshold=glr.threshold if glr else np.inf,
            glr_signature=glr.channel_signature if glr else np.zeros((model.n_measurements, 1)),
            glr_inverse_information=glr.inverse_information if glr else np.ones((1, 1)),
            no_glr=np.zeros((supervisor.runs, 0, 0)),
            bank=bank_constants(supervisor.bank),
        )


def bank_constants(bank: HypothesisBank) -> tuple[np.ndarray, ...]:
    return bank.A, bank.process_noise, bank.used, bank.H, bank.inputs(), bank.pad_variance


def padded_tables(windows: WindowedSum) -> tuple[np.ndarray, np.ndarray]:
    """The widths of a WindowedSum and its threshold tables as one inf-padded array."""
    tables = np.full((len(windows.widths), max(len(t) for t in windows.thresholds)), np.inf)
    for row, table in enumerate(windows.thresholds):
        tables[row, : len(table)] = table
    return np.asarray(windows.widths, dtype=np.int64), tables


def steady_runs(s: BatchSupervisor, z: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices of the runs in a compiled case (``step_kernels.case``)."""
    cfg, inputs = s.config, s.inputs
    return ready_runs(
        z, u, cfg.max_abs_value, s.verdict.initialised, s.mode, inputs.unknown_steps,
        *screen_arguments(s),
    )  # fmt: skip


def screen_arguments(s: BatchSupervisor) -> tuple:
    """The screens as ``step_kernels.case`` and ``steady_step`` take them."""
    screens, cfg = s.screens, s.config
    return (
        screens.last_z, screens.seen, screens.missing_steps, screens.frozen_steps,
        cfg.dropout_steps, cfg.frozen_steps,
    )  # fmt: skip


@dataclass(frozen=True)
class Kept:
    """The kernels' state after their per-step arguments, once looked up: the named groups,
    and the struct holding them that the kernels are called with (``held_arguments``)."""

    state: ha.KernelState
    held: Held

    @classmethod
    def of(cls, state: ha.KernelState) -> Kept:
        return cls(state, held(state))


@dataclass
class KernelArguments:
    """What the kernels keep (``kernel_state``); None until needed or after ``forget``."""

    kept: Kept | None = None

    def forget(self) -> None:
        """A numpy path may have replaced arrays: look them up again at the next call."""
        self.kept = None

    def held(self, s: BatchSupervisor, c: Constants) -> Held:
        """The struct the kernels take, looked up first if need be."""
        if self.kept is None:
            self.kept = Kept.of(kernel_state(s, c))
        return self.kept.held


def windows_group(windows: WindowedSum, tables: tuple[np.ndarray, np.ndarray]) -> ha.Windows:
    """A windowed NQI sum's widths and padded tables (``padded_tables``) with its windows."""
    return ha.Windows(*tables, windows.nqi, windows.dof)


def glr_group(s: BatchSupervisor, c: Constants) -> ha.Glr:
    """The GLR's state, or empty stand-ins of the same types when none is configured."""
    glr = s.glr
    correlation, age = (glr.correlation, glr.age) if glr else (c.no_glr, s.scratch_age)
    return ha.Glr(c.glr_threshold, correlation, age, c.glr_signature, c.glr_inverse_information)


def verdict_group(s: BatchSupervisor) -> ha.Verdict:
    """Each run's mode and verdict."""
    v = s.verdict
    return ha.Verdict(
        s.mode, v.initialised, v.age, v.fault_steps, v.statistic, v.statistic_threshold
    )


def okf_group(s: BatchSupervisor) -> ha.Okf:
    """The OKF's arrays."""
    o = s.okf
    return ha.Okf(o.x, o.P, o.steady, o.innovation, o.whitened, o.nqi, o.dof, o.fast_path)


def pair_group(s: BatchSupervisor) -> ha.Pair:
    """The RKF/AKF pair's arrays, eq. 6's windows among them."""
    p = s.pair
    return ha.Pair(
        p.x, p.P, p.windows.values, p.windows.present, p.innovation, p.correction_sq,
        p.scale, p.fading,
    )  # fmt: skip


def isolation_group(s: BatchSupervisor) -> ha.Isolation:
    """Eq. 22's sums and the bank's backlog."""
    i = s.iso
    return ha.Isolation(
        i.tau, i.eps_sum, i.eps_terms, i.eps, i.scale_sum, i.fading_sum, i.bank_backlog
    )


def history_group(s: BatchSupervisor) -> ha.History:
    """The history rings."""
    h = s.history
    return ha.History(h.x, h.P, h.z, h.present, h.u, h.u_var, h.innovation, h.count)


def outputs_group(s: BatchSupervisor) -> ha.Outputs:
    """What the kernel writes for the shell."""
    o = s.kernel_out
    return ha.Outputs(o.x_before, o.P_before, o.span, o.flags, o.usable, o.screened, *o.active)


def kernel_state(s: BatchSupervisor, c: Constants) -> ha.KernelState:
    """What ``fused_step.steady_step`` takes after its per-step arguments."""
    cfg, iso = s.config, s.iso
    bank = iso.bank
    return ha.KernelState(
        limits=ha.Limits(
            cfg.max_abs_value,
            cfg.startup_holdoff_steps,
            cfg.clear_window,
            cfg.bank_lookback,
            cfg.isolation_steps,
            cfg.isolation != "paper",
        ),
        model=ha.Model(c.matrices, c.has_noise, s.fixed.std, s.fixed.P, s.fixed.P_scale),
        detector=windows_group(s.detector, c.detector),
        glr=glr_group(s, c),
        clearing=windows_group(s.clearing, c.clearing),
        verdict=verdict_group(s),
        okf=okf_group(s),
        pair=pair_group(s),
        iso=isolation_group(s),
        screens=ha.Screens(*screen_arguments(s)),
        inputs=ha.Inputs(s.inputs.last, s.inputs.unknown_steps),
        history=history_group(s),
        bank=ha.Bank(bank.x, bank.P, bank.nqi_sum, bank.dof_sum, *c.bank),
        schedule=ha.Schedule(*s.bank_schedule.arguments(), iso.schedule_step),
        out=outputs_group(s),
    )


def run_steady(s: BatchSupervisor, c: Constants, z, u, runs=None) -> int:
    """One call of the fused kernel: over every run, checked first (-1 when one of them is not
    in the steady case, nothing done), or over ``runs`` known to be."""
    chosen = s.everyone if runs is None else runs
    return steady_step(chosen, runs is None, s.j, z, u, s.kernel_arguments.held(s, c))


def compiled_update(x_prior, P_prior, z, mask, H, R) -> Update:
    """``kalman.update`` (the same arguments, broadcast over the leading axes) by the compiled
    kernel ``step_kernels.masked_updates``: what the general step of a compiled supervisor
    uses for its OKF and RKF/AKF updates. The same numbers to rounding."""
    n, N = x_prior.shape[-1], z.shape[-1]
    batch = np.broadcast_shapes(
        x_prior.shape[:-1], P_prior.shape[:-2], z.shape[:-1], mask.shape[:-1], R.shape[:-2]
    )

    def rows(values: np.ndarray, tail: tuple[int, ...], dtype=float) -> np.ndarray:
        values = np.asarray(values, dtype=dtype)
        if values.shape != batch + tail:
            values = np.broadcast_to(values, batch + tail)
        # always writable and C-contiguous: a read-only array (a broadcast of one run) is
        # another type to numba, a second compiled version to load at the first alarm
        return np.require(values, requirements=("C", "W")).reshape((-1, *tail))

    present = rows(mask, (N,), bool)
    x, P = np.empty((present.shape[0], n)), np.empty((present.shape[0], n, n))
    innovation, correction = np.empty((present.shape[0], N)), np.empty((present.shape[0], n))
    nqi = np.empty(present.shape[0])
    masked_updates(
        rows(x_prior, (n,)), rows(P_prior, (n, n)), rows(z, (N,)), present,
        np.ascontiguousarray(H, dtype=float), rows(R, (N, N)),
        x, P, innovation, nqi, correction,
    )  # fmt: skip
    return Update(
        x=x.reshape(*batch, n),
        P=P.reshape(*batch, n, n),
        innovation=innovation.reshape(*batch, N),
        nqi=nqi.reshape(batch),
        dof=np.asarray(mask, dtype=float).sum(axis=-1),  # the mask's shape, as kalman.update
        correction=correction.reshape(*batch, n),
    )


def _optional(value: float) -> float | None:
    return None if value != value else float(value)  # NaN: not computed


def steady_result(s: BatchSupervisor, j: int, events: tuple = ()) -> StepResult:
    """The StepResult of run 0 after a steady step in which no screen left a channel out,
    from the active filter's view the kernel reported (what ``BatchStep.result`` gives,
    without building the batch arrays first). After an event, its transition may have changed
    the filter in use: the view is reported again first."""
    if events:
        report_view(s, 0)
    mode = MODES[int(s.mode[0])]
    estimate, std, innovation = s.kernel_out.active
    channel = int(s.verdict.channel[0])
    eps = s.iso.eps[0]
    return StepResult(
        step=j,
        mode=mode,
        active_filter=mode.filter,
        estimate=estimate[0].copy(),
        estimate_std=std[0].copy(),
        innovation=innovation[0].copy(),
        nqi=float(s.okf.nqi[0]),
        nqi_threshold=float(s.paper_thresholds[s.okf.dof[0]]),
        test_statistic=float(s.verdict.statistic[0]),
        test_threshold=float(s.verdict.statistic_threshold[0]),
        scale_factors=s.pair.scale[0].copy(),
        fading_factors=s.pair.fading[0].copy(),
        eps_rkf=_optional(eps[RKF]),
        eps_akf=_optional(eps[AKF]),
        fault_class=CLASSES[int(s.verdict.fault_class[0])],
        channel=s.channel_names[channel] if channel >= 0 else None,
        events=events,
    )


def report_view(s: BatchSupervisor, run: int) -> None:
    """The estimate, std and innovation of the filter ``run`` now uses into the kernel's
    ``kernel_out.active`` (``step_kernels.report_active``)."""
    okf, pair = s.okf, s.pair
    report_active(  # the mode as the kernel reads it (int8): one compiled version
        run, s.mode[run], okf.x, okf.P, okf.steady, okf.innovation, pair.x, pair.P,
        pair.innovation, s.fixed.std, *s.kernel_out.active,
    )  # fmt: skip
