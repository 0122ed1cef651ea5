"""How fast sim-bridge makes logs: simulated seconds per wall second, per plant, with and
without writing the tlog and truth file. Prints figures; asserts nothing.

    .venv/bin/python -m sim_bridge.bench [--duration 100]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fdi_service.mavlink import dialect
from sim_bridge import bridge
from sim_bridge.build import build_simulator
from sim_bridge.faults import parse_fault
from sim_bridge.simulator import SimConfig
from sim_bridge.telemetry import TelemetryEncoder


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--duration", type=float, default=100.0)
    args = parser.parse_args()
    mav = dialect.load()
    faults = (parse_fault("bias:theta:2@30-60"),)
    with tempfile.TemporaryDirectory() as tmp:
        for fidelity in ("linear", "nonlinear"):
            config = SimConfig(duration=args.duration, fidelity=fidelity, faults=faults)
            t0 = time.perf_counter()
            sim = build_simulator(config, "zagi")
            setup = time.perf_counter() - t0
            enc = TelemetryEncoder(mav, sim.dt, home=sim.config.home)
            t0 = time.perf_counter()
            n = sum(len(enc.encode(out.frame)) for out in sim)
            core = time.perf_counter() - t0
            sim = build_simulator(config, "zagi")
            enc = TelemetryEncoder(mav, sim.dt, home=sim.config.home)
            opts = bridge.BridgeOptions(
                udp=None,
                speed=None,
                quiet=True,
                tlog=Path(tmp) / "a.tlog",
                truth=Path(tmp) / "a.jsonl",
            )
            t0 = time.perf_counter()
            bridge.run(sim, enc, opts)
            full = time.perf_counter() - t0
            print(
                f"{fidelity:9s} {args.duration:g} s simulated: setup {setup * 1e3:.0f} ms, "
                f"simulate+encode {core:.3f} s ({args.duration / core:.0f}x real time, "
                f"{n} messages), with tlog+truth {full:.3f} s "
                f"({(Path(tmp) / 'a.tlog').stat().st_size / 1e3:.0f} kB tlog)"
            )


if __name__ == "__main__":
    main()
