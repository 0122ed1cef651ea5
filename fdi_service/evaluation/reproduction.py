"""The paper's section 4: three faults on the linear ZAGI model, 1000 steps, 300 <= j <= 600.

- bias: z_theta(j) = z_theta(j) + V_theta(j) + 2 (eq. 23), 2 in the model's unit (rad);
- noise: z_theta(j) = z_theta(j) + 10 V_theta(j) (eq. 24), i.e. 11 V_theta in all;
- actuator: the first column of B (elevator) times 0.001, loss of effectiveness.

The paper does not give the inputs it flew; we fly the simulator's autopilot and excitation
schedule (3-2-1-1 elevator, aileron and throttle doublets), which docs/figures.md states.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fdi_service.estimation import BatchSupervisor, SupervisorConfig
from fdi_service.estimation.transitions import ALARMS, DIAGNOSES
from fdi_service.evaluation.flights import Flights, fly, paper_plan
from fdi_service.evaluation.montecarlo import MODES
from fdi_service.model.linear_model import LinearModel

STEPS = 1000
ONSET, END = 300, 600
PAPER_VALUES = {
    "bias": {"eps_rkf": 0.0503, "eps_akf": 7.7804},
    "noise": {"eps_rkf": 0.0871, "eps_akf": 19.2337},
    "actuator": {"eps_rkf": 0.5583, "eps_akf": 0.0762},
}


def scenario_plan(name: str, model: LinearModel):
    theta = model.measurement_names.index("theta")
    elevator = model.input_names.index("elevator")
    plans = {
        "bias": ("bias", theta, 2.0),
        "noise": ("noise", theta, 11.0),
        "actuator": ("loe", elevator, 0.001),
    }
    kind, target, magnitude = plans[name]
    return paper_plan(kind, target, magnitude, ONSET, END)


@dataclass
class Trace:
    """Per-step record of one scenario, for the figures."""

    truth: np.ndarray
    measurement: np.ndarray
    estimate: np.ndarray  # active filter
    rkf: np.ndarray  # RKF estimate (NaN while idle)
    akf: np.ndarray
    eps: np.ndarray  # (steps, 2) eq. 21 for RKF, AKF
    nqi: np.ndarray
    threshold: np.ndarray
    mode: list[str] = field(default_factory=list)


def run_scenario(
    model: LinearModel, name: str, mode: str, seed: int, armed_at_onset: bool = False
) -> tuple[dict, Trace]:
    """Fly one paper scenario and monitor it; the result row and the trace.

    ``armed_at_onset`` mutes the detector until step 300 (startup_holdoff_steps), as the
    paper's figures show no alarm before the fault: its per-step test would raise about 15.
    """
    rng = np.random.default_rng([seed, list(PAPER_VALUES).index(name)])
    flights: Flights = fly(model, scenario_plan(name, model), STEPS, rng)
    settings = dict(MODES[mode])
    if armed_at_onset:
        settings["startup_holdoff_steps"] = ONSET - 1  # steps 1..299 muted
    supervisor = BatchSupervisor(model, SupervisorConfig.from_config(settings), runs=1)
    n = model.n_states
    trace = Trace(
        truth=flights.truth[:, 0],
        measurement=flights.measurement[:, 0],
        estimate=np.zeros((STEPS, n)),
        rkf=np.zeros((STEPS, n)),
        akf=np.zeros((STEPS, n)),
        eps=np.zeros((STEPS, 2)),
        nqi=np.zeros(STEPS),
        threshold=np.zeros(STEPS),
    )
    events = []
    for j in range(STEPS):
        control = flights.command[j - 1] if j else np.zeros(model.n_inputs)
        batch = supervisor.step(flights.measurement[j][None], control[None])
        result = batch.result(0)
        adaptive, eps = supervisor.adaptive_view()
        trace.estimate[j] = result.estimate
        trace.rkf[j], trace.akf[j] = adaptive[0, 0], adaptive[0, 1]
        trace.eps[j] = eps[0]
        trace.nqi[j], trace.threshold[j] = result.nqi, result.nqi_threshold
        trace.mode.append(str(result.mode))
        events.extend(result.events)
    return _row(name, events), trace


def _row(name: str, events) -> dict:
    """tau, eps*, decision and channel of the first detection at or after the onset."""
    detected = next((e for e in events if e.type in ALARMS and e.step >= ONSET), None)
    isolated = None
    if detected is not None:
        isolated = next(
            (e for e in events if e.type in DIAGNOSES and e.step >= detected.step), None
        )
    early = sum(1 for e in events if e.type in ALARMS and e.step < ONSET)
    return {
        "name": name,
        "tau": detected.step if detected else None,
        "eps_rkf": isolated.eps_rkf if isolated else None,
        "eps_akf": isolated.eps_akf if isolated else None,
        "decision": str(isolated.fault_class) if isolated and isolated.fault_class else None,
        "channel": isolated.channel if isolated else None,
        "confidence": isolated.confidence if isolated else None,
        "detections_before_onset": early,
        "paper": dict(PAPER_VALUES[name]),
    }


def reproduce(
    model: LinearModel, mode: str, seed: int = 0, armed_at_onset: bool = False
) -> tuple[list[dict], dict]:
    rows, traces = [], {}
    for name in PAPER_VALUES:
        row, trace = run_scenario(model, name, mode, seed, armed_at_onset)
        rows.append(row)
        traces[name] = trace
    return rows, traces


def format_table(rows: list[dict], mode: str) -> str:
    """The reproduction table, ours beside the paper's values."""

    def number(value: float | None, width: int = 9) -> str:
        return f"{value:>{width}.4f}" if value is not None else f"{'-':>{width}}"

    lines = [
        f"Paper section 4 reproduction (mode: {mode})",
        f"{'scenario':<9} {'tau':>4} {'eps_RKF':>9} {'eps_AKF':>9} {'decision':<9} "
        f"{'channel':<9} {'paper RKF':>9} {'paper AKF':>9} {'expected':<9}",
    ]
    for row in rows:
        expected = "actuator" if row["name"] == "actuator" else "sensor"
        lines.append(
            f"{row['name']:<9} {row['tau'] if row['tau'] is not None else '-':>4} "
            f"{number(row['eps_rkf'])} {number(row['eps_akf'])} {row['decision'] or '-':<9} "
            f"{row['channel'] or '-':<9} {number(row['paper']['eps_rkf'])} "
            f"{number(row['paper']['eps_akf'])} {expected:<9}"
        )
    return "\n".join(lines)
