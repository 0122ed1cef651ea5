"""How much a flight tells of a part's effect: could any test find a loss of it, and how soon?

Runs the identified airframe's response filter (fdi_service.estimation.response) over each
log as the monitor does, and beside it the part's signature through the filter's own gains
(:class:`~fdi_service.estimation.response.EffectInformation`). For a loss of a fraction
``--loss`` of the part's effect about the deflection ``--about-pwm`` (1500: the whole
deflection; the simulator's ``loe`` scales the deflection about its trim), it prints the
noncentrality f' J f summed from ``--from`` over each of the ``--after`` spans: twice the
expected log-likelihood ratio of that loss against none, the most any test on these
measurements can gather, whatever its form. A sequential test (a CUSUM) with a threshold of h
nats finds the loss about when f' J f reaches 2 h, and raises a false alarm about once in
(e^h - h - 1) / (KL per second) seconds of nominal flight (Siegmund's approximation), so h of
8-12 nats for one false alarm in about 8-450 flight hours at 0.1 nats per second.

  python -m fdi_service.evaluation.effect_information AIRFRAME.toml LOG... --part elevator \\
      --loss 0.1 --about-pwm 1120 --from 100 --after 5,10,20,50,100 [--nats 10] [--json]

Per log: f' J f over each span, the KL divergence per second over the longest, the seconds
until f' J f reaches 2 h (None: not within the flight), the same with the deflection the loss
is about not known (J's Schur complement: the deflection's spread only), and the RMS of the
part's deflection about ``--about-pwm`` (the excitation the information comes from).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.estimation.response import (
    PWM_CENTRE,
    PWM_SCALE,
    EffectInformation,
    ResponseDetector,
    ResponseModel,
    loss_noncentrality,
    prepared_steps,
    trim_free_noncentrality,
)
from fdi_service.identification.command_path import FlightArrays, step_rows


@dataclass(frozen=True)
class FlightInformation:
    """The per-step terms of one flight: time, the part's input and J's terms."""

    time_s: np.ndarray  # steps the filter ran
    deflection: np.ndarray  # the part's u(k-1) that drove each step
    info: np.ndarray  # steps x 2 x 2


def flight_information(model: ResponseModel, flight: FlightArrays, part: str) -> FlightInformation:
    """J's terms at every used step of ``flight``, the filter started again at each segment of
    used steps (as the monitor after a gap)."""
    tracker = EffectInformation(model, part)
    plain = model.part_columns(part)[0]
    times, deflections, terms = [], [], []
    edges = np.flatnonzero(np.diff(np.r_[0, flight.use.astype(int), 0]))
    for start, end in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        detector = ResponseDetector(model)
        tracker.reset()
        signals = {name: values[start:end] for name, values in flight.signals.items()}
        outputs = {name: values[start:end] for name, values in flight.outputs.items()}
        z, u, dynamic = prepared_steps(model, signals, outputs, end - start)
        steps = np.arange(start, end)
        rows = zip(
            steps.tolist(),
            step_rows(flight.fresh, steps, bool),
            zip(z, u, dynamic, strict=True),
            strict=True,
        )
        for k, fresh, prepared in rows:
            detector.step({}, {}, fresh, prepared)
            record = detector.last_record
            _, info = tracker.add(record)
            if record is not None:
                times.append(float(flight.time_s[k]))
                deflections.append(float(record.u[plain]))
                terms.append(info)
    return FlightInformation(
        np.array(times), np.array(deflections), np.array(terms).reshape(-1, 2, 2)
    )


def summarise(
    info: FlightInformation,
    loss: float,
    about: float,
    start_s: float,
    spans_s: Sequence[float],
    nats: float,
) -> dict[str, Any]:
    """The figures of one flight (see the module doc); ``about`` in the model's input units."""
    after = info.time_s >= start_s
    out: dict[str, Any] = {"noncentrality": {}}
    for span in spans_s:
        inside = after & (info.time_s < start_s + span)
        out["noncentrality"][f"{span:g}"] = round(
            loss_noncentrality(info.info[inside].sum(axis=0), loss, about), 2
        )
    longest = after & (info.time_s < start_s + max(spans_s))
    total = info.info[longest].sum(axis=0)
    flown = float(longest.sum()) * _step(info.time_s)
    lam = loss_noncentrality(total, loss, about)
    out["flown_s"] = round(flown, 1)
    out["kl_per_s"] = round(lam / 2.0 / flown, 4) if flown else None
    cumulative = np.cumsum([loss_noncentrality(j, loss, about) for j in info.info[longest]])
    reached = np.flatnonzero(cumulative >= 2.0 * nats)
    out["seconds_to_2h"] = (
        round(float(info.time_s[longest][reached[0]]) - start_s, 1) if len(reached) else None
    )
    out["trim_free_noncentrality"] = round(trim_free_noncentrality(total, loss), 2)
    deviation = info.deflection[longest] - about
    out["rms_deflection_about"] = (
        round(float(np.sqrt(np.mean(deviation**2))) * PWM_SCALE, 1) if len(deviation) else None
    )
    return out


