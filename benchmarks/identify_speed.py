"""What identifying an airframe and replaying with it cost, on the ALFA flights.

    python benchmarks/identify_speed.py [ALFA_DIR] [--folds N] [--events OUT.json]

Prints the CPU and wall seconds of reading the 17 logs to their nominal parts, of N folds of the
leave-one-out (each an `identify` on the other 16 flights, as `score --leave-one-out` runs
them one per worker), and of replaying the 17 flights with the bundled carbonz airframe (CPU of
this process, time.process_time). ``--events`` writes each replay's events, to compare two
versions event by event. Run it when nothing else is running: the CPU seconds are steadier than
the wall, but both grow on a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from fdi_service.config import default_config, with_airframe
from fdi_service.identification.identify import IdentifyOptions
from fdi_service.identification.leave_one_out import fold_document, nominal_parts
from fdi_service.identification.servo_map import parse_servo_map
from fdi_service.replay import replay_log

T = TypeVar("T")
SERVOS = "2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right"
ALFA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "alfa"


def _timed(what: str, run: Callable[[], T]) -> T:
    """``run()``, printing its CPU and wall seconds."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = run()
    print(f"{what}: {time.process_time() - cpu:.2f} s CPU, {time.perf_counter() - wall:.2f} s wall")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("alfa", nargs="?", type=Path, default=ALFA)
    parser.add_argument("--folds", type=int, default=1)
    parser.add_argument("--events", type=Path)
    args = parser.parse_args()
    logs = sorted(args.alfa.glob("*.tlog"))
    if not logs:
        raise SystemExit(f"identify_speed: no .tlog in {args.alfa}")
    flights = [(p, json.loads(p.with_name(p.stem + ".truth.json").read_text())) for p in logs]
    options = IdentifyOptions.from_config(default_config().get("identify"))
    servo_map = parse_servo_map(SERVOS)
    inputs = _timed("read 17 logs", lambda: nominal_parts(flights, servo_map, options.dt))
    for i in range(args.folds):
        _timed(f"fold {i} (identify on 16)", lambda i=i: fold_document(inputs, (i,), options))
    config = with_airframe(default_config(), "carbonz")
    events = _timed(
        f"replay of {len(logs)} flights with carbonz",
        lambda: {p.name: replay_log(p, config).report["events"] for p in logs},
    )
    if args.events:
        args.events.write_text(json.dumps(events, indent=1, default=str))


if __name__ == "__main__":
    main()
