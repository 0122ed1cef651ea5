"""Vectorised flights of the linear ZAGI model with injected faults, for evaluation.

R runs fly at once: x(j+1) = A x(j) + B u_applied(j) + G w(j), z(j) = H x(j) + V(j), with the
simulator's autopilot (state feedback on the true state) and excitation schedule, so that what
the Monte Carlo scores is the same closed loop the bundled simulator flies. Faults follow the
simulator's definitions: sensor faults change the measured channel, actuator faults change the
input the plant receives while the commanded input (what the monitor sees) stays as it was.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fdi_service.model.linear_model import LinearModel
from sim_bridge.excitation import default_schedule, excitation
from sim_bridge.plant.autopilot import AutopilotGains

SENSOR_KINDS = ("bias", "noise", "drift", "stuck", "dropout")
ACTUATOR_KINDS = ("loe", "stuck")
NO_FAULT = -1


@dataclass(frozen=True)
class FaultPlan:
    """One fault (or none) per run. ``kind`` indexes SENSOR_KINDS or ACTUATOR_KINDS by
    ``is_actuator``; -1 is a fault-free run. Steps are inclusive: onset <= j <= end."""

    kind: np.ndarray  # (R,) int
    is_actuator: np.ndarray  # (R,) bool
    target: np.ndarray  # (R,) channel or input index
    magnitude: np.ndarray  # (R,) see ``describe``
    onset: np.ndarray  # (R,) step
    end: np.ndarray  # (R,) step

    @property
    def runs(self) -> int:
        return self.kind.size

    def faulty(self) -> np.ndarray:
        return self.kind != NO_FAULT

    def active(self, step: int) -> np.ndarray:
        return self.faulty() & (self.onset <= step) & (step <= self.end)

    def describe(self, run: int, model: LinearModel) -> dict:
        if self.kind[run] == NO_FAULT:
            return {"kind": "none"}
        names = model.input_names if self.is_actuator[run] else model.measurement_names
        kinds = ACTUATOR_KINDS if self.is_actuator[run] else SENSOR_KINDS
        return {
            "kind": kinds[self.kind[run]],
            "class": "actuator" if self.is_actuator[run] else "sensor",
            "target": names[self.target[run]],
            "magnitude": float(self.magnitude[run]),
            "onset_step": int(self.onset[run]),
            "end_step": int(self.end[run]),
        }


def paper_plan(kind: str, target: int, magnitude: float, onset: int, end: int) -> FaultPlan:
    """A single-run plan for the paper's scenarios (section 4)."""
    is_actuator = kind == "loe"
    kinds = ACTUATOR_KINDS if is_actuator else SENSOR_KINDS
    return FaultPlan(
        kind=np.array([kinds.index(kind)]),
        is_actuator=np.array([is_actuator]),
        target=np.array([target]),
        magnitude=np.array([float(magnitude)]),
        onset=np.array([onset]),
        end=np.array([end]),
    )


def random_plan(
    model: LinearModel, runs: int, steps: int, rng: np.random.Generator, fault_free: float = 0.2
) -> FaultPlan:
    """Random faults: kind, target, magnitude, onset and duration drawn per run.

    Magnitudes: bias 3-20 sigma of the channel (either sign); noise x3-x20; drift reaching
    3-20 sigma after 10 s; stuck sensor frozen at its value at onset; dropout: no data.
    Actuators (only inputs that move the aircraft, i.e. a non-zero B column): loss of
    effectiveness leaving 0-60 % of the deflection about trim, or stuck where it was at onset.
    Onset 10 s .. 60 % of the flight; duration 10-40 s. ``fault_free`` of the runs have none.
    """
    sigma = np.sqrt(np.diag(model.R))
    movable = np.flatnonzero(np.linalg.norm(model.B, axis=0) > 0)
    is_actuator = rng.random(runs) < 0.3
    kind = np.where(
        is_actuator,
        rng.integers(0, len(ACTUATOR_KINDS), runs),
        rng.integers(0, len(SENSOR_KINDS), runs),
    )
    target = np.where(
        is_actuator,
        rng.choice(movable, runs),
        rng.integers(0, model.n_measurements, runs),
    )
    size = rng.uniform(3.0, 20.0, runs)
    sign = rng.choice([-1.0, 1.0], runs)
    magnitude = np.select(
        [
            is_actuator & (kind == ACTUATOR_KINDS.index("loe")),
            is_actuator,
            kind == SENSOR_KINDS.index("bias"),
            kind == SENSOR_KINDS.index("noise"),
            kind == SENSOR_KINDS.index("drift"),
        ],
        [
            rng.uniform(0.0, 0.6, runs),
            0.0,
            sign * size * sigma[target],
            size,
            sign * size * sigma[target] / (10.0 / model.dt),  # per step
        ],
        default=0.0,
    )
    onset = rng.integers(int(10 / model.dt), max(int(0.6 * steps), int(10 / model.dt) + 1), runs)
    end = np.minimum(onset + rng.integers(int(10 / model.dt), int(40 / model.dt), runs), steps - 1)
    free = rng.random(runs) < fault_free
    kind = np.where(free, NO_FAULT, kind)
    return FaultPlan(kind, is_actuator & ~free, target, magnitude, onset, end)


@dataclass(frozen=True)
class Flights:
    """Recorded flights: arrays over (steps, runs, ...)."""

    truth: np.ndarray  # x(j)
    measurement: np.ndarray  # z(j) as transmitted, NaN where dropped out
    command: np.ndarray  # u(j) commanded (what the monitor sees); applied from j to j+1
    applied: np.ndarray  # u(j) the plant actually received


