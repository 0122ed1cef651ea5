"""The monitor: decoded MAVLink/DataFlash messages in, supervisor steps out (sans-I/O).

One object owns the sample assembler and the RAKF supervisor. The live service and the log
replay both drive it the same way: ``feed(msg, time_s)`` for every decoded message, ``flush()``
at the end. Timing convention with the simulator: the messages stamped t_j describe step j and
the servo command stamped t_j is applied from t_j to t_{j+1}, so step j is run as
``Supervisor.step(z(j), u(j-1))``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from fdi_service.config import default_config
from fdi_service.estimation.types import FaultEvent
from fdi_service.ingest import IngestConfig, Sample, SampleAssembler
from fdi_service.model.linear_model import STATE_LABELS
from fdi_service.monitor_contract import (
    FaultMonitor,
    Lines,
    MonitorStep,
    Panel,
    Plot,
    PlotLayout,
    Rehearsal,
)


class Monitor:
    """Sample assembler + supervisor. ``config`` is a full configuration dict (load_config).

    Keeps :class:`~fdi_service.monitor_contract.FaultMonitor`; its steps' measurement and
    control are z(j) and u(j-1) named by the model's measurement and input names.
    """

    def __init__(
        self,
        config: dict[str, Any] | None = None,
        model: Any = None,
        mapping: Any = None,
        compiled: bool = True,
    ) -> None:
        from fdi_service.estimation import Supervisor, SupervisorConfig

        config = default_config() if config is None else config
        if model is None or mapping is None:
            from fdi_service.model.airframe import load_model_airframe

            airframe = load_model_airframe(config.get("airframe", {}).get("name", "zagi"))
            model = airframe.linear_model() if model is None else model
            mapping = airframe.mavlink if mapping is None else mapping
        self.model = model
        self.ingest_config = IngestConfig.from_config(config.get("ingest"))
        self.supervisor_config = SupervisorConfig.from_config(config.get("supervisor"))
        self.assembler = SampleAssembler(self.ingest_config, model, mapping)
        self.compiled = compiled  # the compiled supervisor (numba), else numpy only
        self.supervisor = Supervisor(model, self.supervisor_config, compiled=compiled)
        self._previous_control: np.ndarray | None = None
        self.counts: Counter[str] = Counter()
        self.events: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()  # reason -> steps
        self.channel_names = tuple(model.measurement_names)
        self.input_names = tuple(model.input_names)
        self.plot_layout = rakf_layout(model)

    @property
    def batch_route(self) -> bool:
        """The batch .tlog route's own kernels are compiled along with the supervisor's
        ([kernels] logs): a numpy-only monitor reads its logs message by message."""
        return self.compiled

    @property
    def rehearsal(self) -> Rehearsal:
        return Rehearsal(self.model, self.supervisor_config, self.compiled)

    @property
    def wanted_messages(self) -> frozenset[str]:
        """Message names the monitor uses: a reader may skip all others before decoding."""
        return self.assembler.wanted_messages

    def feed(self, msg: Any, time_s: float) -> list[MonitorStep]:
        """One decoded message (pymavlink MAVLink or DataFlash) received at ``time_s``."""
        samples = self.assemble(msg, time_s)
        return [self._run(sample) for sample in samples] if samples else []

    def assemble(self, msg: Any, time_s: float) -> list[Sample]:
        """The steps one message closes, assembled and counted but not run (:meth:`feed` runs
        them; the batch .tlog route assembles the same samples from the whole log)."""
        message = msg.get_type()
        if message == "BAD_DATA":
            self.counts["bad_frames"] += 1
            return []
        self.counts["frames"] += 1
        return self.assembler.feed(msg, time_s, message)

    def close_steps_early(self) -> None:
        """Live: hand on each step as soon as nothing still to come can change its sample,
        instead of at the next step's first message: the same samples, up to one step sooner
        (``SampleAssembler._final``). A log's replay keeps the rule of the batch path."""
        self.assembler.close_early = True

    def feed_sample(self, sample: Sample) -> MonitorStep:
        """One step assembled elsewhere (the batch .tlog path, fdi_service.ingest.batch)."""
        return self._run(sample)

    def tick(self, time_s: float) -> list[MonitorStep]:
        """Call now and then on a live link: steps go on (all channels missing, reported
        dropped) while the autopilot is silent, for at most [ingest] max_gap_s."""
        return [self._run(sample) for sample in self.assembler.tick(time_s)]

    def flush(self) -> list[MonitorStep]:
        """Close the open steps (end of a log or of a link)."""
        return [self._run(sample) for sample in self.assembler.flush()]

    def note_frames(self, frames: int = 0, bad_frames: int = 0) -> None:
        """Frames a reader saw but did not hand over (skipped undecoded, or corrupt)."""
        self.counts["frames"] += frames
        self.counts["bad_frames"] += bad_frames

    def unfit(self) -> tuple[str, ...]:
        """Nothing: the ZAGI's model is its own airframe (on another aircraft its alarms say
        so themselves)."""
        return ()

    def stats(self) -> dict[str, Any]:
        ingest = self.assembler.stats()
        return {
            "frames": self.counts["frames"],
            "bad_frames": self.counts["bad_frames"],
            "messages_used": ingest.pop("messages_used"),
            "steps": self.counts["steps"],
            "rejected_steps": self.counts["rejected_steps"],
            "rejected_reasons": dict(self.rejected.most_common(5)),
            "restarts": self.counts["restarts"],
            "dropped": sum(ingest["dropouts"].values()),
            "events": dict(self.events),
            **ingest,
        }

    def _run(self, sample: Sample) -> MonitorStep:
        if sample.restart is not None:
            # After a reboot or a long gap the old state says nothing about the new one.
            self.supervisor.reset()
            self._previous_control = None
            self.counts["restarts"] += 1
        control = self._previous_control
        if control is None:  # first step: the filter starts from z, the input is unused
            control = np.zeros(self.model.n_inputs)
        result = self.supervisor.step(sample.measurement, control)
        # a control not sampled in this step is unknown, not held: the supervisor decides
        # what holding it costs
        fresh = sample.control_age_s < 0.5 * self.model.dt
        self._previous_control = sample.control if fresh else np.full_like(sample.control, np.nan)
        self.counts["steps"] += 1
        if result.rejected:
            self.counts["rejected_steps"] += 1
            self.rejected[result.rejected] += 1
        for event in result.events:
            self.events[str(event.type)] += 1
        return MonitorStep(
            time_s=sample.time_s,
            step=result,
            measurement=sample.measurement,
            control=control,
            missing=sample.missing,
            stale=sample.stale,
            boot_time_s=sample.boot_time_s,
            restart=sample.restart,
        )


