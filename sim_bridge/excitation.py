"""Input excitation so that the inputs carry information: doublets, 3-2-1-1 and sine sweeps.

Pure functions of time. A schedule is a tuple of :class:`Manoeuvre`; :func:`default_schedule`
builds a seeded one (the same seed gives the same schedule). Values are perturbations added to
the autopilot's commands, in rad (surfaces) or throttle fraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fdi_service.model.linear_model import INPUT_NAMES

KINDS = ("doublet", "3211", "sweep")


@dataclass(frozen=True)
class Manoeuvre:
    """One excitation manoeuvre on one input.

    doublet: +A for ``unit`` s then -A for ``unit`` s. 3211: +A, -A, +A, -A for 3, 2, 1, 1 units.
    sweep: A sin(phase) with frequency rising linearly from f0 to f1 Hz over ``unit`` s.
    """

    kind: str
    input: str
    start: float
    amplitude: float
    unit: float
    f0: float = 0.2
    f1: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"excitation kind {self.kind!r}: allowed {', '.join(KINDS)}")
        if self.input not in INPUT_NAMES:
            raise ValueError(f"excitation input {self.input!r}: allowed {', '.join(INPUT_NAMES)}")
        if not self.unit > 0:
            raise ValueError(f"excitation unit must be > 0 s, got {self.unit!r}")

    @property
    def duration(self) -> float:
        return {"doublet": 2.0, "3211": 7.0, "sweep": 1.0}[self.kind] * self.unit

    def value(self, t: float) -> float:
        tau = t - self.start
        if tau < 0 or tau >= self.duration:
            return 0.0
        if self.kind == "sweep":
            k = (self.f1 - self.f0) / self.unit
            return self.amplitude * math.sin(2 * math.pi * (self.f0 * tau + 0.5 * k * tau * tau))
        edges, signs = {"doublet": ((1, 2), (1, -1)), "3211": ((3, 5, 6, 7), (1, -1, 1, -1))}[
            self.kind
        ]
        for edge, sign in zip(edges, signs, strict=True):
            if tau < edge * self.unit:
                return sign * self.amplitude
        return 0.0


def excitation(schedule: tuple[Manoeuvre, ...], t: float) -> np.ndarray:
    """Perturbation inputs [elevator, throttle, aileron, rudder] at time t."""
    out = np.zeros(len(INPUT_NAMES))
    for m in schedule:
        out[INPUT_NAMES.index(m.input)] += m.value(t)
    return out


def default_schedule(
    duration: float, seed: int = 0, period: float = 10.0, rudder: bool = False
) -> tuple[Manoeuvre, ...]:
    """Every ``period`` s: an elevator 3-2-1-1, an aileron doublet and a throttle doublet (and a
    1 deg rudder doublet if ``rudder``, for airframes with a rudder servo), with
    seeded jitter of +-0.5 s in start times and +-20 % in amplitude; a sweep on the elevator
    and on the aileron every fourth period. Amplitudes: 2 deg elevator, 3 deg aileron, 0.05
    throttle, small enough to stay in the linear range and inside the elevon travel.
    """
    rng = np.random.default_rng([seed, 3])
    base = [
        ("3211", "elevator", 1.0, math.radians(2.0), 0.3),
        ("doublet", "aileron", 4.5, math.radians(3.0), 0.5),
        ("doublet", "throttle", 7.0, 0.05, 1.0),
    ]
    out: list[Manoeuvre] = []
    k = 0
    while k * period < duration:
        t0 = k * period
        for kind, name, offset, amp, unit in base:
            jitter, scale = rng.uniform(-0.5, 0.5), rng.uniform(0.8, 1.2)
            out.append(Manoeuvre(kind, name, t0 + offset + jitter, amp * scale, unit))
        if k % 4 == 3:
            out[-3] = Manoeuvre("sweep", "elevator", t0 + 1.0, math.radians(1.5), 3.0)
            out[-2] = Manoeuvre("sweep", "aileron", t0 + 4.5, math.radians(2.0), 2.5)
        if rudder:
            out.append(Manoeuvre("doublet", "rudder", t0 + 8.8, math.radians(1.0), 0.5))
        k += 1
    return tuple(m for m in out if m.start < duration)
