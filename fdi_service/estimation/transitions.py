r"""Fig. B-1 of Hajiyev (2026) as one table: the modes, and every transition between them.

Rule: everything that changes a run's mode, or names what the outside world is told about a
change, lives here. The estimator, the alerts, FDI_STATUS and the reports share these names and
these integer codes (the codes are the FDI_STATE, FDI_FAULT_CLASS and FDI_FILTER enums of
``mavlink/fdi.xml``); nobody else encodes them.

    NOMINAL --detected--> ISOLATING --isolated_sensor----> SENSOR_FAULT (RKF)
                                    \-isolated_actuator--> ACTUATOR_FAULT (AKF)
    ISOLATING --withdrawn--> NOMINAL (the departure ended before it could be named)
    SENSOR_FAULT / ACTUATOR_FAULT --cleared--> NOMINAL (OKF)
    any mode --restart--> NOMINAL (the next measurement initialises the filter)
    any mode --dropout / stuck / restored--> the same mode: a channel screen, not a fault
                                            of the model; the channel leaves or rejoins every
                                            filter

The screens own "channel absent": a channel is absent once it has been missing for
``supervisor.dropout_steps`` steps, and only the supervisor decides it (the ingest only marks a
step's value missing, the alerts only relay the event).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from enum import StrEnum

import numpy as np


class Mode(StrEnum):
    """Supervisor states of Fig. B-1; ``code`` is FDI_STATE."""

    NOMINAL = "nominal"  # OKF running, detector armed
    ISOLATING = "isolating"  # fault detected at tau; RKF and AKF run side by side for m steps
    SENSOR_FAULT = "sensor_fault"  # isolated as a sensor fault: continue with the RKF
    ACTUATOR_FAULT = "actuator_fault"  # isolated as an actuator fault: continue with the AKF

    @property
    def code(self) -> int:
        return MODES.index(self)

    @property
    def filter(self) -> Filter:
        """The filter whose estimate the monitor reports in this mode."""
        return FILTER_IN_USE[self]


class Filter(StrEnum):
    """The paper's three filters; ``code`` is FDI_FILTER."""

    OKF = "okf"  # optimal Kalman filter, eqs. 1-5
    RKF = "rkf"  # R-adaptive (robust) filter, eqs. 6-11
    AKF = "akf"  # Q-adaptive filter, eqs. 12-17

    @property
    def code(self) -> int:
        return FILTERS.index(self)


class FaultClass(StrEnum):
    """``class_code`` gives FDI_FAULT_CLASS (0 is no fault)."""

    SENSOR = "sensor"
    ACTUATOR = "actuator"


class EventType(StrEnum):
    """What a transition tells the outside world."""

    DETECTED = "detected"
    ISOLATED = "isolated"
    CLEARED = "cleared"
    DROPOUT = "dropout"  # a channel stopped delivering data: left out of the filters
    STUCK = "stuck"  # a channel repeats one value bit for bit: left out of the filters
    RESTORED = "restored"  # a dropped or stuck channel is usable again
    RESTART = "restart"  # reboot or data gap: the filter starts again


MODES = tuple(Mode)
FILTERS = tuple(Filter)
FILTER_IN_USE = {
    Mode.NOMINAL: Filter.OKF,
    Mode.ISOLATING: Filter.RKF,  # its estimate is reported while the pair is compared
    Mode.SENSOR_FAULT: Filter.RKF,
    Mode.ACTUATOR_FAULT: Filter.AKF,
}
NOMINAL, ISOLATING, SENSOR_FAULT, ACTUATOR_FAULT = (mode.code for mode in MODES)
NO_CLASS, SENSOR, ACTUATOR = 0, 1, 2  # FDI_FAULT_CLASS; the per-run fault_class codes
CLASSES: dict[int, FaultClass | None] = {
    NO_CLASS: None,
    SENSOR: FaultClass.SENSOR,
    ACTUATOR: FaultClass.ACTUATOR,
}
RKF, AKF = 0, 1  # slots of the adaptive pair (not FDI_FILTER codes)

# Events that raise an alarm (a detection, in the Monte Carlo's scoring) and events that name
# a fault class and channel (an isolation). A screen does both at once.
ALARMS = frozenset({EventType.DETECTED, EventType.DROPOUT, EventType.STUCK})
DIAGNOSES = frozenset({EventType.ISOLATED, EventType.DROPOUT, EventType.STUCK})


