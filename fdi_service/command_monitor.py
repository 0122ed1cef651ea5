"""The monitor of an identified airframe: messages in, command-path decisions out (sans-I/O).

It keeps the monitor contract (:class:`fdi_service.monitor_contract.FaultMonitor`), as the
RAKF's :class:`fdi_service.monitor.Monitor` does, so every shell drives either. It owns the signal
grid (fdi_service.identification.signals) and the command-path detector
(fdi_service.estimation.command_path, with the aircraft-response test of
fdi_service.estimation.response where the airframe has one); the first finding is reported as
"detected" and "isolated" fault naming the part (an actuator) or the measurement (a sensor,
named by the response test's GLR or a redundant pair). The modes are Fig. B-1's
(fdi_service.estimation.transitions: every change of mode fires one of its arrows), and the
paper's filters run on the identified response model: from a detection the RKF and the AKF side
by side (fdi_service.estimation.adaptive_pair, eq. 22 reported with the isolation), and after
it the one that fits the class named: the RKF (the faulty measurement's R inflated, eq. 11)
after a sensor fault, the AKF after an actuator fault; the OKF again once every fault named has
cleared. An actuator stays named: a part that looks right again is not shown to be repaired. A
sensor clears: a redundant unit once it agrees again, a response-model measurement once the
GLR has not found its bias for ``[supervisor] clear_window`` steps (the ZAGI's rule and
probability: the nominal model consistent again). Monitoring goes on after a sensor fault
(every test may name a further part); after an actuator failure only on evidence that holds in
the new regime (see :data:`AFTER_A_FAILURE`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fdi_service.estimation.adaptive_pair import PairStep
from fdi_service.estimation.command_path import (
    LOST_SERVO_SAMPLE,
    SERVO_RATE_MIN_S,
    CommandPathDetector,
    CommandStep,
    Finding,
    servo_rate_problem,
)
from fdi_service.estimation.config import SupervisorConfig
from fdi_service.estimation.redundancy import (
    GYRO_AXES,
    GYRO_PREFIX,
    UNIT_SIGNALS,
    RedundancyDetector,
    RedundancyFinding,
    gyro_quantity,
    output_channel,
)
from fdi_service.estimation.transitions import (
    AKF,
    MODES,
    NOMINAL,
    RKF,
    Filter,
    fire,
    screen_counts,
    screen_details,
)
from fdi_service.estimation.types import FaultClass, FaultEvent, Mode
from fdi_service.identification.airframe_file import IdentifiedAirframe
from fdi_service.identification.logs import PARAMETER_MESSAGES, parameter
from fdi_service.identification.servo_map import PART_LABELS, contradictions, output_parameter
from fdi_service.identification.signals import IN_FLIGHT_SPEED, SignalGrid
from fdi_service.ingest.config import IngestConfig
from fdi_service.monitor_contract import Lines, MonitorStep, Panel, Plot, PlotLayout

#: The tests that may name a further part once one is named. A failure changes the flight (an
#: engine-out glide, an emergency trajectory, a stuck surface the loop works around): the
#: residual test compares each output with what the loop's identified law asks of it, and the
#: response test the aircraft with its identified response, both identified in nominal flight
#: and neither valid after it. On the shared ALFA flights they named the elevator (residual
#: test) 10-12 s into an engine-out glide, and the rudder (response test on p) 6 s after both
#: ailerons stuck. What stays valid is evidence in the outputs themselves: an output that
#: stops moving while it stood apart from its demand (frozen), a surface that holds one value
#: far longer than one under a loop does (held), and two outputs the autopilot drives from
#: one command that disagree (pair); the second aileron of the both-ailerons flight is found
#: by the frozen test.
AFTER_A_FAILURE = frozenset({"frozen", "held", "pair"})
# After an actuator is named, the redundant units that still name a sensor: the gyro pairs.
# Two IMUs on one airframe measure the same body rates in any flight; what a failure's
# manoeuvres move is only their cross-axis coupling, learnt in nominal flight, whose own
# uncertainty each window's departure carries, and a unit is named only if the windows wholly
# after the departure still stand. The pitot against its pressure or the airspeed triangle, and
# the baro against the GPS, are relations fitted in nominal flight that an engine-out glide or
# an emergency descent leaves (sideslip; the slipstream the baro reads, which a dead engine
# takes away: 0.5-2.9 m, evaluation.baro_throttle, and the baro drift pair 6.4 thresholds out
# after 10-05-15-55's engine failure), so they name nothing after one.
REDUNDANT_AFTER_A_FAILURE: frozenset[str] = frozenset(map(gyro_quantity, GYRO_AXES))


def names_after_a_failure(test: str, parts: Collection[str], failed: Collection[str]) -> bool:
    """Whether a finding of the command path's ``test`` on ``parts`` (the part, and a pair's
    other output) is evidence once ``failed`` have: a test of AFTER_A_FAILURE, and not a
    pair's whose other output failed, the failure being what parts the two (on ALFA, a rudder /
    aileron mixing pair named the rudder 21 s into a left aileron failure, in airframes
    identified on 3 and 5 flights)."""
    return test in AFTER_A_FAILURE and not set(parts) & set(failed)


def unit_named_after_a_failure(quantity: str) -> bool:
    """Whether a redundant pair of ``quantity`` names a unit once an actuator has failed
    (:data:`REDUNDANT_AFTER_A_FAILURE`)."""
    return quantity in REDUNDANT_AFTER_A_FAILURE


@dataclass(frozen=True)
class CommandResult:
    """One step's decision (a :class:`fdi_service.monitor_contract.StepOutcome`, as the
    supervisor's StepResult is).

    The live shell's statistics mean here: ``nqi`` the largest residual statistic of the step
    and ``nqi_threshold`` its threshold; ``test_statistic`` the largest statistic over its own
    threshold (either test) against ``test_threshold`` = 1. ``active_filter`` is the filter
    the mode uses (Fig. B-1); while the RKF and AKF run on the response model, ``eps_rkf`` and
    ``eps_akf`` are eq. 22 so far and the factors theirs (eqs. 10, 16), ``estimate`` and
    ``estimate_std`` the active filter's response state (None without a response model).
    """

    step: int
    mode: Mode
    command: CommandStep
    fault_class: FaultClass | None
    channel: str | None
    events: tuple[FaultEvent, ...] = ()
    rejected: str | None = None
    missing: tuple[str, ...] = ()
    inputs_unknown: tuple[str, ...] = ()
    active_filter: Filter = Filter.OKF
    eps_rkf: float | None = None
    eps_akf: float | None = None
    scale_factors: tuple[float, ...] = ()
    fading_factors: tuple[float, ...] = ()
    estimate: np.ndarray | None = None  # x(k/k) of the active filter over the response states
    estimate_std: np.ndarray | None = None

    @property
    def nqi(self) -> float:
        stats = self.command.residual_stat
        return float(np.nanmax(stats)) if np.isfinite(stats).any() else math.nan

    @property
    def nqi_threshold(self) -> float:
        stats = self.command.residual_stat
        if not np.isfinite(stats).any():
            return math.nan
        return float(self.command.thresholds[int(np.nanargmax(stats))])

    @property
    def test_statistic(self) -> float:
        return self.command.peak_ratio

    @property
    def test_threshold(self) -> float:
        return 1.0


@dataclass
class _Latch:
    """What is named, in order, and the mode of Fig. B-1 it puts the monitor in: every change of
    mode fires an arrow of fdi_service.estimation.transitions.TABLE, which refuses any other."""

    parts: list[str] = field(default_factory=list)  # parts or measurements, in order found
    classes: list[FaultClass] = field(default_factory=list)  # of each
    code: np.ndarray = field(default_factory=lambda: np.array([NOMINAL]))  # FDI_STATE

    @property
    def mode(self) -> Mode:
        return MODES[int(self.code[0])]

    @property
    def fault_class(self) -> FaultClass | None:
        return self.classes[0] if self.classes else None

    @property
    def isolating(self) -> bool:
        """A departure detected, not yet named."""
        return self.mode is Mode.ISOLATING

    def detect(self) -> None:
        fire(self.code, 0, "detected")

    def withdraw(self) -> None:
        fire(self.code, 0, "withdrawn")

    def name(self, part: str, fault_class: FaultClass) -> None:
        """A part named: the first one moves the monitor into its fault mode."""
        if self.mode is Mode.NOMINAL:
            fire(self.code, 0, "detected")
        if self.mode is Mode.ISOLATING:
            fire(self.code, 0, f"isolated_{fault_class.value}")
        self.parts.append(part)
        self.classes.append(fault_class)

    def restart(self) -> None:
        """Every part forgotten, the mode back to nominal (the table's "restart")."""
        fire(self.code, 0, "restart")
        self.parts.clear()
        self.classes.clear()

    def clear(self, part: str) -> None:
        """A named part clears; if it was the first named, the mode goes back to nominal, and
        on to the fault mode of the next one named, if any."""
        i = self.parts.index(part)
        del self.parts[i], self.classes[i]
        if i:
            return
        fire(self.code, 0, "cleared")
        if self.classes:
            fire(self.code, 0, "detected")
            fire(self.code, 0, f"isolated_{self.classes[0].value}")


class _SignalDropouts:
    """Per signal: delivered since the start, and its steps missing since (screen_counts)."""

    def __init__(self, names: tuple[str, ...], limit: int) -> None:
        self.names, self.limit = names, limit
        self.seen = np.zeros(len(names), dtype=bool)
        self.missing = np.zeros(len(names), dtype=int)
        self._quiet = False  # every signal seen, none missing: nothing to count this step

    def step(self, missing: tuple[str, ...]) -> list[tuple[str, int, str]]:
        """(transition, signal index, detail) of each screen this step fires, given the
        signals missing this step."""
        if self._quiet and not missing:
            return []
        present = np.array([name not in missing for name in self.names], dtype=bool)
        self.seen |= present
        self.missing, fired, back = screen_counts(self.missing, self.seen & ~present, self.limit)
        self._quiet = bool(self.seen.all()) and not self.missing.any()
        lost, found = screen_details("dropout", self.limit)
        return [("dropout", int(i), lost) for i in np.flatnonzero(fired)] + [
            ("restored", int(i), found) for i in np.flatnonzero(back)
        ]


class CommandMonitor:
    """The grid and the command-path and redundancy tests. Its steps' measurement is the
    signals the tests read (``channel_names``, the healthy unit where one is named faulty), its
    control the servo output of each command-path channel (``input_names``, us)."""

    batch_route = False  # the batch .tlog route assembles the RAKF's samples, not the grid's
    rehearsal = None  # the start-up rehearsal runs the RAKF, which does not run here

    def __init__(
        self,
        airframe: IdentifiedAirframe,
        ingest: dict[str, Any] | None = None,
        supervisor: dict[str, Any] | None = None,
    ) -> None:
        settings = IngestConfig.from_config(ingest)  # the [ingest] section, as the RAKF reads it
        self.airframe = airframe
        model = airframe.command_path
        redundancy = airframe.redundancy
        extra = {} if redundancy is None else redundancy.signals
        self.grid = SignalGrid(
            airframe.signals,
            airframe.servo_map.servos,
            model.dt,
            stale_s=settings.stale_timeout_s,
            system_id=settings.system_id,
            component_id=settings.component_id,
            max_gap_s=settings.max_gap_s,
            reboot_backstep_s=settings.reboot_backstep_s,
            extra_signals=extra,
        )
        adaptive = SupervisorConfig.from_config(supervisor)  # M and the clearing: the ZAGI's
        self.detector = CommandPathDetector(model, adaptive.adaptation_window)
        self.clear_window = adaptive.clear_window
        self._clear_probability = adaptive.clear_probability
        self._quiet: dict[str, int] = {}  # response-model sensor named -> steps under threshold
        self._alarm_open = False  # the response test's departure awaits its GLR
        # "rakf" where the response model's RKF and AKF run (the alert names the mode's filter)
        self._source = "command_path" if model.response is None else "rakf"
        self.channels = tuple(c.name for c in model.channels)
        self._signal_names = tuple(airframe.signals)
        self._latch = _Latch()
        self._dropouts = _SignalDropouts(self._signal_names, adaptive.dropout_steps)
        self._steps = 0
        self.counts: Counter[str] = Counter()
        self.events: Counter[str] = Counter()
        self._output_params: dict[str, float] = {}  # the log's output parameters so far
        self._contradicted: tuple[str, ...] = ()  # the servo map lines they contradict
        self._servo_seen: Counter[int] = Counter()
        self._mode_steps: Counter[int] = Counter()  # steps in each autopilot mode
        self._unmonitored_s: Counter[int] = Counter()  # s flown in each mode not identified in
        self._mode_problems: dict[int, str] = {}  # each such mode's reason, as first said
        self._servo_samples = 0  # steps with a fresh servo sample (SERVO_OUTPUT_RAW)
        self._rate_problem: str | None = None  # servo outputs off the rate, as first judged live
        self.model = model
        self.redundancy = None if redundancy is None else RedundancyDetector(redundancy)
        starting = [model.startup_s, settings.max_gap_s]  # the longest the tests take to start
        if redundancy is not None:
            starting.append(redundancy.startup_steps * redundancy.dt)
        self.restart_gap_s = max(starting)  # a gap at least this long starts them again
        self._last_step_s = -math.inf
        self._redundant_names = tuple(n for n in extra if n in self.grid.names)
        # the servo outputs the pairs' relations read (the baro's throttle term), by channel
        outputs = () if redundancy is None else redundancy.output_signals
        self._redundant_outputs = tuple((n, output_channel(n) or "") for n in outputs)
        self.channel_names = self._signal_names
        self.input_names = self.channels
        self.plot_layout = command_path_layout(model, self.channel_names)

    @property
    def wanted_messages(self) -> frozenset[str]:
        return self.grid.wanted_messages | frozenset(PARAMETER_MESSAGES)

    def feed(self, msg: Any, time_s: float) -> list[MonitorStep]:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counts["bad_frames"] += 1
            return []
        if kind in PARAMETER_MESSAGES:
            self.counts["frames"] += 1
            self._check_parameter(msg, kind)
            return []
        self.counts["frames"] += 1
        self.counts["messages_used"] += kind in self.grid.wanted_messages
        return [self._run(step) for step in self.grid.feed(msg, time_s)]

    def tick(self, time_s: float) -> list[MonitorStep]:
        """The grid closes its steps on data only: a silent link makes none."""
        return []

    def flush(self) -> list[MonitorStep]:
        return [self._run(step) for step in self.grid.flush()]

    def close_steps_early(self) -> None:
        """The grid hands a step on at the first message of the next, live as in a log."""

    def note_frames(self, frames: int = 0, bad_frames: int = 0) -> None:
        self.counts["frames"] += frames
        self.counts["bad_frames"] += bad_frames

    def stats(self) -> dict[str, Any]:
        steps = max(1, self._steps)
        return {
            "frames": self.counts["frames"],
            "bad_frames": self.counts["bad_frames"],
            "messages_used": self.counts["messages_used"],
            "steps": self._steps,
            "rejected_steps": 0,
            "restarts": self.counts["restarts"],
            "stream_pace": round(self.grid.pace, 3),  # 1: real time (StreamPace)
            "observable_steps": self.counts["observable"],
            "observable_fraction": round(self.counts["observable"] / steps, 4),
            "missing_steps": dict(self.counts_missing),
            "events": dict(self.events),
            "airframe": self.airframe.name,
            "airframe_problems": self.finish_problems(),
            "redundancy_problems": list(self.redundancy.problems) if self.redundancy else [],
            **{k: v for k, v in self.grid.counts.items() if k != "steps"},
        }

    @property
    def counts_missing(self) -> Counter[str]:
        return Counter({k[8:]: v for k, v in self.counts.items() if k.startswith("missing:")})

    def _restarts(self, grid_step: Any) -> str | None:
        """Whether the tests start again at this step, and why: after an autopilot reboot (it
        calibrates the IMUs again, its loop's integrators start again) or a gap in the data
        longer than the tests take to start (``restart_gap_s``). A shorter gap is bridged, as
        a radio link's seconds of loss: starting again would leave the monitor blind for
        longer than the gap did, and what the tests hold (the units' offsets, the loop's
        bias) has not changed in it."""
        previous, self._last_step_s = self._last_step_s, grid_step.time_s
        if grid_step.restart == "gap" and grid_step.time_s - previous < self.restart_gap_s:
            return None
        return grid_step.restart

    def _restart(self) -> None:
        """Every test starts again, as each segment of a flight does offline, and the mode is
        nominal (the table's "restart", as the RAKF's supervisor after a reboot or a gap);
        what was said of the stream is kept."""
        self.detector.reset()
        if self.redundancy is not None:
            problems = self.redundancy.problems
            self.redundancy = RedundancyDetector(self.redundancy.model)
            self.redundancy.problems = problems  # each said once, over the whole stream
        self._latch.restart()
        self._dropouts = _SignalDropouts(self._signal_names, self._dropouts.limit)
        self._quiet.clear()
        self._alarm_open = False
        self.counts["restarts"] += 1

    def _run(self, grid_step: Any) -> MonitorStep:
        restart = self._restarts(grid_step)
        if restart is not None:
            self._restart()
        values = dict(zip(self.grid.names, grid_step.values.tolist(), strict=True))
        fresh = dict(zip(self.grid.names, grid_step.fresh.tolist(), strict=True))
        signals = {n: values[n] for n in self._signal_names}
        signals[LOST_SERVO_SAMPLE] = values[LOST_SERVO_SAMPLE]
        pwm = {s: values[f"servo{s}"] for s in self.airframe.servo_map.servos}
        for servo, value in pwm.items():
            self._servo_seen[servo] += not math.isnan(value)
        outputs = self.airframe.servo_map.channel_values(pwm)
        channel_fresh = self._channel_fresh(fresh)
        self._servo_samples += any(channel_fresh.values())  # a SERVO_OUTPUT_RAW this step
        channel_fresh.update({n: fresh[n] for n in self._signal_names})
        found = self._redundancy_step(values, fresh, outputs)
        signals, channel_fresh, added = self._healthy_units(signals, channel_fresh, values, fresh)
        command = self.detector.step(signals, outputs, channel_fresh, substitutes=added)
        command = self._defer_sensor_findings(command)
        missing = tuple(n for n in self._signal_names if math.isnan(signals[n]))
        self._count_mode(signals)
        for name in missing:
            self.counts[f"missing:{name}"] += 1
        self.counts["observable"] += command.observable
        events = self._decide(command) + self._redundancy_events(found)
        events += self._response_sensors_cleared(command)
        events += self._dropout_events(missing)
        adaptive = self._adaptive_after(events, command.adaptive)
        events = _with_criterion(events, adaptive)
        index = self._steps
        self._steps += 1
        result = CommandResult(
            step=index,
            mode=self._latch.mode,
            command=command,
            fault_class=self._latch.fault_class,
            channel=self._latch.parts[0] if self._latch.parts else None,
            events=events,
            missing=missing,
            **_filter_fields(self._latch.mode, adaptive, command.nominal),
        )
        names = self._signal_names
        return MonitorStep(
            time_s=grid_step.time_s,
            step=result,
            measurement=np.fromiter((signals[n] for n in names), float, len(names)),
            control=np.fromiter(
                (outputs.get(c, math.nan) for c in self.channels), float, len(self.channels)
            ),
            missing=missing,
            stale=(),
            boot_time_s=grid_step.time_s,
            restart=restart,
        )

    def _dropout_events(self, missing: tuple[str, ...]) -> tuple[FaultEvent, ...]:
        """A signal the tests read that has delivered data and is now missing for dropout_steps
        steps (a unit or a message the autopilot stopped sending), and its return: the table's
        "dropout" and "restored" screens, which keep the mode, as the RAKF's supervisor has."""
        return tuple(
            self._new_event(fire(self._latch.code, 0, transition).event, None,
                            self._signal_names[index], math.nan, detail)
            for transition, index, detail in self._dropouts.step(missing)
        )  # fmt: skip

    def _check_parameter(self, msg: Any, kind: str) -> None:
        """An output parameter of the log (ArduPilot's SERVOn_FUNCTION, PX4's PWM_MAIN_FUNCn
        and CA_SV_CSn_TYPE): where they contradict the airframe's servo map, as identify says
        it (servo_map.contradictions)."""
        name, value = parameter(msg, kind)
        if not output_parameter(name):
            return
        self._output_params[name] = value
        found = contradictions(self.airframe.servo_map, self._output_params)
        self._contradicted = tuple(f"servo map does not match the log: {line}" for line in found)

    def _count_mode(self, signals: Mapping[str, float]) -> None:
        """The steps in each autopilot mode, and the seconds flown in each one the airframe
        was not identified in (nothing is tested there)."""
        mode = signals.get("mode", math.nan)
        if mode != mode:
            return
        self._mode_steps[int(mode)] += 1
        speeds = (signals.get("groundspeed", math.nan), signals.get("airspeed", math.nan))
        flying = any(speed >= IN_FLIGHT_SPEED for speed in speeds)  # a NaN is not
        if flying and not self.model.tests_in(mode):
            self._unmonitored_s[int(mode)] += self.model.dt

    def _modes_not_identified(self, flies: str, modes: list[int]) -> str:
        """The autopilot ``flies`` ("flies", "flew") in ``modes`` outside the airframe's."""
        flown = ", ".join(str(m) for m in modes)
        wanted = ", ".join(str(m) for m in self.model.modes)
        return (
            f"the autopilot {flies} in mode {flown} ({self.grid.source_read('mode')}), not in "
            f"one the airframe was identified in ({wanted})"
        )

    def _unmonitored_modes(self) -> list[str]:
        """A mode flown in for SERVO_RATE_MIN_S that the airframe was not identified in, said
        once, as first judged (a pilot flying a mission in it is told that nothing is tested)."""
        for mode, seconds in self._unmonitored_s.items():
            if seconds >= SERVO_RATE_MIN_S and mode not in self._mode_problems:
                self._mode_problems[mode] = (
                    self._modes_not_identified("flies", [mode]) + ": nothing is tested in it"
                )
        return list(self._mode_problems.values())

    def unfit(self) -> tuple[str, ...]:
        """What makes the stream unfit for this airframe, as far as it is known mid-stream: a
        servo map the log's parameters contradict, servo outputs off the identified rate (from
        SERVO_RATE_MIN_S of stream on; as first judged, so that a live service says it once
        and its text does not drift; the report's is judged on the whole stream), a mode
        flown in that the airframe was not identified in."""
        if self._rate_problem is None:
            self._rate_problem = self._servo_rate_problem()
        rate = [self._rate_problem] if self._rate_problem else []
        return tuple(sorted({*self._contradicted, *rate, *self._unmonitored_modes()}))

    def _servo_rate_problem(self) -> str | None:
        model = self.airframe.command_path
        seconds = self.grid.counts["steps"] * model.dt
        return servo_rate_problem(model.servo_rate_hz, self._servo_samples, seconds)

    def finish_problems(self) -> list[str]:
        """What makes this log unfit for this airframe, found by the end of the log: a servo
        map the log's parameters contradict, servo outputs off the identified rate over the
        whole log, a command path never observable, a mapped servo never set."""
        rate = self._servo_rate_problem()
        problems = {*self._contradicted, *([rate] if rate else [])}
        if self.grid.counts["steps"] and not self.counts["observable"]:
            problems.add("the command path was never observable on this log" + self._unobserved())
        for servo in self.airframe.servo_map.servos:
            if self._servo_seen.get(servo, 0) == 0 and self.grid.counts["steps"]:
                part = self.airframe.servo_map.outputs[servo]
                problems.add(f"servo map does not match the log: servo {servo} ({part}) never set")
        return sorted(problems)

    def _unobserved(self) -> str:
        """Why the command path never was: the autopilot's mode one the airframe was not
        identified in, over most of the log (a flight in AUTO under an airframe identified in
        GUIDED: its mode is there, not missing), else the signals missing most."""
        steps = self.grid.counts["steps"]
        missing = sorted(self.counts_missing, key=lambda k: -self.counts_missing[k])
        said = f" (missing: {', '.join(missing[:4])})" if missing else ""
        other = {m: n for m, n in self._mode_steps.items() if not self.model.tests_in(m)}
        if 2 * sum(other.values()) < steps:
            return said
        absent = [n for n in missing if n != "mode" and 2 * self.counts_missing[n] >= steps]
        return (
            ": " + self._modes_not_identified("flew", sorted(other, key=lambda m: -other[m]))
            + ": identify on logs flown in it"
            + (f"; missing too: {', '.join(absent[:4])}" if absent else "")
        )  # fmt: skip

    def _channel_fresh(self, fresh: dict[str, bool]) -> dict[str, bool]:
        servo_map = self.airframe.servo_map
        out: dict[str, bool] = {}
        for servo in servo_map.servos:
            for channel in servo_map.channels_of(servo):
                out[channel] = out.get(channel, False) or fresh[f"servo{servo}"]
        return out

    def _decide(self, command: CommandStep) -> tuple[FaultEvent, ...]:
        """Events of this step: a response alarm is "detected" at once and "isolated" when its
        GLR names it; a command-path finding is both at once (its test names the part). Once an
        actuator is named, only the tests of AFTER_A_FAILURE name another; after a sensor, any
        test, but not the same quantity again through the model."""
        events = []
        self._alarm_open = command.alarm is not None
        if command.alarm is not None and self._latch.mode is Mode.NOMINAL:
            self._latch.detect()
            events.append(self._event("detected", command.alarm, None, Mode.ISOLATING))
        new = [f for f in command.findings if f.channel not in self._latch.parts]
        best: dict[str, Finding] = {}
        for finding in new:
            if finding.channel not in best or finding.ratio > best[finding.channel].ratio:
                best[finding.channel] = finding
        for finding in sorted(best.values(), key=lambda f: -f.ratio):
            if FaultClass.ACTUATOR in self._latch.classes and not self._holds_after(finding):
                continue
            if self._sensor_already_named(finding):
                continue
            first = self._latch.mode is Mode.NOMINAL
            fault_class = FaultClass(finding.fault_class)
            self._latch.name(finding.channel, fault_class)
            if fault_class is FaultClass.SENSOR and finding.test == "response":
                self._quiet[finding.channel] = 0
            kinds = ("detected", "isolated") if first else ("isolated",)
            events += [self._event(kind, finding, fault_class, self._latch.mode) for kind in kinds]
        return tuple(events)

    def _event(
        self, kind: str, finding: Finding, fault_class: FaultClass | None, mode: Mode
    ) -> FaultEvent:
        """One event; ``mode`` is the one the result reports from now on."""
        on = f" on {finding.measurement}" if finding.measurement else ""
        part = PART_LABELS.get(finding.channel, finding.channel)
        reached = _reached(finding.test)
        detail = (
            f"{finding.test} test{on} {finding.statistic:.1f} {reached} {finding.threshold:.1f}"
        )
        return self._new_event(
            kind,
            fault_class,
            finding.channel or None,
            float(finding.statistic),
            f"{part}: {detail}" if part else detail,
            confidence=_confidence(finding) if fault_class is not None else None,
            mode=mode,
        )

    def _new_event(
        self,
        kind: str,
        fault_class: FaultClass | None,
        channel: str | None,
        statistic: float,
        detail: str,
        confidence: float | None = None,
        mode: Mode | None = None,
    ) -> FaultEvent:
        """An event of this step, counted; ``mode`` the one the result reports from now on
        (the latch's, unless given). eq. 22 is added to an isolation once the step's pair has
        run (:func:`_with_criterion`)."""
        self.events[kind] += 1
        return FaultEvent(
            type=kind,
            step=self._steps,
            fault_class=fault_class,
            channel=channel,
            nqi=statistic,
            eps_rkf=None,
            eps_akf=None,
            confidence=confidence,
            detail=detail,
            mode=self._latch.mode if mode is None else mode,
            source=self._source,
        )

    def _sensor_already_named(self, finding: Finding) -> bool:
        """A response-test sensor finding on a quantity a redundant unit of which is named: the
        same fault seen through the model, not a second one."""
        if finding.fault_class != "sensor":
            return False
        quantity = _quantity_of(finding.channel)
        return any(part.startswith(quantity) for part in self._latch.parts)

    def _response_sensors_cleared(self, command: CommandStep) -> tuple[FaultEvent, ...]:
        """A measurement the response test named clears once the GLR no longer finds its bias
        (tail probability over ``clear_probability``, the ZAGI's) at every look over
        ``clear_window`` steps; it looks once every test window, as the isolation does. Not
        the innovation test itself: its filter follows a lasting bias, and the test falls quiet
        while the bias is still there (on the simulator, a q bias of 0.05 rad/s was "cleared"
        3 s after it was named that way)."""
        if not self._quiet:
            return ()
        every = self.model.response.window
        events = []
        for state in list(self._quiet):
            quiet = self._quiet[state]
            if quiet % every == 0:  # a look: the bias still found resets the count
                found = self.detector.still_explains(state, self._clear_probability)
                quiet = -1 if found else quiet
            self._quiet[state] = quiet + 1
            if self._quiet[state] < self.clear_window:
                continue
            del self._quiet[state]
            self._latch.clear(state)
            detail = f"{state}: no bias found by the GLR over {self.clear_window} steps"
            events.append(self._new_event("cleared", FaultClass.SENSOR, state, math.nan, detail))
        return tuple(events)

    def _adaptive_after(
        self, events: tuple[FaultEvent, ...], adaptive: PairStep | None
    ) -> PairStep | None:
        """The RKF and AKF start at the step a fault is detected, and stop once the monitor is
        nominal again (restarted for the next fault named, if one is left)."""
        kinds = [event.type for event in events]
        if self._latch.mode is Mode.NOMINAL:
            if "cleared" in kinds:
                self.detector.stop_adaptive()
            return None
        if "cleared" in kinds or adaptive is None:
            return self.detector.start_adaptive()
        return adaptive

    # ------------------------------------------------------------------ redundant units
    def _redundancy_step(
        self,
        values: Mapping[str, float],
        fresh: Mapping[str, bool],
        outputs: Mapping[str, float],
    ) -> list[RedundancyFinding]:
        """The redundant pairs' tests on this step's units (fdi_service.estimation.redundancy),
        with the servo outputs their relations read (the baro's throttle term)."""
        if self.redundancy is None:
            return []
        names = self._redundant_names
        signals = {n: values[n] for n in names}
        for name, channel in self._redundant_outputs:
            signals[name] = outputs.get(channel, math.nan)
        return self.redundancy.step(signals, {n: fresh[n] for n in names})

    def _healthy_units(
        self,
        signals: dict[str, float],
        channel_fresh: dict[str, bool],
        values: Mapping[str, float],
        fresh: Mapping[str, bool],
    ) -> tuple[dict[str, float], dict[str, bool], dict[str, float]]:
        """After a unit is named, the command path reads the healthy unit of that quantity
        instead (carried into the named unit's frame by the pair's fitted scale and offset and
        the flight's baseline), so the response test goes on; a quantity without a healthy
        unit is left out (NaN) rather than read from the faulty one. The third part: each
        signal read from a partner, with the variance the partner adds to its noise."""
        if self.redundancy is None or not self.redundancy.faulty:
            return signals, channel_fresh, {}
        signals, channel_fresh, added = dict(signals), dict(channel_fresh), {}
        for quantity, unit in self.redundancy.faulty.items():
            signal = _COMMAND_SIGNAL.get(quantity.split()[-1] if "gyro" in quantity else quantity)
            if signal is None or signal not in signals:
                continue
            read = _SOURCE_UNIT.get(self.grid.source_read(signal) or "")
            if quantity.startswith("gyro") and read not in (None, unit):
                continue  # the command path does not read the faulty unit
            value, is_fresh, spread = self.redundancy.substitute(quantity, unit, values, fresh)
            signals[signal] = value
            channel_fresh[signal] = is_fresh
            if math.isfinite(value):
                added[signal] = spread
        return signals, channel_fresh, added

    def _defer_sensor_findings(self, command: CommandStep) -> CommandStep:
        """A response-test sensor finding on a quantity that redundant units measure is left to
        the redundancy tests: two agreeing units are not a sensor fault, and the redundancy
        names the unit."""
        if self.redundancy is None or not command.findings:
            return command
        covered = self.redundancy.covered()
        kept = tuple(
            f for f in command.findings
            if not (f.fault_class == "sensor" and _quantity_of(f.channel) in covered)
        )  # fmt: skip
        if len(kept) == len(command.findings):
            return command
        return replace(command, findings=kept)

    def _redundancy_events(self, found: list[RedundancyFinding]) -> tuple[FaultEvent, ...]:
        """A unit named by the redundancy tests is a sensor fault in the owner's terms ("gyro
        q, IMU 2"); it clears when the unit agrees again (unlike the command path's latch)."""
        events = []
        for finding in found:
            name = finding.name
            if finding.kind != "cleared" and self._after_an_actuator_failure(finding):
                continue
            if finding.kind == "isolated" and name not in self._latch.parts:
                self._latch.name(name, FaultClass.SENSOR)
                events.append(self._sensor_event("isolated", finding, FaultClass.SENSOR))
            elif finding.kind == "detected" and self._latch.mode is Mode.NOMINAL:
                self._latch.detect()
                events.append(self._sensor_event("detected", finding, None))
            elif finding.kind == "cleared" and name in self._latch.parts:
                self._latch.clear(name)
                events.append(self._sensor_event("cleared", finding, FaultClass.SENSOR))
            elif finding.kind == "withdrawn" and self._latch.isolating and not self._alarm_open:
                self._latch.withdraw()
                events.append(self._sensor_event("cleared", finding, None))
        return tuple(events)

    def _holds_after(self, finding: Finding) -> bool:
        """Whether a finding is evidence after an actuator failure (names_after_a_failure)."""
        involved = (finding.channel, finding.partner) if finding.partner else (finding.channel,)
        return names_after_a_failure(finding.test, involved, self._latch.parts)

    def _after_an_actuator_failure(self, finding: RedundancyFinding) -> bool:
        """Whether a part has failed and this redundancy no longer holds in the new regime
        (:data:`REDUNDANT_AFTER_A_FAILURE`)."""
        failed = FaultClass.ACTUATOR in self._latch.classes
        return failed and not unit_named_after_a_failure(finding.quantity)

    def _sensor_event(
        self, kind: str, finding: RedundancyFinding, fault_class: FaultClass | None
    ) -> FaultEvent:
        what = (
            finding.name
            if finding.unit or not finding.quantity.startswith("gyro")
            else (f"{finding.quantity} (units disagree)")
        )
        detail = f"{what}: {finding.test} test on {finding.pair} "
        detail += f"{finding.statistic:.1f} {_reached(finding.test)} {finding.threshold:.1f}"
        if kind == "isolated" and finding.named_by:
            detail += f"; the unit named by {finding.named_by}"
        if kind == "cleared":
            detail = f"{what}: back in agreement on {finding.pair}"
        channel = finding.name if kind != "detected" else None
        return self._new_event(kind, fault_class, channel, float(finding.statistic), detail)


#: The command path's signal of each redundant quantity (the gyro axes, the airspeed).
_COMMAND_SIGNAL = {"p": "p", "q": "q", "r": "r", "airspeed": "airspeed"}
#: The gyro unit of each source a unit's signal is read from ("SCALED_IMU2.ygyro*0.001" ->
#: "IMU 2", "IMU[1].GyrY" -> "IMU 2"), from the redundancy's own table of the units.
_SOURCE_UNIT = {
    source: unit
    for unit, prefix in GYRO_PREFIX.items()
    for axis in GYRO_AXES
    for source in UNIT_SIGNALS.get(f"{prefix}_{axis}", ())
}


def _quantity_of(state: str) -> str:
    """The redundancy's quantity of a response-model state ("q" -> "gyro q")."""
    return f"gyro {state}" if state in ("p", "q", "r") else state


#: The tests whose statistic is a count that fires on reaching its threshold: a held run's
#: length (the command path), a stuck unit's repeats (the redundant units).
COUNTING_TESTS = frozenset({"held", "stuck"})


def _reached(test: str) -> str:
    """How a detail compares a test's statistic with its threshold: a count fires at it."""
    return ">=" if test in COUNTING_TESTS else ">"


def _confidence(finding: Finding) -> float | None:
    """The response test's GLR says how clearly it chose among the parts and sensors it
    weighs. The other tests each test one part and weigh no other hypothesis, so they claim no
    confidence: how far a statistic stands over its threshold is no probability (on ALFA it read
    0 % for the stuck elevator, 5-12 % for three engine failures and both ailerons, every one
    of them real and named right)."""
    return None if finding.confidence is None else float(finding.confidence)


def _with_criterion(
    events: tuple[FaultEvent, ...], adaptive: PairStep | None
) -> tuple[FaultEvent, ...]:
    """An isolation carries eq. 22 as far as the pair has run (the paper's decision beside the
    tests' own: the detail says which filter eq. 22 would keep)."""
    if adaptive is None or not any(event.type == "isolated" for event in events):
        return events
    eps_rkf, eps_akf = (float(v) for v in adaptive.eps)
    fits = adaptive.fits.upper()
    steps = f"{adaptive.terms} step" + ("" if adaptive.terms == 1 else "s")
    note = f"; eq. 22 over {steps}: RKF {eps_rkf:.3g}, AKF {eps_akf:.3g} ({fits})"
    return tuple(
        replace(event, eps_rkf=eps_rkf, eps_akf=eps_akf, detail=event.detail + note)
        if event.type == "isolated"
        else event
        for event in events
    )


def _filter_fields(
    mode: Mode, adaptive: PairStep | None, nominal: tuple[np.ndarray, np.ndarray] | None
) -> dict[str, Any]:
    """The result's filter fields: the mode's filter and its estimate; the pair's figures while
    it runs (the OKF's estimate otherwise, if the airframe has a response model)."""
    if adaptive is None:
        estimate, std = nominal if nominal is not None else (None, None)
        return {"active_filter": Filter.OKF, "estimate": estimate, "estimate_std": std}
    active = mode.filter
    row = AKF if active is Filter.AKF else RKF
    return {
        "active_filter": active,
        "eps_rkf": float(adaptive.eps[RKF]),
        "eps_akf": float(adaptive.eps[AKF]),
        "scale_factors": tuple(float(v) for v in adaptive.scale_factors),
        "fading_factors": tuple(float(v) for v in adaptive.fading_factors),
        "estimate": adaptive.estimate[row].copy(),
        "estimate_std": np.sqrt(np.maximum(adaptive.variance[row], 0.0)),
    }


def is_identified(airframe: Any) -> bool:
    return getattr(airframe, "format", "") == "identified"


# ---------------------------------------------------------------------------- the recording
#: The loops drawn against the attitude: (entity name, demand signal, attitude signal).
_LOOPS = (("roll", "nav_roll", "roll"), ("pitch", "nav_pitch", "pitch"))


def command_path_layout(model: Any, signal_names: tuple[str, ...]) -> PlotLayout:
    """The command path's recording: ``servos/<part>``, the output against the autopilot
    loop's prediction (us); ``tests/<part>``, the residual, frozen and held statistics over
    their thresholds (1 = alarm; a throttle has no held test); ``tests/pairs``, each pair of
    outputs one command drives; ``tests/response``, the aircraft-response test of each state
    (where the airframe has one); ``loop/roll`` and ``loop/pitch``, the demand against the
    attitude (deg), the context of a surface that stops following; with a response model,
    ``filters/*``: eq. 22 of the RKF and the AKF and their scale and fading factors (eqs. 10,
    16) while they run, and each state's measurement against the active filter's estimate.
    ``signal_names`` name the steps' measurement."""
    from fdi_service.identification.command_path import pair_label

    parts = tuple(c.name for c in model.channels)
    lines = [Lines(f"servos/{p}", ("output", "loop's prediction")) for p in parts]
    series = ("residual / threshold", "frozen / threshold", "held / threshold")
    lines += [Lines(f"tests/{p}", series) for p in parts]
    tests = [Plot(f"tests/{p}", f"{_part(p)}: tests") for p in parts]
    if model.pairs:
        lines.append(Lines("tests/pairs", tuple(pair_label(p) for p in model.pairs)))
        tests.append(Plot("tests/pairs", "Pairs"))
    if model.response is not None:
        lines.append(Lines("tests/response", tuple(model.response.states)))
        tests.append(Plot("tests/response", "Response"))
    lines += [Lines(f"loop/{name}", (demand, name)) for name, demand, _ in _LOOPS]
    servos = tuple(Plot(f"servos/{p}", f"{_part(p)}: output") for p in parts)
    panels = [Panel("Servo outputs vs the loop", servos, columns=3)]
    if model.response is not None:
        states = tuple(model.response.states)
        lines += [
            Lines("filters/eq22", ("RKF", "AKF")),
            Lines("filters/scale", states),
            Lines("filters/fading", states),
            *(Lines(f"filters/state/{state}", ("measured", "estimate")) for state in states),
        ]
        plots = (
            Plot("filters/eq22", "eq. 22"),
            Plot("filters/scale", "RKF scale factors (eq. 10)"),
            Plot("filters/fading", "AKF fading factors (eq. 16)"),
            *(Plot(f"filters/state/{state}", state) for state in states),
        )
        panels.append(Panel("The paper's filters on the response model", plots, columns=3))
    return PlotLayout(
        lines=tuple(lines),
        overview=Panel("Tests over threshold (1 = alarm)", tuple(tests), columns=3),
        beside=(Plot("loop", "Demand vs attitude (deg)"),),
        panels=tuple(panels),
        row_shares=(3, 2) if len(panels) == 1 else (3, 2, 2),
        rows=_CommandPathRows(model, signal_names),
        event_text=_command_event_text,
    )


class _CommandPathRows:
    """A step's values by entity, as :func:`command_path_layout` lays them out."""

    def __init__(self, model: Any, signal_names: tuple[str, ...]) -> None:
        self.model = model
        index = {name: i for i, name in enumerate(signal_names)}
        self.loops = tuple((name, index.get(d), index.get(a)) for name, d, a in _LOOPS)
        self.parts = tuple(c.name for c in model.channels)
        self.n_pairs = len(model.pairs)
        self.n_states = 0 if model.response is None else len(model.response.states)
        self.state_signals = tuple(
            index.get(state) for state in (model.response.states if model.response else ())
        )

    def __call__(self, monitor_step: MonitorStep) -> dict[str, Any]:
        result: Any = monitor_step.step  # a CommandResult: it has the command-path step
        command, model = result.command, self.model
        with np.errstate(invalid="ignore", divide="ignore"):
            residual = command.residual_stat / model.residual_thresholds
            frozen = command.frozen_stat / model.frozen_thresholds
            held = command.held_stat / model.held_thresholds
        out: dict[str, Any] = {}
        outputs = monitor_step.control
        for i, part in enumerate(self.parts):
            out[f"servos/{part}"] = (outputs[i], command.predicted[i])
            out[f"tests/{part}"] = (residual[i], frozen[i], held[i])
        if self.n_pairs:
            out["tests/pairs"] = _over(command.pair_stat, model.pair_thresholds, self.n_pairs)
        if self.n_states:
            out["tests/response"] = _over(
                command.response_stat, model.response_thresholds, self.n_states
            )
        signals = monitor_step.measurement
        for name, demand, attitude in self.loops:
            measured = math.nan if attitude is None else math.degrees(signals[attitude])
            out[f"loop/{name}"] = (math.nan if demand is None else signals[demand], measured)
        if self.n_states:
            out.update(self._filters(result, signals))
        return out

    def _filters(self, result: Any, signals: np.ndarray) -> dict[str, Any]:
        n, nan = self.n_states, [math.nan] * self.n_states
        running = result.eps_rkf is not None
        estimate = [math.nan] * n if result.estimate is None else result.estimate
        out: dict[str, Any] = {
            "filters/eq22": (result.eps_rkf, result.eps_akf) if running else (math.nan,) * 2,
            "filters/scale": result.scale_factors if running else nan,
            "filters/fading": result.fading_factors if running else nan,
        }
        states = self.model.response.states
        for i, (state, at) in enumerate(zip(states, self.state_signals, strict=True)):
            out[f"filters/state/{state}"] = (math.nan if at is None else signals[at], estimate[i])
        return out


def _over(statistics: np.ndarray, thresholds: np.ndarray, n: int) -> Any:
    """Each statistic over its threshold; NaN for all where none was computed this step."""
    if not statistics.size:
        return [math.nan] * n
    with np.errstate(invalid="ignore", divide="ignore"):
        return statistics / thresholds


def _part(channel: str) -> str:
    return PART_LABELS.get(channel, channel)


def _command_event_text(event: FaultEvent) -> str:
    detail = f" - {event.detail}" if event.detail else ""
    if event.fault_class is None:  # a response alarm, its GLR not yet decided
        return f"{event.type}: isolating{detail}"
    part = PART_LABELS.get(event.channel or "", event.channel or "?")
    return f"{event.type}: {event.fault_class} fault {part}{detail}"


__all__ = [
    "AFTER_A_FAILURE",
    "REDUNDANT_AFTER_A_FAILURE",
    "CommandMonitor",
    "CommandResult",
    "command_path_layout",
    "is_identified",
    "names_after_a_failure",
    "unit_named_after_a_failure",
]
