"""Value types the estimator hands to the shell: one :class:`StepResult` per step."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

import numpy as np


class Mode(StrEnum):
    """Supervisor states of Fig. B-1."""

    NOMINAL = "nominal"  # OKF running, detector armed
    ISOLATING = "isolating"  # fault detected at tau; RKF and AKF run side by side for m steps
    SENSOR_FAULT = "sensor_fault"  # isolated as a sensor fault: continue with the RKF
    ACTUATOR_FAULT = "actuator_fault"  # isolated as an actuator fault: continue with the AKF


class FaultClass(StrEnum):
    SENSOR = "sensor"
    ACTUATOR = "actuator"


EventType = Literal["detected", "isolated", "cleared"]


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
    detail: str = ""  # short reason, e.g. "dropout" or "windowed NQI 412.0 > 101.3"


@dataclass(frozen=True)
class StepResult:
    """Everything one supervisor step decided, for alerts, telemetry and reports.

    Arrays are copies: holding on to a result never aliases filter state.
    """

    step: int
    mode: Mode
    active_filter: Literal["okf", "rkf", "akf"]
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
    events: tuple[FaultEvent, ...] = field(default_factory=tuple)
    rejected: str | None = None  # why the step was refused; the filter state is unchanged


# Integer codes of the batched supervisor (per-run arrays), in these orders.
MODES = (Mode.NOMINAL, Mode.ISOLATING, Mode.SENSOR_FAULT, Mode.ACTUATOR_FAULT)
NOMINAL, ISOLATING, SENSOR_FAULT, ACTUATOR_FAULT = range(4)
ACTIVE_FILTER: tuple[Literal["okf", "rkf", "akf"], ...] = ("okf", "rkf", "rkf", "akf")
CLASSES = (FaultClass.SENSOR, FaultClass.ACTUATOR)
RKF, AKF = 0, 1  # the adaptive pair's slots


@dataclass(frozen=True)
class BatchStep:
    """One step of R runs. Codes: mode in MODES order, fault_class 0 sensor / 1 actuator / -1,
    channel indexes ``channel_names`` (sensors then inputs) or -1."""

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
    channel_names: tuple[str, ...]

    def result(self, run: int = 0) -> StepResult:
        """The per-run view handed to the service (rows of this step's own arrays, which
        never alias filter state)."""

        def optional(value: float) -> float | None:
            return None if np.isnan(value) else float(value)

        mode = int(self.mode[run])
        code = int(self.fault_class[run])
        channel = int(self.channel[run])
        missing = tuple(
            name for name, gone in zip(self.channel_names, self.missing[run], strict=False) if gone
        )
        return StepResult(
            step=self.step,
            mode=MODES[mode],
            active_filter=ACTIVE_FILTER[mode],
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
            fault_class=CLASSES[code] if code >= 0 else None,
            channel=self.channel_names[channel] if channel >= 0 else None,
            missing=missing,
            events=tuple(event for index, event in self.events if index == run),
            rejected=self.rejected[run],
        )
