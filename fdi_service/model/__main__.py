"""`python -m fdi_service.model [airframe]`: print trim, derivatives, matrices and modes."""

from __future__ import annotations

import math
import sys

import numpy as np

from fdi_service.config import ConfigError
from fdi_service.model.airframe import load_model_airframe
from fdi_service.model.linearise import modes_table


def main(argv: list[str]) -> int:
    try:
        airframe = load_model_airframe(argv[0] if argv else "zagi")
        model = airframe.linear_model()
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    trim = model.trim
    np.set_printoptions(precision=5, suppress=True, linewidth=120)
    print(f"airframe {airframe.name} ({airframe.source}), dt = {model.dt} s")
    print(
        f"trim: Va = {trim.airspeed} m/s, alpha = {math.degrees(trim.alpha):.3f} deg, "
        f"elevator = {math.degrees(trim.elevator):.3f} deg, throttle = {trim.throttle:.4f}"
    )
    if airframe.parameters is not None:
        derivs = airframe.stability_derivatives(trim).as_dict()
        print("derivatives: " + ", ".join(f"{k} {v:.5f}" for k, v in derivs.items()))
        a, b = airframe.continuous_matrices(trim)
        print(f"A =\n{a}\nB =\n{b}")
        print(modes_table(a))
    print(f"Ad =\n{model.A}\nBd =\n{model.B}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
