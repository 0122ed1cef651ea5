"""Every run of the Monte Carlo, for comparing two versions run by run (not only the summary).

    python benchmarks/montecarlo_runs.py OUT.json [--runs 1000] [--steps 1000] [--seed 0]
    cmp before.json after.json   # identical files: every run's outcome is the same

Writes, for both modes (paper, default), each run's fault kind, detection step, isolated class
and channel, false alarms and RMSE during the fault (to 1e-9), and prints the wall time and the
CPU seconds of the worker processes. A change to a kernel that claims "the same decisions" is
checked with it: the summary of ``evaluate`` can hide two runs that changed in opposite ways.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

from fdi_service.evaluation.montecarlo import evaluate
from fdi_service.model import load_model


def outcomes(scores: list) -> list[tuple]:
    return [
        (
            score.fault.get("kind"),
            score.detected_step,
            score.isolated_class,
            score.isolated_channel,
            score.false_alarms,
            None if score.rmse_active is None else round(score.rmse_active, 9),
        )
        for score in scores
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    model = load_model("zagi")
    dump = {}
    for mode in ("paper", "default"):
        started = time.perf_counter()
        scores = evaluate(model, mode, args.runs, args.steps, args.seed, args.workers)
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        print(
            f"{mode}: {len(scores)} runs, {time.perf_counter() - started:.2f} s wall, "
            f"workers' CPU so far {children.ru_utime + children.ru_stime:.2f} s"
        )
        dump[mode] = outcomes(scores)
    args.out.write_text(json.dumps(dump))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
