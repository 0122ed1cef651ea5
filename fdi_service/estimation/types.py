"""Value types the estimator hands to the shell: one :class:`StepResult` per step."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fdi_service.estimation.transitions import (
    AKF,
    CLASSES,
    MODES,
    RKF,
    EventType,
    FaultClass,
    Filter,
    Mode,
)

__all__ = ["BatchStep", "EventType", "FaultClass", "FaultEvent", "Filter", "Mode", "StepResult"]


@dataclass(frozen=True)
class FaultEvent:
    """A supervisor transition worth telling a pilot about."""

    type: EventType
    step: int
    fault_class: FaultClass | None
    channel: str | None  # sensor channel (u, w, q, theta, h, beta, p, r, phi) or actuator name
    nqi: float
    eps_rkf: float | None
    eps_akf: float | None
    confidence: float | None = None  # 0..1, how clearly the chosen hypothesis beat the next one
    detail: str = ""  # short reason, e.g. "no data for 10 steps" or "windowed NQI 412.0 > 101.3"
    mode: Mode = field(kw_only=True)  # the run's mode after the event (names the filter in use)
    # which monitor decided: "rakf" (the paper's filters) or "command_path" (an identified
    # airframe's command-path tests, fdi_service.estimation.command_path: no RKF/AKF runs)
    source: str = field(default="rakf", kw_only=True)


@dataclass(slots=True)
class StepResult:
    """Everything one supervisor step decided, for alerts, telemetry and reports.

    A fresh value every step, and its arrays are copies: holding on to a result never aliases
    filter state. Not frozen: a frozen dataclass of 20 fields takes longer to build than the
    compiled step takes to run.
    """

    step: int
    mode: Mode
    active_filter: Filter
    estimate: np.ndarray  # x(j/j) of the active filter, perturbation state (n,)
    estimate_std: np.ndarray  # sqrt(diag P(j/j)) of the active filter (n,)
    innovation: np.ndarray  # Delta(j) of the active filter (N,); NaN where a channel is missing
    nqi: float  # eq. 18 for the detecting filter at this step
    nqi_threshold: float  # chi2.ppf(1 - alpha, N) of eq. 19 (for the channels present)
    test_statistic: float  # statistic of the configured detector (= nqi in "paper" mode)
    test_threshold: float  # its threshold
    scale_factors: np.ndarray  # S* of eq. 10 (N,), ones while the RKF is idle
    fading_factors: np.ndarray  # Psi* of eq. 16 (n,), ones while the AKF is idle
    eps_rkf: float | None  # eq. 22 for the RKF (running mean while isolating)
    eps_akf: float | None  # eq. 22 for the AKF
    fault_class: FaultClass | None
    channel: str | None
    missing: tuple[str, ...] = ()  # measurement channels absent this step
    inputs_unknown: tuple[str, ...] = ()  # inputs held at their last value (not sampled)
    events: tuple[FaultEvent, ...] = field(default_factory=tuple)
    rejected: str | None = None  # why the step was refused; the filter state is unchanged


@dataclass(frozen=True)
class BatchStep:
    """One step of R runs. Codes (``transitions``): mode is FDI_STATE, fault_class
    FDI_FAULT_CLASS (0 none); channel indexes ``channel_names`` (sensors then inputs) or -1."""

    step: int
    mode: np.ndarray
    estimate: np.ndarray
    estimate_std: np.ndarray
    innovation: np.ndarray
    nqi: np.ndarray
    nqi_threshold: np.ndarray
    statistic: np.ndarray
    statistic_threshold: np.ndarray
    scale_factors: np.ndarray
    fading_factors: np.ndarray
    eps: np.ndarray  # (R, 2) RKF, AKF; NaN when not computed
    fault_class: np.ndarray
    channel: np.ndarray
    missing: np.ndarray
    rejected: list[str | None]
    events: list[tuple[int, FaultEvent]]
    channel_names: tuple[str, ...]  # measurements, then inputs
    inputs_unknown: np.ndarray  # (R, p) held at their last known value this step

    def result(self, run: int = 0) -> StepResult:
        """The per-run view handed to the service (rows of this step's own arrays, which
        never alias filter state)."""

        def optional(value: float) -> float | None:
            return None if np.isnan(value) else float(value)

        mode = MODES[int(self.mode[run])]
        channel = int(self.channel[run])
        missing = tuple(
            name for name, gone in zip(self.channel_names, self.missing[run], strict=False) if gone
        )
        held = self.inputs_unknown[run]
        inputs = self.channel_names[len(self.channel_names) - held.size :]
        return StepResult(
            step=self.step,
            mode=mode,
            active_filter=mode.filter,
            estimate=self.estimate[run],
            estimate_std=self.estimate_std[run],
            innovation=self.innovation[run],
            nqi=float(self.nqi[run]),
            nqi_threshold=float(self.nqi_threshold[run]),
            test_statistic=float(self.statistic[run]),
            test_threshold=float(self.statistic_threshold[run]),
            scale_factors=self.scale_factors[run],
            fading_factors=self.fading_factors[run],
            eps_rkf=optional(self.eps[run, RKF]),
            eps_akf=optional(self.eps[run, AKF]),
            fault_class=CLASSES[int(self.fault_class[run])],
            channel=self.channel_names[channel] if channel >= 0 else None,
            missing=missing,
            inputs_unknown=tuple(name for name, held in zip(inputs, held, strict=True) if held),
            events=tuple(event for index, event in self.events if index == run),
            rejected=self.rejected[run],
        )