# ---------------------------------------------------------------------------- the recording
_NQI_COLORS = ((40, 110, 220), (220, 40, 40))


def state_label(name: str) -> str:
    """A state's name with what it is, "theta (pitch attitude)"; other names as they are."""
    label = STATE_LABELS.get(name)
    return f"{name} ({label})" if label else name


def rakf_layout(model: Any) -> PlotLayout:
    """The RAKF's recording, the paper's figures. Top: is something wrong (the NQI of eq. 18
    against its eq. 19 threshold, and the configured detector's test). Middle: which filter
    wins (eps* of eq. 22) and how they adapt (S* of eq. 10, Psi* of eq. 16), and the inputs.
    Bottom: every channel, measured against the active filter's estimate H x(j/j)."""
    channels, states = tuple(model.measurement_names), tuple(model.state_names)
    lines = [Lines(f"channels/{c}", ("measured", "estimate")) for c in channels]
    lines += [
        Lines("detector/nqi", ("NQI (eq. 18)", "chi2 threshold"), _NQI_COLORS),
        Lines("detector/test", ("test statistic", "test threshold")),
        Lines("adaptation/scale_factors", tuple(f"S* {c}" for c in channels)),
        Lines("adaptation/fading_factors", tuple(f"Psi* {s}" for s in states)),
        Lines("isolation/eps", ("eps* RKF", "eps* AKF")),
        Lines("inputs", tuple(model.input_names)),
    ]
    middle = (
        Plot("isolation", "Isolation: eps* RKF vs AKF"),
        Plot("adaptation/scale_factors", "RKF scale factors S*"),
        Plot("adaptation/fading_factors", "AKF fading factors Psi*"),
        Plot("inputs", "Inputs (perturbations)"),
    )
    measured = tuple(Plot(f"channels/{c}", state_label(c)) for c in channels)
    return PlotLayout(
        lines=tuple(lines),
        overview=Panel("", (Plot("detector", "Detection: NQI vs threshold"),)),
        beside=(),
        panels=(Panel("", middle), Panel("Measured vs estimated", measured, columns=3)),
        row_shares=(2, 2, 4),
        rows=_rakf_rows(channels, np.asarray(model.H, dtype=float)),
        event_text=_rakf_event_text,
        label=state_label,
    )


