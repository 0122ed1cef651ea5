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
