"""Core benchmark: the supervisor step beside filterpy's KalmanFilter on the same 9x9 model,
and the Monte Carlo throughput. A benchmark prints figures; it asserts nothing.

The supervisor step is timed per supervisor state over the paper's bias scenario (1000 steps):
nominal (OKF + windowed NQI + GLR detectors), isolating (OKF + RKF + AKF + hypothesis bank),
and fault handling (OKF clearing test + RKF + AKF), which is the paper's "whole" RAKF step.
filterpy runs predict(u) + update(z) on the same data in the same process, each of its steps
right after the supervisor's (a change of load then hits both alike).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from fdi_service.estimation import Supervisor, SupervisorConfig, kernels
from fdi_service.evaluation.flights import fly
from fdi_service.evaluation.montecarlo import evaluate
from fdi_service.evaluation.reproduction import STEPS, scenario_plan
from fdi_service.model import load_model


def _median_us(samples: list[int]) -> float | None:
    return round(float(np.median(samples)) / 1000.0, 2) if samples else None


def _filterpy(model):
    try:
        from filterpy.kalman import KalmanFilter
    except ImportError:
        return None
    kf = KalmanFilter(dim_x=model.n_states, dim_z=model.n_measurements, dim_u=model.n_inputs)
    kf.F, kf.B, kf.H = model.A, model.B, model.H
    kf.Q, kf.R = model.process_noise, model.R
    return kf


def _timed(call, *args) -> tuple[Any, int]:
    start = time.perf_counter_ns()
    result = call(*args)
    return result, time.perf_counter_ns() - start


def time_steps(model, flights, repeats: int = 3) -> tuple[dict[str, float | None], float | None]:
    """Per-state medians of the supervisor step and the median filterpy predict + update,
    stepped alternately on the same data, so that both see the same load."""
    kernels.warm()  # loading the compiled kernels is start-up, not a step
    by_mode: dict[str, list[int]] = {}
    every: list[int] = []
    peer: list[int] = []
    for _ in range(repeats):
        supervisor = Supervisor(model, SupervisorConfig.from_config())
        kf = _filterpy(model)
        for j in range(STEPS):
            control = flights.command[j - 1, 0] if j else np.zeros(model.n_inputs)
            measurement = flights.measurement[j, 0]
            result, elapsed = _timed(supervisor.step, measurement, control)
            by_mode.setdefault(str(result.mode), []).append(elapsed)
            every.append(elapsed)
            if kf is not None:
                start = time.perf_counter_ns()
                kf.predict(u=control)
                kf.update(measurement)
                peer.append(time.perf_counter_ns() - start)
    handling = by_mode.get("sensor_fault", []) + by_mode.get("actuator_fault", [])
    figures = {
        "nominal_us": _median_us(by_mode.get("nominal", [])),
        "isolating_us": _median_us(by_mode.get("isolating", [])),
        "fault_handling_us": _median_us(handling),
        "mean_over_scenario_us": round(float(np.mean(every)) / 1000.0, 2),
    }
    return figures, _median_us(peer)


def bench_core(mc_runs: int = 1000, workers: int = 2, airframe: str = "zagi") -> dict[str, Any]:
    model = load_model(airframe)
    flights = fly(model, scenario_plan("bias", model), STEPS, np.random.default_rng(0))
    supervisor, filterpy_us = time_steps(model, flights)
    started = time.perf_counter()
    evaluate(model, "default", mc_runs, STEPS, seed=0, workers=workers)
    mc_seconds = time.perf_counter() - started
    step_us = supervisor["fault_handling_us"]
    return {
        "supervisor_step_us": step_us,
        "filterpy_step_us": filterpy_us,
        "ratio": round(step_us / filterpy_us, 2) if step_us and filterpy_us else None,
        "supervisor_by_state_us": supervisor,
        "ratio_by_state": {
            key.removesuffix("_us"): round(value / filterpy_us, 2)
            for key, value in supervisor.items()
            if value and filterpy_us and key != "mean_over_scenario_us"
        },
        "mc_runs": mc_runs,
        "mc_steps_per_run": STEPS,
        "mc_seconds": round(mc_seconds, 2),
        "mc_runs_per_s": round(mc_runs / mc_seconds, 2),
        "mc_workers": workers,
    }
