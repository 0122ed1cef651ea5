"""`sim-bridge fleet`: a synthetic fleet of simulated flights, each a .tlog with its truth file.

Every flight draws (from one seeded generator) either no fault or one fault: its kind, target,
magnitude, onset and length, written as a fault spec (``KIND:TARGET:MAG@START-END``) and parsed
by :func:`sim_bridge.faults.parse_fault` like one given on the command line. Beside each
``flight-NNNN.tlog`` goes ``flight-NNNN.truth.json`` in the format of the ALFA truth files
(``failure_type``, ``failure_start_s`` and ``failure_end_s`` in seconds after the tlog's first
frame, ``failures[]``), plus the fault's class and spec, so that ``fdi-service fleet`` and the
scoring read real and synthetic flights the same way.
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.faults import FaultSpec, parse_fault

# What each kind of fault can hit, and the magnitude range drawn for it (SI units, sign drawn).
SENSOR_DRAWS: dict[str, tuple[float, float] | None] = {
    "bias": (0.05, 0.5),  # rad, m/s or m: 3-30 sigma of the simulator's sensors
    "noise": (5.0, 20.0),  # noise multiplied by this
    "drift": (0.005, 0.05),  # per second
    "stuck": None,
    "dropout": None,
}
ACTUATOR_DRAWS: dict[str, tuple[float, float] | None] = {
    "loe": (0.0, 0.5),  # fraction of the deflection about trim left
    "stuck": None,
}
SENSOR_TARGETS = ("u", "w", "q", "theta", "h", "p", "r", "phi")
ACTUATOR_TARGETS = ("elevator", "aileron")  # the ZAGI's throttle and (absent) rudder: no B effect
UNSIGNED = frozenset({"noise", "loe"})
ALFA_TYPE = {"throttle": "engine"}  # ALFA names the throttle's failure "engine"


@dataclass(frozen=True)
class FlightPlan:
    """One flight of the fleet: its file stem, seed and fault (None: a healthy flight)."""

    name: str
    seed: int
    duration_s: float
    fault: FaultSpec | None


def draw_fault(rng: np.random.Generator, duration_s: float) -> FaultSpec:
    """One random fault: onset in 10 s .. 60 % of the flight, lasting 10-60 s or to the end."""
    actuator = rng.random() < 0.3
    draws = ACTUATOR_DRAWS if actuator else SENSOR_DRAWS
    kind = str(rng.choice(list(draws)))
    target = str(rng.choice(ACTUATOR_TARGETS if actuator else SENSOR_TARGETS))
    start = round(float(rng.uniform(10.0, max(10.1, 0.6 * duration_s))), 1)
    length = float(rng.uniform(10.0, 60.0))
    end = "" if rng.random() < 0.3 else f"{min(duration_s, round(start + length, 1)):g}"
    magnitude = ""
    bounds = draws[kind]
    if bounds is not None:
        value = float(rng.uniform(*bounds))
        if kind not in UNSIGNED:
            value *= float(rng.choice([-1.0, 1.0]))
        magnitude = f":{value:.4g}"
    return parse_fault(f"{kind}:{target}{magnitude}@{start:g}-{end}")


def plan_fleet(
    flights: int, seed: int, duration_s: float, healthy_fraction: float = 0.2
) -> list[FlightPlan]:
    """The whole fleet, fixed by ``seed``: the same arguments give the same flights."""
    if flights < 1:
        raise ValueError(f"--flights {flights}: must be >= 1")
    if not (math.isfinite(duration_s) and duration_s >= 20.0):
        raise ValueError(f"--duration {duration_s}: must be >= 20 s (faults start at 10 s)")
    if not 0.0 <= healthy_fraction <= 1.0:
        raise ValueError(f"--healthy {healthy_fraction}: must be a fraction 0..1")
    rng = np.random.default_rng(seed)
    plans = []
    for index in range(flights):
        healthy = rng.random() < healthy_fraction
        fault = None if healthy else draw_fault(rng, duration_s)
        flight_seed = int(rng.integers(0, 2**31 - 1))
        plans.append(FlightPlan(f"flight-{index:04d}", flight_seed, duration_s, fault))
    return plans


def truth_record(plan: FlightPlan, first_frame_s: float, fidelity: str) -> dict[str, Any]:
    """The ALFA-style truth of one flight (times in seconds after the tlog's first frame)."""
    failures = []
    if plan.fault is not None:
        fault = plan.fault
        end = None if math.isinf(fault.end) else round(fault.end - first_frame_s, 6)
        failures.append(
            {
                "failure_type": ALFA_TYPE.get(fault.target, fault.target),
                "failure_subtype": fault.kind,
                "failure_class": fault.domain,
                "failure_channel": fault.target,
                "failure_spec": fault.spec,
                "failure_start_s": round(fault.start - first_frame_s, 6),
                "failure_end_s": end,
            }
        )
    first = failures[0] if failures else {}
    return {
        "sequence": plan.name,
        "failure_type": first.get("failure_type", "none"),
        "failure_subtype": first.get("failure_subtype"),
        "failure_class": first.get("failure_class"),
        "failure_channel": first.get("failure_channel"),
        "failure_start_s": first.get("failure_start_s"),
        "failure_end_s": first.get("failure_end_s"),
        "failures": failures,
        "duration_s": plan.duration_s,
        "seed": plan.seed,
        "source": f"sim-bridge fleet ({fidelity} ZAGI simulator)",
    }


def fly_one(plan: FlightPlan, out: Path, fidelity: str, airframe: str) -> Path:
    """Simulate one flight into ``out``/<name>.tlog and write its truth file beside it."""
    from sim_bridge import bridge
    from sim_bridge.build import build_simulator, load_dialect
    from sim_bridge.simulator import SimConfig
    from sim_bridge.telemetry import DEFAULT_RATES, TelemetryEncoder

    faults = () if plan.fault is None else (plan.fault,)
    config = SimConfig(duration=plan.duration_s, seed=plan.seed, fidelity=fidelity, faults=faults)
    sim = build_simulator(config, airframe)
    encoder = TelemetryEncoder(load_dialect(), sim.dt, dict(DEFAULT_RATES), home=sim.config.home)
    tlog = out / f"{plan.name}.tlog"
    partial = tlog.with_name(tlog.name + ".part")
    options = bridge.BridgeOptions(udp=None, tlog=partial, speed=None, quiet=True)
    bridge.run(sim, encoder, options)
    partial.replace(tlog)
    truth = truth_record(plan, first_frame_s=0.0, fidelity=fidelity)
    truth_path = out / f"{plan.name}.truth.json"
    truth_path.write_text(json.dumps(truth, indent=1) + "\n")
    return tlog


def fly_fleet(
    plans: list[FlightPlan], out: Path, fidelity: str, airframe: str, workers: int
) -> list[Path]:
    """All flights, on ``workers`` processes; the files do not depend on the worker count."""
    out.mkdir(parents=True, exist_ok=True)
    if workers <= 1:
        return [fly_one(plan, out, fidelity, airframe) for plan in plans]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(fly_one, plan, out, fidelity, airframe) for plan in plans]
        return [future.result() for future in futures]


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)))


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "fleet",
        help="write a synthetic fleet of .tlog flights with random faults and truth files",
        description="Simulate N flights (one random fault or none each) into DIR as "
        "flight-NNNN.tlog with flight-NNNN.truth.json beside each (ALFA truth format).",
    )
    p.add_argument("--flights", type=int, required=True, metavar="N", help="number of flights")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write to")
    p.add_argument("--seed", type=int, default=0, help="fleet seed (default 0)")
    p.add_argument(
        "--duration", type=float, default=600.0, metavar="S", help="seconds per flight (600)"
    )
    p.add_argument(
        "--fidelity", choices=("linear", "nonlinear"), default="linear", help="plant model"
    )
    p.add_argument("--airframe", default="zagi", help="bundled airframe name or TOML path")
    p.add_argument(
        "--healthy", type=float, default=0.2, metavar="F", help="fraction without a fault (0.2)"
    )
    p.add_argument(
        "--workers", type=int, default=default_workers(), help="processes (default: all cores)"
    )
    p.set_defaults(func=fleet_command)


def fleet_command(args: Any) -> int:
    import sys

    try:
        if args.seed < 0:
            raise ValueError(f"--seed {args.seed}: must be >= 0")
        if args.workers < 1:
            raise ValueError(f"--workers {args.workers}: must be >= 1")
        plans = plan_fleet(args.flights, args.seed, args.duration, args.healthy)
    except ValueError as exc:
        print(f"sim-bridge fleet: {exc}", file=sys.stderr)
        return 2
    try:
        paths = fly_fleet(plans, args.out, args.fidelity, args.airframe, args.workers)
    except OSError as exc:
        print(f"sim-bridge fleet: {args.out}: cannot write ({exc})", file=sys.stderr)
        return 1
    faulty = sum(plan.fault is not None for plan in plans)
    print(
        f"sim-bridge fleet: {len(paths)} flights of {args.duration:g} s in {args.out} "
        f"({faulty} with a fault, {len(paths) - faulty} healthy), seed {args.seed}"
    )
    return 0