def class_code(fault_class: FaultClass | None) -> int:
    """FDI_FAULT_CLASS of a fault class (0 for none)."""
    return {value: code for code, value in CLASSES.items()}[fault_class]


@dataclass(frozen=True)
class Transition:
    """One arrow of Fig. B-1 (or a screen, which keeps the mode)."""

    name: str
    event: EventType
    sources: tuple[Mode, ...]
    target: Mode | None  # None: the run keeps its mode
    when: str  # the condition, for the reader and the docs

    @functools.cached_property
    def fires_from(self) -> np.ndarray:
        """Per mode code, whether this transition leaves that mode (a lookup, not a search)."""
        allowed = np.zeros(len(MODES), dtype=bool)
        allowed[[source.code for source in self.sources]] = True
        return allowed


TABLE: dict[str, Transition] = {
    t.name: t
    for t in (
        Transition(
            "detected",
            EventType.DETECTED,
            (Mode.NOMINAL,),
            Mode.ISOLATING,
            "a detector's statistic exceeds its threshold (eqs. 18-20, windowed NQI, GLR)",
        ),
        Transition(
            "isolated_sensor",
            EventType.ISOLATED,
            (Mode.ISOLATING,),
            Mode.SENSOR_FAULT,
            "m steps after tau the decision (eq. 22 or the hypothesis bank) says sensor",
        ),
        Transition(
            "isolated_actuator",
            EventType.ISOLATED,
            (Mode.ISOLATING,),
            Mode.ACTUATOR_FAULT,
            "m steps after tau the decision (eq. 22 or the hypothesis bank) says actuator",
        ),
        Transition(
            "withdrawn",
            EventType.CLEARED,
            (Mode.ISOLATING,),
            Mode.NOMINAL,
            "the departure that raised the alarm ends before it is named (an identified "
            "airframe's redundant pair back in agreement within its isolating interval)",
        ),
        Transition(
            "cleared",
            EventType.CLEARED,
            (Mode.SENSOR_FAULT, Mode.ACTUATOR_FAULT),
            Mode.NOMINAL,
            "the nominal model's NQI over clear_window steps is consistent again",
        ),
        Transition(
            "dropout",
            EventType.DROPOUT,
            MODES,
            None,
            "a channel that delivered data is missing for dropout_steps steps",
        ),
        Transition(
            "stuck",
            EventType.STUCK,
            MODES,
            None,
            "a channel repeats the very same value for frozen_steps steps",
        ),
        Transition(
            "restored",
            EventType.RESTORED,
            MODES,
            None,
            "a dropped-out or stuck channel delivers a new value",
        ),
        Transition(
            "restart",
            EventType.RESTART,
            MODES,
            Mode.NOMINAL,
            "the monitor restarts the filter (autopilot reboot, data gap)",
        ),
    )
}


class TransitionError(RuntimeError):
    """A transition fired from a mode Fig. B-1 does not leave by it: a supervisor bug."""


def screen_counts(
    before: np.ndarray, condition: np.ndarray, limit: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A screen's count of consecutive steps of its condition (a channel missing, a value
    repeated), per channel: the counts now, where the screen fires (its count reaches ``limit``:
    "dropout" or "stuck") and where a fired one ends ("restored")."""
    now = np.where(condition, before + 1, 0)
    return now, now == limit, (before >= limit) & (now == 0)


def screen_details(name: str, limit: int) -> tuple[str, str]:
    """The detail of a screen's event ("dropout" or "stuck") and of its "restored"."""
    return {
        "dropout": (f"no data for {limit} steps", "data back"),
        "stuck": (f"same value for {limit} steps", "value moves again"),
    }[name]


def fire(mode: np.ndarray, runs: np.ndarray | slice, name: str) -> Transition:
    """Fire transition ``name`` for ``runs`` of the per-run ``mode`` codes, in place.

    Every run must be in one of the transition's source modes; it moves to the target mode
    (a screen keeps the mode). Returns the transition, whose ``event`` the caller reports.
    """
    transition = TABLE[name]
    current = mode[runs]
    allowed = transition.fires_from[current]
    if not np.all(allowed):
        wrong = MODES[int(np.asarray(current)[~allowed].flat[0])]
        raise TransitionError(f"transition {name!r} fired from mode {wrong}, not in Fig. B-1")
    if transition.target is not None:
        mode[runs] = transition.target.code
    return transition
