"""The step kernels' state in named groups, kept in one numba struct and handed over as one.

``fused_step.steady_step`` (the supervisor's whole compiled step) reads the supervisor's arrays
by name (``held.okf.x``, ``held.history.count``) from a few groups (the named tuples below),
which ``compiled_step.kernel_state`` builds from the supervisor: the same arrays, not copies,
so a struct goes stale when they are replaced (``compiled_step.Kept``).

numba unboxes every argument of every call, and after the 0.1 s a live service sleeps between
the simulator's bursts each of them is a cache miss, so one struct to unbox makes the call
cheaper than 70 arrays do, warm and cold (``benchmarks/live_loop.py`` measures the live path
fed burst by burst after real sleeps). The kernel takes the struct itself: a wrapper kernel that
unpacked it would link the whole step into a second compiled function and optimise it again.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from fdi_service.estimation.kernels import kernel  # sets NUMBA_CACHE_DIR before numba loads

# isort: off
from numba.core import types
from numba.experimental import structref

# isort: on


class Limits(NamedTuple):
    """The configuration's numbers the steady step uses."""

    max_abs_value: float  # a value beyond this is refused
    holdoff: int  # steps after the start before the tests run
    clear_window: int  # steps a fault is handled before it may clear
    lookback: int  # steps the bank replays before the alarming evidence
    isolation_steps: int  # m: eq. 22's window holds m + 1 terms
    use_bank: bool  # the hypothesis bank isolates (any isolation mode but "paper")


class Model(NamedTuple):
    """The model and the OKF's Riccati fixed point."""

    matrices: np.ndarray  # A, B, H, K, S_inv, D, R, R_pinv, H_pinv, DHt_pinv (``unstack``)
    has_noise: np.ndarray  # (n,) states with process noise (eq. 16 fades only those)
    steady_std: np.ndarray  # (n,) the fixed point's std
    fixed_P: np.ndarray  # (n, n) the fixed point
    P_scale: float  # its largest entry (the fixed-point test's scale)


class Windows(NamedTuple):
    """A windowed NQI sum (eqs. 18-20): widths, inf-padded chi-square tables, the windows."""

    widths: np.ndarray  # (W,)
    tables: np.ndarray  # (W, max dof + 1)
    nqi: np.ndarray  # (R, longest width)
    dof: np.ndarray  # (R, longest width)


class Glr(NamedTuple):
    """The bias GLR (``kernels.glr_run``); a correlation of (R, 0, 0) when none is configured."""

    threshold: float
    correlation: np.ndarray  # (R, Hyp, L)
    age: np.ndarray  # (R,)
    signature: np.ndarray
    inverse_information: np.ndarray


class Verdict(NamedTuple):
    """Where each run stands (``state.Verdict`` and the mode)."""

    mode: np.ndarray  # (R,) the transition table's mode code
    initialised: np.ndarray  # (R,)
    age: np.ndarray  # (R,) steps taken
    fault_steps: np.ndarray  # (R,) steps a fault has been handled
    statistic: np.ndarray  # (R,) the last test's statistic
    threshold: np.ndarray  # (R,) and its threshold


class Okf(NamedTuple):
    """The optimal Kalman filter of each run (eqs. 1-5, 18)."""

    x: np.ndarray  # (R, n)
    P: np.ndarray  # (R, n, n)
    steady: np.ndarray  # (R,) P at the fixed point: the steady gain applies
    innovation: np.ndarray  # (R, N)
    whitened: np.ndarray  # (R, N) S^-1 Delta
    nqi: np.ndarray  # (R,)
    dof: np.ndarray  # (R,)
    fast_path: np.ndarray  # (R,) this step took the steady gain


class Pair(NamedTuple):
    """The RKF and AKF of each run side by side (slots RKF, AKF: eqs. 6-17)."""

    x: np.ndarray  # (R, 2, n)
    P: np.ndarray  # (R, 2, n, n)
    window_values: np.ndarray  # (R, 2, M, N) eq. 6's innovations
    window_present: np.ndarray  # (R, 2, M, N)
    innovation: np.ndarray  # (R, 2, N)
    correction_sq: np.ndarray  # (R, 2) eq. 21's |K Delta|^2
    scale: np.ndarray  # (R, N) S*
    fading: np.ndarray  # (R, n) Psi*


