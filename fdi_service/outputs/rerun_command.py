"""CommandMonitorSteps -> Rerun: what an identified airframe's monitor sees.

Entity paths, on the same ``step`` and ``time`` timelines as the RAKF's recording
(fdi_service.outputs.rerun_log, whose sinks, segments and column batching this reuses):

- ``servos/<part>``: the servo output and the autopilot loop's prediction of it (us);
- ``tests/<part>``: the residual and frozen statistics over their thresholds (1 = alarm);
- ``tests/pairs``: each pair of outputs driven by one command, disagreement over threshold;
- ``tests/response``: the aircraft-response test of each measured state over its threshold
  (fdi_service.estimation.response), where the airframe has one;
- ``loop/roll``, ``loop/pitch``: the autopilot's demand against the attitude (deg), the context
  of a surface that stops following;
- ``supervisor/mode`` and ``events`` as for the RAKF.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from fdi_service.estimation.command_path import CommandPathModel
from fdi_service.identification.command_path import pair_label
from fdi_service.identification.servo_map import PART_LABELS
from fdi_service.outputs.rerun_log import RerunConfig, RerunLogger

_LOOPS = (("roll", "nav_roll", "roll"), ("pitch", "nav_pitch", "pitch"))


class CommandPathRerunLogger(RerunLogger):
    """The command path's recording: outputs against the loop, tests against thresholds."""

    def __init__(
        self, config: RerunConfig | None = None, *, model: CommandPathModel, **sinks: Any
    ) -> None:
        self.model = model
        self.parts = tuple(c.name for c in model.channels)
        super().__init__(config, channels=self.parts, inputs=(), states=(), **sinks)

    def _blueprint(self) -> rrb.Blueprint:
        servo_views = [
            rrb.TimeSeriesView(origin=f"servos/{p}", name=f"{PART_LABELS.get(p, p)}: output")
            for p in self.parts
        ]
        test_views = [
            rrb.TimeSeriesView(origin=f"tests/{p}", name=f"{PART_LABELS.get(p, p)}: tests")
            for p in self.parts
        ]
        if self.model.pairs:
            test_views.append(rrb.TimeSeriesView(origin="tests/pairs", name="Pairs"))
        if self.model.response is not None:
            test_views.append(rrb.TimeSeriesView(origin="tests/response", name="Response"))
        return rrb.Blueprint(
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Grid(*test_views, grid_columns=3, name="Tests over threshold (1 = alarm)"),
                    rrb.Vertical(
                        rrb.StateTimelineView(origin="supervisor", name="Monitor state"),
                        rrb.TextLogView(origin="events", name="Events"),
                        rrb.TimeSeriesView(origin="loop", name="Demand vs attitude (deg)"),
                    ),
                    column_shares=[2, 1],
                ),
                rrb.Grid(*servo_views, grid_columns=3, name="Servo outputs vs the loop"),
                row_shares=[3, 2],
            ),
            collapse_panels=True,
        )

    def _log_styles(self) -> None:
        log = self.rec.log
        for part in self.parts:
            servo = rr.SeriesLines(names=["output", "loop's prediction"])
            log(f"servos/{part}", servo, static=True)
            log(
                f"tests/{part}",
                rr.SeriesLines(names=["residual / threshold", "frozen / threshold"]),
                static=True,
            )
        if self.model.pairs:
            names = [pair_label(p) for p in self.model.pairs]
            log("tests/pairs", rr.SeriesLines(names=names), static=True)
        if self.model.response is not None:
            names = list(self.model.response.states)
            log("tests/response", rr.SeriesLines(names=names), static=True)
        for name, demand, _ in _LOOPS:
            log(f"loop/{name}", rr.SeriesLines(names=[demand, name]), static=True)
        self._log_mode_styles()

    def log_step(self, monitor_step: Any) -> None:
        j, t = self._begin(monitor_step)
        command, model = monitor_step.step.command, self.model
        with np.errstate(invalid="ignore", divide="ignore"):
            residual = command.residual_stat / model.residual_thresholds
            frozen = command.frozen_stat / model.frozen_thresholds
            pairs = command.pair_stat / model.pair_thresholds if command.pair_stat.size else ()
        outputs = monitor_step.outputs or (math.nan,) * len(self.parts)
        for i, part in enumerate(self.parts):
            self._row(f"servos/{part}", [outputs[i], command.predicted[i]])
            self._row(f"tests/{part}", [residual[i], frozen[i]])
        if self.model.pairs:
            self._row("tests/pairs", pairs if len(pairs) else [math.nan] * len(self.model.pairs))
        if self.model.response is not None:
            self._row("tests/response", self._response_ratios(command))
        signals = monitor_step.signals
        for name, demand, attitude in _LOOPS:
            measured = math.degrees(signals.get(attitude, math.nan))
            self._row(f"loop/{name}", [signals.get(demand, math.nan), measured])
        self._events(monitor_step, j, t)
        self._end()

    def _response_ratios(self, command: Any) -> Any:
        states = len(self.model.response.states)
        if not command.response_stat.size:
            return [math.nan] * states
        with np.errstate(invalid="ignore", divide="ignore"):
            return command.response_stat / self.model.response_thresholds

    def _event_text(self, event: Any) -> str:
        detail = f" - {event.detail}" if event.detail else ""
        if event.fault_class is None:  # a response alarm, its GLR not yet decided
            return f"{event.type}: isolating{detail}"
        part = PART_LABELS.get(event.channel or "", event.channel or "?")
        return f"{event.type}: {event.fault_class} fault {part}{detail}"
