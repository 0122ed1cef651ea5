"""The contract every monitor keeps, whatever the airframe (sans-I/O).

The service, the replay, the fleet, the reports and the Rerun recording drive a monitor only
through :class:`FaultMonitor`: messages in (``feed``, ``tick``, ``flush``), one
:class:`MonitorStep` per step out, and what the shell must know about the monitor declared as
data on it (the names of what it reads, whether it has the batch .tlog route, whether the
start-up rehearsal applies, how its recording is laid out) instead of being asked of its type.
Which monitor an airframe calls for is decided once, by ``fdi_service.monitor.make_monitor``.

A step's decision is any value with the fields of :class:`StepOutcome`: the RAKF supervisor's
``StepResult`` (the paper's eqs. 10, 16, 18, 19 and 22 fill them) and the identified
airframe's ``CommandResult`` both are.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from fdi_service.estimation.types import FaultClass, FaultEvent, Filter, Mode


@runtime_checkable
class StepOutcome(Protocol):
    """What one monitor step decided, as the alerts, FDI_STATUS and the reports read it."""

    step: int
    mode: Mode
    active_filter: Filter
    fault_class: FaultClass | None
    channel: str | None
    events: tuple[FaultEvent, ...]
    missing: tuple[str, ...]
    inputs_unknown: tuple[str, ...]
    rejected: str | None
    eps_rkf: float | None  # eq. 22 for the RKF, None where it did not run
    eps_akf: float | None  # eq. 22 for the AKF
    scale_factors: Any  # S* of eq. 10 per measurement channel (may be empty)
    fading_factors: Any  # Psi* of eq. 16 per state (may be empty)
    estimate: Any  # x(k/k) of the active filter (None: the monitor has no state estimate)
    estimate_std: Any  # sqrt diag P(k/k), as estimate

    @property
    def nqi(self) -> float: ...

    @property
    def nqi_threshold(self) -> float: ...

    @property
    def test_statistic(self) -> float: ...

    @property
    def test_threshold(self) -> float: ...


@dataclass(frozen=True)
class MonitorStep:
    """One monitor step with the data it was run on.

    ``measurement`` and ``control`` are named by the monitor's ``channel_names`` and
    ``input_names``: for the RAKF z(j) and u(j-1) as perturbations, for an identified airframe
    its signals and the servo outputs it tests.
    """

    time_s: float  # on the caller's clock (receive time live, log time in a replay)
    step: StepOutcome
    measurement: np.ndarray  # NaN = missing
    control: np.ndarray  # the input applied since the previous step (NaN = unknown)
    missing: tuple[str, ...]  # channels without a fresh sample in this step
    stale: tuple[str, ...]  # channels whose streams are reported dropped
    boot_time_s: float  # the step's time on the autopilot clock
    restart: str | None = None  # "reboot" or "gap": the filter was restarted at this step


@dataclass(frozen=True)
class Rehearsal:
    """What the start-up rehearsal (fdi_service.rehearsal) runs a synthetic fault through: the
    monitor's linear model, its supervisor settings and whether the supervisor is compiled."""

    model: Any
    supervisor_config: Any
    compiled: bool


# ---------------------------------------------------------------------------- the recording
@dataclass(frozen=True)
class Lines:
    """One entity of the recording: a row of values per step, one line per name."""

    entity: str
    names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...] = ()


@dataclass(frozen=True)
class Plot:
    """One time-series view, showing the entities under ``origin``."""

    origin: str
    title: str


@dataclass(frozen=True)
class Panel:
    """Views shown together: side by side (``columns`` = 0) or as a grid of ``columns``."""

    title: str
    plots: tuple[Plot, ...]
    columns: int = 0


def _no_label(channel: str) -> str:
    return channel


@dataclass(frozen=True)
class PlotLayout:
    """How a monitor's steps are drawn: every recording also has the monitor state
    (``supervisor/mode``) and the events (``events``) at the top right.

    ``rows`` gives a step's values by entity (every entity of ``lines``, every step), and is
    only called while recording; ``event_text`` says an event in the monitor's own terms;
    ``label`` names a channel for a person (a dropped stream).
    """

    lines: tuple[Lines, ...]
    overview: Panel  # top left: is something wrong
    beside: tuple[Plot, ...]  # top right, under the state and the events
    panels: tuple[Panel, ...]  # the rows below
    row_shares: tuple[int, ...]  # the top row's, then each panel's
    rows: Callable[[MonitorStep], Mapping[str, Sequence[float]]]
    event_text: Callable[[FaultEvent], str]
    label: Callable[[str], str] = field(default=_no_label)


# ---------------------------------------------------------------------------- the monitor
@runtime_checkable
class FaultMonitor(Protocol):
    """The monitor as the shells drive it (live service, replay, fleet, scoring)."""

    #: names of MonitorStep.measurement (the order of FDI_STATUS's missing-channel mask)
    channel_names: tuple[str, ...]
    #: names of MonitorStep.control
    input_names: tuple[str, ...]
    #: True: the batch .tlog route may hand it samples it assembled itself (:class:`BatchFed`)
    batch_route: bool
    #: the start-up rehearsal's set-up, None where the monitor has no RAKF to rehearse
    rehearsal: Rehearsal | None
    #: how a recording of its steps is laid out and filled
    plot_layout: PlotLayout

    @property
    def wanted_messages(self) -> frozenset[str]:
        """Message names it uses: a reader may skip all others before decoding."""
        ...

    def feed(self, msg: Any, time_s: float) -> list[MonitorStep]:
        """One decoded message (pymavlink MAVLink or DataFlash) received at ``time_s``."""
        ...

    def tick(self, time_s: float) -> list[MonitorStep]:
        """Steps that the clock has closed on a silent live link."""
        ...

    def flush(self) -> list[MonitorStep]:
        """Close the open steps (end of a log or of a link)."""
        ...

    def note_frames(self, frames: int = 0, bad_frames: int = 0) -> None:
        """Frames a reader saw but did not hand over (skipped undecoded, or corrupt)."""
        ...

    def close_steps_early(self) -> None:
        """Live: hand each step on as soon as nothing still to come can change it."""
        ...

    def unfit(self) -> tuple[str, ...]:
        """What makes the stream unfit for the monitor's airframe, as known so far (the live
        service says each once, as it comes): an identified airframe's servo map or servo rate
        that the stream contradicts; none for the ZAGI."""
        ...

    def stats(self) -> dict[str, Any]:
        """What was seen, used and decided so far (the report's ``stats``)."""
        ...


@runtime_checkable
class BatchFed(FaultMonitor, Protocol):
    """A monitor with ``batch_route``: the batch .tlog route assembles its samples with
    ``assembler`` (fdi_service.ingest.SampleAssembler) and hands them to ``feed_sample``."""

    assembler: Any

    def feed_sample(self, sample: Any) -> MonitorStep: ...


__all__ = [
    "BatchFed",
    "FaultMonitor",
    "Lines",
    "MonitorStep",
    "Panel",
    "Plot",
    "PlotLayout",
    "Rehearsal",
    "StepOutcome",
]
