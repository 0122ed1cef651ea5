"""Monte Carlo evaluation: random faults on vectorised flights, scored against the truth.

Each chunk of runs is flown from its own seed; a process monitors a few chunks at once with one
BatchSupervisor (the same object that runs live); processes run in parallel.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, fields

import numpy as np

from fdi_service.estimation import BatchSupervisor, SupervisorConfig
from fdi_service.estimation.kalman import predict_covariance, predict_state, update
from fdi_service.estimation.plain_okf import plain_okf_estimates
from fdi_service.estimation.transitions import ALARMS, DIAGNOSES
from fdi_service.evaluation.flights import (
    ACTUATOR_KINDS,
    SENSOR_KINDS,
    FaultPlan,
    Flights,
    RunStreams,
    fly,
    random_plan,
)
from fdi_service.model.linear_model import LinearModel

MODES = {
    "paper": {"detector": "paper", "isolation": "paper"},
    "default": {"detector": "windowed", "isolation": "default"},
}
GRACE_STEPS = 20  # a detection up to 2 s after the fault ends still belongs to it


@dataclass
class RunScore:
    """What the monitor did in one run, against what happened."""

    fault: dict
    detected_step: int | None = None
    isolated_class: str | None = None
    isolated_channel: str | None = None
    false_alarms: int = 0
    clean_steps: int = 0  # steps outside any fault window (false-alarm exposure)
    rmse_active: float | None = None
    rmse_okf: float | None = None
    size_sigma: float | None = None


def nominal_filter_estimates(model: LinearModel, flights: Flights) -> np.ndarray:
    """The plain OKF over the same data, for the RMSE comparison (no detection, no switch).

    The numpy reference of ``plain_okf.plain_okf_estimates``, which the chunks use."""
    steps, runs, _ = flights.measurement.shape
    x = np.zeros((runs, model.n_states))
    P = np.tile(np.eye(model.n_states), (runs, 1, 1))
    out = np.zeros((steps, runs, model.n_states))
    for j in range(steps):
        if j:
            x_prior = predict_state(x, model.A, flights.command[j - 1] @ model.B.T)
            P_prior = predict_covariance(P, model.A, model.process_noise)
        else:
            x_prior, P_prior = x, P
        z = flights.measurement[j]
        present = np.isfinite(z)
        result = update(x_prior, P_prior, np.where(present, z, 0.0), present, model.H, model.R)
        x, P = result.x, result.P
        out[j] = x
    return out


def compiled_nominal_filter_estimates(model: LinearModel, flights: Flights) -> np.ndarray:
    """``nominal_filter_estimates``, compiled (``plain_okf``): the same numbers to rounding."""
    return plain_okf_estimates(
        flights.measurement, flights.command, model.A, model.B, model.H, model.R,
        model.process_noise,
    )  # fmt: skip


def monitor(model: LinearModel, config: SupervisorConfig, flights: Flights) -> tuple:
    """Run the batched supervisor; return per-step estimates and the events per run."""
    steps, runs, _ = flights.measurement.shape
    supervisor = BatchSupervisor(model, config, runs=runs)
    estimates = np.zeros((steps, runs, model.n_states))
    events: list[list] = [[] for _ in range(runs)]
    for j in range(steps):
        control = flights.command[j - 1] if j else np.zeros_like(flights.command[0])
        batch = supervisor.step(flights.measurement[j], control)
        estimates[j] = batch.estimate
        for run, event in batch.events:
            events[run].append(event)
    return estimates, events


def score_runs(
    model: LinearModel, plan: FaultPlan, flights: Flights, estimates, events, okf_estimates
) -> list[RunScore]:
    sigma = np.sqrt(np.diag(model.R))
    steps = flights.measurement.shape[0]
    scores = []
    for run in range(plan.runs):
        score = RunScore(fault=plan.describe(run, model))
        faulty = plan.kind[run] >= 0
        onset = plan.onset[run] if faulty else steps
        window_end = plan.end[run] + GRACE_STEPS if faulty else -1
        score.clean_steps = steps - max(0, min(window_end, steps - 1) - onset + 1)
        for event in events[run]:
            if event.type not in ALARMS:  # a screen (dropout, stuck) is a detection too
                continue
            if onset <= event.step <= window_end:
                if score.detected_step is None:
                    score.detected_step = event.step
            else:
                score.false_alarms += 1
        if faulty and score.detected_step is not None:
            for event in events[run]:
                if event.type in DIAGNOSES and score.detected_step <= event.step <= window_end:
                    score.isolated_class = str(event.fault_class)
                    score.isolated_channel = event.channel
                    break
        if faulty:
            span = slice(plan.onset[run], plan.end[run] + 1)
            truth = flights.truth[span, run]
            score.rmse_active = _rmse(estimates[span, run] - truth)
            score.rmse_okf = _rmse(okf_estimates[span, run] - truth)
            score.size_sigma = _size_in_sigma(plan, run, sigma, model.dt)
        scores.append(score)
    return scores


def _rmse(error: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(error**2, axis=-1))))


def _size_in_sigma(plan: FaultPlan, run: int, sigma: np.ndarray, dt: float) -> float | None:
    """Fault size in sigma of the channel: bias |b|/sigma, noise factor k, drift after 1 s."""
    if plan.is_actuator[run]:
        return None
    kind = SENSOR_KINDS[plan.kind[run]]
    scale = sigma[plan.target[run]]
    if kind == "bias":
        return abs(plan.magnitude[run]) / scale
    if kind == "noise":
        return float(plan.magnitude[run])
    if kind == "drift":
        return abs(plan.magnitude[run]) * (1.0 / dt) / scale
    return None


def evaluate_chunks(
    model: LinearModel, mode: str, chunks: list[tuple[int, int]], steps: int
) -> list[list[RunScore]]:
    """Fly each chunk ``(runs, seed)`` from its own seed, monitor them all as one batch, and
    score each: one process's work.

    A chunk's runs are what its seed makes of them alone; the batch only shares the per-step
    cost of the supervisor's shell (a larger batch is a little faster, ``benchmarks/HISTORY.md``),
    since the runs of a batch never interact.
    """
    sizes = [runs for runs, _ in chunks]
    generators = [np.random.default_rng(seed) for _, seed in chunks]
    plan = _joined(
        [random_plan(model, runs, steps, rng) for runs, rng in zip(sizes, generators, strict=True)]
    )
    flight = fly(model, plan, steps, RunStreams(generators, sizes))  # each chunk as if alone
    config = SupervisorConfig.from_config(MODES[mode])
    estimates, events = monitor(model, config, flight)
    okf = compiled_nominal_filter_estimates(model, flight)
    scores = score_runs(model, plan, flight, estimates, events, okf)
    bounds = np.cumsum([0, *sizes])
    return [scores[start:end] for start, end in itertools.pairwise(bounds)]


def _joined(plans: list[FaultPlan]) -> FaultPlan:
    """Plans side by side, in the order of their runs."""
    names = [field.name for field in fields(FaultPlan)]
    return FaultPlan(**{name: np.concatenate([getattr(p, name) for p in plans]) for name in names})


def evaluate(
    model: LinearModel,
    mode: str,
    runs: int,
    steps: int = 1000,
    seed: int = 0,
    workers: int = 2,
    chunk_runs: int = 250,
    batch_runs: int = 500,
    progress: Callable[[int, int], None] | None = None,
) -> list[RunScore]:
    """All chunks of ``runs`` runs, in ``workers`` processes (1: in this process).

    Chunks of ``chunk_runs`` fix the runs (one seed each, whatever the workers); a process
    monitors up to ``batch_runs`` of them at once (memory: about 1 MB per run of 1000 steps).
    """
    sizes = [min(chunk_runs, runs - start) for start in range(0, runs, chunk_runs)]
    seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(len(sizes))]
    chunks = list(zip(sizes, seeds, strict=True))
    per_worker = math.ceil(len(chunks) / max(workers, 1))  # every worker busy
    per_job = max(1, min(batch_runs // chunk_runs, per_worker))
    jobs = [chunks[start : start + per_job] for start in range(0, len(chunks), per_job)]
    results: list[list[list[RunScore]]] = [[] for _ in jobs]
    done = 0
    if workers <= 1:
        for index, job in enumerate(jobs):
            results[index] = evaluate_chunks(model, mode, job, steps)
            done += sum(size for size, _ in job)
            if progress:
                progress(done, runs)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {
                pool.submit(evaluate_chunks, model, mode, job, steps): i
                for i, job in enumerate(jobs)
            }
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                done += sum(size for size, _ in jobs[futures[future]])
                if progress:
                    progress(done, runs)
    return [score for job in results for chunk in job for score in chunk]


def summarise(scores: list[RunScore], dt: float) -> dict:
    """The headline figures over all runs."""
    faulty = [s for s in scores if s.fault["kind"] != "none"]
    detected = [s for s in faulty if s.detected_step is not None]
    isolated = [s for s in detected if s.isolated_class is not None]
    class_ok = [s for s in isolated if s.isolated_class == s.fault["class"]]
    channel_ok = [s for s in class_ok if s.isolated_channel == s.fault["target"]]
    delays = np.array([(s.detected_step - s.fault["onset_step"]) * dt for s in detected])
    large = [
        s
        for s in faulty
        if s.fault["kind"] in ("bias", "noise") and s.size_sigma is not None and s.size_sigma >= 5
    ]
    within = [
        s
        for s in large
        if s.detected_step is not None and (s.detected_step - s.fault["onset_step"]) * dt <= 1.0
    ]
    clean_hours = sum(s.clean_steps for s in scores) * dt / 3600.0
    false_alarms = sum(s.false_alarms for s in scores)

    def ratio(part: list, whole: list) -> float | None:
        return len(part) / len(whole) if whole else None

    by_kind = {}
    for cls, kinds in (("sensor", SENSOR_KINDS), ("actuator", ACTUATOR_KINDS)):
        for kind in kinds:
            group = [s for s in faulty if s.fault["class"] == cls and s.fault["kind"] == kind]
            hits = [s for s in group if s.detected_step is not None]
            iso = [s for s in hits if s.isolated_class == cls]
            chan = [s for s in iso if s.isolated_channel == s.fault["target"]]
            group_delays = [(s.detected_step - s.fault["onset_step"]) * dt for s in hits]
            by_kind[f"{cls}:{kind}"] = {
                "runs": len(group),
                "detection_rate": ratio(hits, group),
                "isolation_accuracy": ratio(iso, [s for s in hits if s.isolated_class]),
                "channel_accuracy": ratio(chan, [s for s in hits if s.isolated_class]),
                "median_delay_s": float(np.median(group_delays)) if group_delays else None,
            }
    rmse_pairs = [(s.rmse_active, s.rmse_okf) for s in faulty if s.rmse_active is not None]
    return {
        "runs": len(scores),
        "faulty_runs": len(faulty),
        "detection_rate": ratio(detected, faulty),
        "detection_delay_s": {
            "median": float(np.median(delays)) if delays.size else None,
            "p95": float(np.percentile(delays, 95)) if delays.size else None,
        },
        "detected_within_1s_for_5sigma": ratio(within, large),
        "false_alarms_per_flight_hour": false_alarms / clean_hours if clean_hours else None,
        "false_alarms": false_alarms,
        "clean_flight_hours": clean_hours,
        "isolation_accuracy": ratio(class_ok, isolated),
        "channel_accuracy": ratio(channel_ok, isolated),
        "rmse_during_fault": {
            "monitor": float(np.mean([a for a, _ in rmse_pairs])) if rmse_pairs else None,
            "okf_only": float(np.mean([b for _, b in rmse_pairs])) if rmse_pairs else None,
        },
        "by_kind": by_kind,
    }


def terminal_progress(done: int, total: int) -> None:
    """A one-line progress bar on stderr (only when stderr is a terminal)."""
    if not sys.stderr.isatty():
        return
    width = 30
    filled = int(width * done / max(total, 1))
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()