def _rakf_rows(
    channels: tuple[str, ...], H: np.ndarray
) -> Callable[[MonitorStep], Mapping[str, Sequence[float]]]:
    entities = tuple(f"channels/{c}" for c in channels)

    def rows(monitor_step: MonitorStep) -> Mapping[str, Sequence[float]]:
        result: Any = monitor_step.step  # the supervisor's StepResult: it has the estimate
        estimate = H @ np.asarray(result.estimate, dtype=float)
        out: dict[str, Sequence[float]] = {
            entity: (monitor_step.measurement[i], estimate[i]) for i, entity in enumerate(entities)
        }
        out["detector/nqi"] = (result.nqi, result.nqi_threshold)
        out["detector/test"] = (result.test_statistic, result.test_threshold)
        out["adaptation/scale_factors"] = result.scale_factors
        out["adaptation/fading_factors"] = result.fading_factors
        out["isolation/eps"] = (_num(result.eps_rkf), _num(result.eps_akf))
        out["inputs"] = monitor_step.control
        return out

    return rows


def _rakf_event_text(event: FaultEvent) -> str:
    text = f"{event.type}"
    if event.fault_class is not None:
        text += f": {event.fault_class} fault {state_label(event.channel or '?')}"
    text += f" (NQI {event.nqi:.1f}"
    if event.eps_rkf is not None and event.eps_akf is not None:
        text += f", eps* RKF {event.eps_rkf:.4g} / AKF {event.eps_akf:.4g}"
    return text + ")" + (f" - {event.detail}" if event.detail else "")


def _num(value: float | None) -> float:
    return math.nan if value is None else float(value)


def make_monitor(
    config: dict[str, Any] | None = None,
    use: str = "logs",
    say: Callable[[str], None] | None = None,
    airframe: Any = None,
) -> FaultMonitor:
    """The monitor the configured airframe calls for: the RAKF :class:`Monitor` for a model
    airframe (ZAGI, linear), the command-path monitor (numpy only) for an identified one.
    The one place that asks which kind: both keep the FaultMonitor contract, by which every
    shell drives them. ``airframe``: one already loaded or identified in memory (the
    leave-one-out's), instead of ``[airframe] name``.
    The RAKF's supervisor is compiled or numpy as ``[kernels]`` says for ``use`` ("live" or
    "logs", ``kernel_cache.use_compiled``); ``say`` gets the one line about it, if any."""
    from fdi_service.airframes import load_airframe
    from fdi_service.command_monitor import CommandMonitor, is_identified
    from fdi_service.estimation import kernel_cache

    config = default_config() if config is None else config
    settings = kernel_cache.KernelsConfig.from_config(config)  # a bad value stops the start
    if airframe is None:
        airframe = load_airframe(config.get("airframe", {}).get("name", "zagi"))
    if is_identified(airframe):
        return CommandMonitor(airframe, config.get("ingest"), config.get("supervisor"))
    say = say or kernel_cache.say_on_stderr
    compiled = kernel_cache.use_compiled(config, use, say)
    model, mapping = airframe.linear_model(), airframe.mavlink
    if compiled and getattr(settings, use) == "auto":
        try:
            return Monitor(config, model=model, mapping=mapping, compiled=True)
        except Exception as exc:  # a cache numba cannot read: numpy, and compile it anew
            if not kernel_cache.raised_by_numba_cache(exc):
                raise  # the monitor's own complaint (a bad [supervisor] value), not the cache's
            kernel_cache.load_failed(kernel_cache.USES[use], type(exc).__name__, say)
            compiled = False
    return Monitor(config, model=model, mapping=mapping, compiled=compiled)