def _step(time_s: np.ndarray) -> float:
    return float(np.median(np.diff(time_s))) if len(time_s) > 1 else 0.0


def _spans(text: str) -> list[float]:
    try:
        spans = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--after {text!r}: seconds, comma-separated") from None
    if not spans or not all(s > 0 for s in spans):
        raise argparse.ArgumentTypeError(f"--after {text!r}: each span must be positive")
    return spans


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"--loss {text}: a fraction in (0, 1]")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fdi_service.evaluation.effect_information",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("airframe", help="an identified airframe .toml (with a response model)")
    parser.add_argument("logs", nargs="+", type=Path, help="logs to measure on")
    parser.add_argument("--part", default="elevator", help="the part (default elevator)")
    parser.add_argument("--loss", type=_fraction, default=0.1, help="fraction lost (0.1)")
    parser.add_argument("--about-pwm", type=float, default=PWM_CENTRE, help="us (1500)")
    parser.add_argument("--from", dest="start", type=float, default=0.0, help="s in the log")
    parser.add_argument("--after", type=_spans, default=[5.0, 10.0, 20.0, 50.0, 100.0])
    parser.add_argument("--nats", type=float, default=10.0, help="a CUSUM's threshold h (10)")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    try:
        rows = measure(args)
    except (OSError, ValueError) as exc:
        print(f"effect_information: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(rows, indent=1) if args.json else format_table(rows, args))
    return 0


def measure(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Every log's figures (the airframe and logs read as ``fdi-service identify`` reads them)."""
    from fdi_service.airframes import load_airframe
    from fdi_service.identification.airframe_file import IdentifiedAirframe
    from fdi_service.identification.identify import LogSpec, read_inputs

    airframe = load_airframe(args.airframe)
    if not isinstance(airframe, IdentifiedAirframe) or airframe.command_path.response is None:
        raise ValueError(f"{args.airframe}: not an identified airframe with a response model")
    model = airframe.command_path.response
    about = (args.about_pwm - PWM_CENTRE) / PWM_SCALE
    rows = []
    for log in args.logs:
        flight = read_inputs([LogSpec(log)], airframe.servo_map, model.dt).flights[0]
        info = flight_information(model, flight, args.part)
        figures = summarise(info, args.loss, about, args.start, args.after, args.nats)
        rows.append({"log": log.name, **figures})
    return rows


def format_table(rows: Sequence[dict[str, Any]], args: argparse.Namespace) -> str:
    spans = "/".join(f"{s:g}" for s in args.after)
    lines = [
        f"{args.loss:g} of the {args.part}'s effect lost about {args.about_pwm:g} us, "
        f"from {args.start:g} s; h = {args.nats:g} nats",
        f"| log | f'Jf after {spans} s | KL per s | s to 2h | deflection unknown: f'Jf | "
        "RMS deflection about it (us) |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        values = "/".join(f"{v:g}" for v in row["noncentrality"].values())
        reach = "-" if row["seconds_to_2h"] is None else f"{row['seconds_to_2h']:g}"
        kl = "-" if row["kl_per_s"] is None else f"{row['kl_per_s']:g}"
        lines.append(
            f"| {row['log']} | {values} | {kl} | {reach} | {row['trim_free_noncentrality']:g} "
            f"| {row['rms_deflection_about']} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