class Isolation(NamedTuple):
    """Eq. 22's evidence from tau on (``state.Isolation``)."""

    tau: np.ndarray  # (R,)
    eps_sum: np.ndarray  # (R, 2)
    eps_terms: np.ndarray  # (R,)
    eps: np.ndarray  # (R, 2)
    scale_sum: np.ndarray  # (R, N)
    fading_sum: np.ndarray  # (R, n)
    bank_backlog: np.ndarray  # (R,) history steps the bank has still to replay


class Screens(NamedTuple):
    """The dropout and stuck screens (``state.Screens``) and their limits."""

    last_z: np.ndarray  # (R, N)
    seen: np.ndarray  # (R, N)
    missing_steps: np.ndarray  # (R, N)
    frozen_steps: np.ndarray  # (R, N)
    dropout_limit: int
    frozen_limit: int  # 0: the stuck screen is off


class Inputs(NamedTuple):
    """The last known inputs and how long each has been unknown (``state.Inputs``)."""

    last: np.ndarray  # (R, p)
    unknown_steps: np.ndarray  # (R, p)


class History(NamedTuple):
    """Each run's ring of past steps (``state.History``)."""

    x: np.ndarray
    P: np.ndarray
    z: np.ndarray
    present: np.ndarray
    u: np.ndarray
    u_var: np.ndarray
    innovation: np.ndarray
    count: np.ndarray  # (R,) steps written


class Outputs(NamedTuple):
    """What the kernels write for the shell (``state.KernelOutputs``)."""

    x_before: np.ndarray  # (R, n)
    P_before: np.ndarray  # (R, n, n)
    span: np.ndarray  # (R,)
    flags: np.ndarray  # (R,)
    usable: np.ndarray  # (R, N)
    screened: np.ndarray  # (1,)
    active_x: np.ndarray  # (R, n) the active filter's view
    active_std: np.ndarray
    active_innovation: np.ndarray


class Bank(NamedTuple):
    """The hypothesis filters of each run and their constants (``isolation.HypothesisBank``)."""

    x: np.ndarray  # (R, K, n+2)
    P: np.ndarray  # (R, K, n+2, n+2)
    nqi_sum: np.ndarray  # (R, K)
    dof_sum: np.ndarray  # (R, K)
    A: np.ndarray  # (K, n+2, n+2)
    Q: np.ndarray  # (K, n+2, n+2)
    used: np.ndarray  # (K, N)
    H: np.ndarray  # (N, n+2)
    actuator: np.ndarray  # (K,)
    pad_variance: np.ndarray  # (K, 2)


class Schedule(NamedTuple):
    """The bank's shared covariance schedule (``state.BankSchedule``) and each run's step."""

    origin: np.ndarray
    P: np.ndarray
    gain: np.ndarray
    whitening: np.ndarray
    built: np.ndarray
    step: np.ndarray  # (R,) steps taken on it, -1: off


class KernelState(NamedTuple):
    """What ``fused_step.steady_step`` reads and writes, group by group."""

    limits: Limits
    model: Model
    detector: Windows
    glr: Glr
    clearing: Windows
    verdict: Verdict
    okf: Okf
    pair: Pair
    iso: Isolation
    screens: Screens
    inputs: Inputs
    history: History
    bank: Bank
    schedule: Schedule
    out: Outputs


@structref.register
class HeldType(types.StructRef):
    """numba's type of :class:`Held`: a field for each group of ``KernelState``."""

    def preprocess_fields(self, fields: Any) -> tuple:
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class Held(structref.StructRefProxy):
    """``Held(*state)``: the kernels' state, boxed once for every later call (made by
    :func:`held`). A kernel reads a group as a field (``held.okf``), which takes a reference to
    that group's arrays only."""

    @property
    def state(self) -> KernelState:
        """The state back in Python (for the tests: its arrays are the supervisor's)."""
        return KernelState(*_groups(self))


structref.define_proxy(Held, HeldType, list(KernelState._fields))


@kernel()
def held(state):
    """``Held`` of a ``KernelState``, compiled and cached: the constructor numba makes for the
    proxy is compiled anew in every process."""
    return Held(
        state.limits, state.model, state.detector, state.glr, state.clearing, state.verdict,
        state.okf, state.pair, state.iso, state.screens, state.inputs, state.history,
        state.bank, state.schedule, state.out,
    )  # fmt: skip


@kernel()
def _groups(held):
    """The struct's groups in ``KernelState``'s order (read back for :attr:`Held.state`)."""
    return (
        held.limits, held.model, held.detector, held.glr, held.clearing, held.verdict,
        held.okf, held.pair, held.iso, held.screens, held.inputs, held.history, held.bank,
        held.schedule, held.out,
    )  # fmt: skip