@dataclass(frozen=True)
class RunStreams:
    """Random streams that each own a consecutive block of runs: the blocks flown together
    draw, block by block, what each would draw flown alone (a Monte Carlo chunk keeps its seed)."""

    generators: Sequence[np.random.Generator]
    runs: Sequence[int]

    @classmethod
    def single(cls, rng: np.random.Generator, runs: int) -> RunStreams:
        return cls((rng,), (runs,))

    def standard_normal(self, shape: tuple[int, int]) -> np.ndarray:
        """(runs, k) draws, each block's rows from its own stream."""
        out = np.empty(shape)
        start = 0
        for generator, runs in zip(self.generators, self.runs, strict=True):
            generator.standard_normal(out=out[start : start + runs])
            start += runs
        return out

    def index_in_block(self) -> np.ndarray:
        """Each run's index within its own block."""
        return np.concatenate([np.arange(runs) for runs in self.runs])


def excitation_series(steps: int, dt: float, seeds: int) -> np.ndarray:
    """(seeds, steps, inputs) excitation schedules; runs cycle through the seeds."""
    return _excitation_series(steps, dt, seeds).copy()


@functools.lru_cache(maxsize=8)
def _excitation_series(steps: int, dt: float, seeds: int) -> np.ndarray:
    """``excitation_series``, kept: the same for every chunk of a Monte Carlo process."""
    duration = steps * dt
    series = np.zeros((seeds, steps, 4))
    for seed in range(seeds):
        schedule = default_schedule(duration, seed=seed)
        for j in range(steps):
            series[seed, j] = excitation(schedule, j * dt)
    return series


def fly(
    model: LinearModel,
    plan: FaultPlan,
    steps: int,
    rng: np.random.Generator | RunStreams,
    autopilot: bool = True,
    excitation_seeds: int = 8,
    excitation_scale: float = 1.0,
) -> Flights:
    """Fly ``plan.runs`` runs of ``steps`` steps (x(0) = 0, trim), from one stream or from
    ``RunStreams`` (runs in blocks, each flown as if alone)."""
    R, n, N, p = plan.runs, model.n_states, model.n_measurements, model.n_inputs
    streams = rng if isinstance(rng, RunStreams) else RunStreams.single(rng, R)
    gains = AutopilotGains().matrix() if autopilot else np.zeros((p, n))
    inputs = excitation_scale * excitation_series(steps, model.dt, excitation_seeds)
    schedule_of_run = streams.index_in_block() % excitation_seeds
    process_root = np.linalg.cholesky(model.Q + 1e-300 * np.eye(model.Q.shape[0]))
    noise_root = np.linalg.cholesky(model.R + 1e-300 * np.eye(N))
    truth = np.zeros((steps, R, n))
    measurement = np.zeros((steps, R, N))
    command = np.zeros((steps, R, p))
    applied = np.zeros((steps, R, p))
    rows = np.arange(R)
    channel = np.where(plan.is_actuator, 0, plan.target)  # the faulty sensor channel (or 0)
    actuator_input = np.where(plan.is_actuator, plan.target, 0)  # the faulty input (or 0)
    x = np.zeros((R, n))
    frozen_z = np.zeros(R)
    frozen_u = np.zeros(R)
    for j in range(steps):
        if j:
            w = streams.standard_normal((R, process_root.shape[0])) @ process_root.T
            x = x @ model.A.T + applied[j - 1] @ model.B.T + w @ model.G.T
        truth[j] = x
        v = streams.standard_normal((R, N)) @ noise_root.T
        z = x @ model.H.T + v
        active = plan.active(j)
        sensor = active & ~plan.is_actuator
        frozen_z = np.where(sensor & (j == plan.onset), z[rows, channel], frozen_z)
        z[rows, channel] = _sensor_fault(
            plan, j, z[rows, channel], v[rows, channel], frozen_z, sensor
        )
        measurement[j] = z
        u = inputs[schedule_of_run, j] - x @ gains.T
        command[j] = u
        actuator = active & plan.is_actuator
        frozen_u = np.where(actuator & (j == plan.onset), u[rows, actuator_input], frozen_u)
        u_applied = u.copy()
        u_applied[rows, actuator_input] = _actuator_fault(
            plan, u[rows, actuator_input], frozen_u, actuator
        )
        applied[j] = u_applied
    return Flights(truth, measurement, command, applied)


def _sensor_fault(plan, j, value, noise, frozen, active) -> np.ndarray:
    kind = plan.kind
    faulty = np.select(
        [
            kind == SENSOR_KINDS.index("bias"),
            kind == SENSOR_KINDS.index("noise"),
            kind == SENSOR_KINDS.index("drift"),
            kind == SENSOR_KINDS.index("stuck"),
            kind == SENSOR_KINDS.index("dropout"),
        ],
        [
            value + plan.magnitude,
            value + (plan.magnitude - 1.0) * noise,  # noise x k: V -> k V (eq. 24 adds 10 V)
            value + plan.magnitude * (j - plan.onset + 1),
            frozen,
            np.nan,
        ],
        default=value,
    )
    return np.where(active, faulty, value)


def _actuator_fault(plan, command, frozen, active) -> np.ndarray:
    loe = plan.kind == ACTUATOR_KINDS.index("loe")
    faulty = np.where(loe, plan.magnitude * command, frozen)
    return np.where(active, faulty, command)
