"""PNG figures like the paper's Figs. 1-18 (matplotlib, the optional "plots" extra)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from fdi_service.evaluation.reproduction import END, ONSET
from fdi_service.model.linear_model import STATE_LABELS, LinearModel

# (scenario, second state shown beside theta): the paper shows u for the sensor faults and w
# for the actuator fault.
LAYOUT = (("bias", "u"), ("noise", "u"), ("actuator", "w"))


def write_figures(model: LinearModel, traces: dict, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    number = 1
    for scenario, second in LAYOUT:
        trace = traces[scenario]
        time = np.arange(len(trace.nqi)) * model.dt
        for index, name in ((0, "RKF"), (1, "AKF")):
            paths.append(_eps_figure(folder, number, scenario, name, time, trace.eps[:, index]))
            number += 1
        for name, estimate in (("RKF", trace.rkf), ("AKF", trace.akf)):
            for state in ("theta", second):
                paths.append(
                    _estimate_figure(
                        folder, number, scenario, name, state, model, time, trace, estimate
                    )
                )
                number += 1
    return paths


def _shade_fault(axes) -> None:
    axes.axvspan(ONSET * 0.1, END * 0.1, color="tab:red", alpha=0.08, label="fault")


def _eps_figure(folder, number, scenario, name, time, eps) -> Path:
    figure, axes = plt.subplots(figsize=(7, 3))
    axes.plot(time, eps, lw=0.8)
    _shade_fault(axes)
    axes.set_yscale("log")
    axes.set_xlabel("time (s)")
    axes.set_ylabel("eps(k), eq. 21")
    axes.set_title(f"Fig. {number}: eq. 21 statistic of the {name}, {scenario} fault")
    return _save(figure, folder / f"fig{number:02d}_{scenario}_eps_{name.lower()}.png")


def _estimate_figure(folder, number, scenario, name, state, model, time, trace, estimate) -> Path:
    i = model.state_names.index(state)
    figure, axes = plt.subplots(figsize=(7, 3))
    axes.plot(time, trace.measurement[:, i], ".", ms=1.5, color="0.6", label="measured")
    axes.plot(time, trace.truth[:, i], lw=1.0, color="k", label="true")
    axes.plot(time, estimate[:, i], lw=1.0, color="tab:blue", label=f"{name} estimate")
    _shade_fault(axes)
    shown = np.concatenate([trace.truth[:, i], estimate[:, i]])
    low, high = np.nanmin(shown), np.nanmax(shown)
    margin = 0.1 * (high - low) + 1e-6
    axes.set_ylim(low - margin, high + margin)
    axes.set_xlabel("time (s)")
    axes.set_ylabel(f"{state} ({STATE_LABELS.get(state, state)})")
    axes.legend(loc="upper right", fontsize=7)
    axes.set_title(f"Fig. {number}: {state} by the {name}, {scenario} fault")
    return _save(figure, folder / f"fig{number:02d}_{scenario}_{state}_{name.lower()}.png")


def _save(figure, path: Path) -> Path:
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
