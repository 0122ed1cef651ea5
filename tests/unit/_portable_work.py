"""A small filter run on the compiled step kernels, printed as JSON: what the portability test
compares between the host's CPU target and numba's generic one.

The kernels used (``steady_okf``, ``window_statistic``) are few and small, so a cold compile
stays cheap, but they hold the fused and reassociated sums (``SUMS``, in ``_matvec``) whose
order follows the CPU's vector width: the steady-gain Kalman filter (eqs. 1-5) on a random
model with a sensor bias, and the windowed NQI test (eqs. 18-19) that decides the alarms.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from scipy.stats import chi2

from fdi_service.estimation.step_kernels import steady_okf, window_statistic

WIDTHS = (5, 20)
ALPHA = 1e-3


def _model(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A stable random model (5 states, 2 inputs, 4 sensors, correlated sensor noise) and its
    steady gain K and S^-1, from the Riccati recursion iterated to its fixed point."""
    n, p, N = 5, 2, 4
    A = rng.normal(size=(n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    root = rng.normal(size=(N, N)) * 0.1
    m = {"A": A, "B": rng.normal(size=(n, p)), "Q": np.diag(rng.uniform(1e-4, 1e-2, n))}
    m |= {"H": rng.normal(size=(N, n)), "R": root @ root.T + 1e-2 * np.eye(N)}
    P = np.eye(n)
    for _ in range(500):
        prior = A @ P @ A.T + m["Q"]
        S = m["H"] @ prior @ m["H"].T + m["R"]
        K = prior @ m["H"].T @ np.linalg.inv(S)
        P = (np.eye(n) - K @ m["H"]) @ prior
    return m | {"K": K, "S_inv": np.linalg.inv(S)}


def run(seed: int = 0, steps: int = 300) -> dict:
    """The filter's alarms and window widths (decisions) and its NQI and estimates (numbers)."""
    rng = np.random.default_rng(seed)
    m = _model(rng)
    n, N = m["A"].shape[0], m["H"].shape[0]
    widths = np.array(WIDTHS, dtype=np.int64)
    dof = np.arange(max(WIDTHS) * N + 1)
    tables = np.array([np.where(dof <= w * N, chi2.isf(ALPHA, dof), np.inf) for w in WIDTHS])
    tables[:, 0] = np.inf  # a window without data raises no alarm
    truth, x = np.zeros(n), np.zeros(n)
    x_post, innovation, whitened = np.empty(n), np.empty(N), np.empty(N)
    nqi_window, dof_window = np.zeros(max(WIDTHS)), np.zeros(max(WIDTHS), dtype=np.int64)
    out: dict[str, list] = {"alarms": [], "widths": [], "nqi": [], "x": []}
    for j in range(steps):
        u = rng.normal(size=m["B"].shape[1])
        noise = rng.normal(size=n) * np.sqrt(np.diag(m["Q"]))
        truth = m["A"] @ truth + m["B"] @ u + noise
        z = m["H"] @ truth + rng.multivariate_normal(np.zeros(N), m["R"])
        z[1] += 0.5 if 150 <= j < 200 else 0.0  # a bias on sensor 1
        nqi = steady_okf(x, z, u, m["A"], m["B"], m["H"], m["K"], m["S_inv"], x_post,
                         innovation, whitened)  # fmt: skip
        x = x_post.copy()
        nqi_window[:-1], dof_window[:-1] = nqi_window[1:].copy(), dof_window[1:].copy()
        nqi_window[-1], dof_window[-1] = nqi, N
        stat, threshold, width = window_statistic(nqi_window, dof_window, widths, tables)
        if stat > threshold:
            out["alarms"].append(j)
        out["widths"].append(int(width))
        out["nqi"].append(float(nqi))
        out["x"].append(x.tolist())
    return out


if __name__ == "__main__":
    json.dump(run(), sys.stdout)
