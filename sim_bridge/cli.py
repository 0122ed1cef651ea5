"""`sim-bridge` command line: `sim-bridge run ...` (the ZAGI SITL simulator over MAVLink/UDP).

Every input is validated before anything runs: a bad fault spec, scenario, rate, address or
option ends with exit code 2 and a message naming what was wrong. A run that fails on the
socket or a file exits 1; a run whose --expect alerts did not arrive exits 3.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fdi_service.provenance import package_version

if TYPE_CHECKING:
    from sim_bridge.bridge import BridgeOptions
    from sim_bridge.envelope import EnvelopeSpec
    from sim_bridge.faults import Scenario
    from sim_bridge.simulator import SimConfig

# The simulator, its plant and the telemetry are imported by the functions that use them, so
# that `sim-bridge --version` prints at once.

DEFAULT_DURATION = 100.0


class UsageError(ValueError):
    pass


def add_run_parser(subparsers: Any) -> None:
    from sim_bridge.envelope import EnvelopeSpec
    from sim_bridge.faults import bundled_scenarios
    from sim_bridge.simulator import FAULT_SITES

    p = subparsers.add_parser(
        "run",
        help="fly the simulated ZAGI and send MAVLink 2 over UDP",
        description="Simulate the ZAGI flying wing (linear or 6-DOF) with faults, sending "
        "ArduPlane-like MAVLink 2 telemetry over UDP; optionally write a .tlog and ground truth.",
    )
    p.add_argument(
        "--scenario",
        metavar="FILE|NAME",
        help=f"scenario TOML file or bundled name ({', '.join(bundled_scenarios())})",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND:TARGET:MAG@START-END",
        help="add a fault, e.g. bias:theta:2@30-60 (repeatable)",
    )
    p.add_argument(
        "--udp",
        default="127.0.0.1:14550",
        metavar="HOST:PORT",
        help="where to send (default 127.0.0.1:14550); 'off' to send nothing",
    )
    p.add_argument(
        "--bind",
        default="0.0.0.0:0",
        metavar="HOST:PORT",
        help="local address to send from and receive on (default any, ephemeral)",
    )
    p.add_argument("--tlog", type=Path, metavar="PATH", help="write what is sent as a .tlog")
    p.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="sign every frame (MAVLink 2): 32-byte key file or a passphrase, as fdi-service",
    )
    p.add_argument("--truth", type=Path, metavar="PATH", help="write ground truth (JSON lines)")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help=f"simulated seconds (default: the scenario's, else {DEFAULT_DURATION:g})",
    )
    pace = p.add_mutually_exclusive_group()
    pace.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="time scale, 1 = real time (default), 10 = ten times faster",
    )
    pace.add_argument("--fast", action="store_true", help="as fast as possible (for logs)")
    p.add_argument("--seed", type=int, help="random seed (default: the scenario's, else 0)")
    p.add_argument(
        "--fidelity",
        choices=("linear", "nonlinear"),
        help="plant: the paper's linear model (default) or the 6-DOF model",
    )
    p.add_argument("--airframe", default="zagi", help="bundled airframe name or TOML path")
    p.add_argument(
        "--rate",
        action="append",
        default=[],
        metavar="MESSAGE=HZ",
        help="message rate, e.g. ATTITUDE=5 (0 = off); rates are 1/(k*dt)",
    )
    p.add_argument(
        "--allow-overlapping-faults",
        action="store_true",
        help="inject faults whose windows overlap (the monitor isolates one fault at a time)",
    )
    p.add_argument("--no-excitation", action="store_true", help="no doublets/3-2-1-1/sweeps")
    p.add_argument(
        "--excitation",
        choices=("manoeuvres", "envelope"),
        default="manoeuvres",
        help="manoeuvres: doublets/3-2-1-1/sweeps about trim (default); envelope: a seeded "
        "schedule of airspeeds, turns and climbs in Dryden turbulence (--fidelity nonlinear)",
    )
    p.add_argument(
        "--turbulence",
        type=float,
        metavar="SIGMA_W",
        help="Dryden vertical gust intensity in m/s with --excitation envelope (default "
        f"{EnvelopeSpec().turbulence_sigma_w:g}; 0 = calm)",
    )
    p.add_argument(
        "--fault-site",
        choices=FAULT_SITES,
        default="actuator",
        help="actuator: faults act after the servo output, which shows the command (default); "
        "autopilot: inside the autopilot as in the ALFA flights, the output shows the failure",
    )
    p.add_argument(
        "--redundant-units",
        action="store_true",
        help="also stream the redundant units an ArduPlane sends (RAW_IMU and SCALED_IMU2, "
        "SCALED_PRESSURE, GPS_RAW_INT, AHRS2, WIND); sensor faults hit the primary unit only",
    )
    p.add_argument("--no-process-noise", action="store_true", help="switch process noise off")
    p.add_argument("--no-sensor-noise", action="store_true", help="switch sensor noise off")
    p.add_argument(
        "--expect",
        action="append",
        default=[],
        metavar="REGEX[@S]",
        help="exit 3 unless a received STATUSTEXT/FDI_STATUS line matches REGEX "
        "(by simulated time S if given); repeatable",
    )
    p.add_argument(
        "--expect-timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="wall seconds to keep listening after the run for --expect (default 5)",
    )
    p.add_argument("--quiet", action="store_true", help="print only errors")
    p.set_defaults(func=run_command)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sim-bridge", description="ZAGI software-in-the-loop simulator speaking MAVLink 2."
    )
    parser.add_argument("--version", action="version", version=f"sim-bridge {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_run_parser(sub)
    lister = sub.add_parser("list", help="list bundled scenarios, fault kinds and targets")
    lister.set_defaults(func=list_command)
    from sim_bridge import fleet

    fleet.add_parser(sub)
    return parser


def list_command(args: argparse.Namespace) -> int:
    from sim_bridge import faults
    from sim_bridge.faults import bundled_scenarios, load_scenario

    print("bundled scenarios:")
    for name in bundled_scenarios():
        scenario = load_scenario(name)
        specs = ", ".join(f.spec for f in scenario.faults) or "no faults"
        print(f"  {name:16s} {specs}  ({scenario.description})")
    print(f"sensor fault kinds:   {', '.join(faults.SENSOR_KINDS)}")
    print(f"sensor targets:       {', '.join(faults.SENSOR_TARGETS)}")
    print(f"actuator fault kinds: {', '.join(faults.ACTUATOR_KINDS)}")
    print(f"actuator targets:     {', '.join(faults.ACTUATOR_TARGETS)}")
    print("fault spec: KIND:TARGET[:MAGNITUDE]@START-END, e.g. bias:theta:2@30-60")
    return 0


def _rates(items: Sequence[str], redundant: bool = False) -> dict[str, float]:
    from sim_bridge.telemetry import DEFAULT_RATES, REDUNDANT_RATES

    rates = {**DEFAULT_RATES, **(REDUNDANT_RATES if redundant else {})}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise UsageError(f"--rate {item!r}: expected MESSAGE=HZ, e.g. ATTITUDE=5")
        try:
            rates[name.strip().upper()] = float(value)
        except ValueError:
            raise UsageError(f"--rate {item!r}: {value!r} is not a number of Hz") from None
        if name.strip().upper() in REDUNDANT_RATES and not redundant and float(value) > 0:
            raise UsageError(
                f"--rate {item!r}: the redundant units' messages need --redundant-units"
            )
    return rates


def _scenario(args: argparse.Namespace) -> Scenario:
    from sim_bridge.faults import Scenario, load_scenario, parse_fault

    scenario = load_scenario(args.scenario) if args.scenario else Scenario(name="command-line")
    extra = tuple(parse_fault(text) for text in args.fault)
    faults = scenario.faults + extra
    overlap = overlapping_faults(faults)
    if overlap and not args.allow_overlapping_faults:
        a, b = overlap
        raise UsageError(
            f"faults {a.spec} and {b.spec} overlap in time: the monitor isolates one fault at a "
            "time, so give windows that do not overlap (or --allow-overlapping-faults to study "
            "the simulator alone)"
        )
    return replace(scenario, faults=faults)


def overlapping_faults(faults: Sequence[Any]) -> tuple[Any, Any] | None:
    """The first pair of faults whose [start, end) windows overlap, if any."""
    ordered = sorted(faults, key=lambda f: f.start)
    for a, b in itertools.pairwise(ordered):
        if b.start < a.end:
            return a, b
    return None


def _config(args: argparse.Namespace, scenario: Scenario) -> SimConfig:
    from sim_bridge.simulator import SimConfig

    duration = args.duration if args.duration is not None else scenario.duration
    duration = DEFAULT_DURATION if duration is None else duration
    if not (math.isfinite(duration) and duration > 0):
        raise UsageError(f"--duration {duration!r}: must be a number of seconds > 0")
    if not args.fast and not (math.isfinite(args.speed) and args.speed > 0):
        raise UsageError(f"--speed {args.speed!r}: must be > 0 (or use --fast)")
    seed = args.seed if args.seed is not None else (scenario.seed or 0)
    if seed < 0:
        raise UsageError(f"--seed {seed}: must be >= 0")
    return SimConfig(
        duration=duration,
        seed=seed,
        fidelity=args.fidelity or scenario.fidelity or "linear",
        faults=scenario.faults,
        excitation=not args.no_excitation,
        process_noise=not args.no_process_noise,
        measurement_noise=not args.no_sensor_noise,
        envelope=_envelope(args),
        fault_site=args.fault_site,
        redundant_units=args.redundant_units,
    )


def _envelope(args: argparse.Namespace) -> EnvelopeSpec | None:
    from sim_bridge.envelope import EnvelopeSpec

    if args.excitation != "envelope":
        if args.turbulence is not None:
            raise UsageError("--turbulence is for --excitation envelope")
        return None
    if args.turbulence is None:
        return EnvelopeSpec()
    if not (math.isfinite(args.turbulence) and args.turbulence >= 0):
        raise UsageError(f"--turbulence {args.turbulence!r}: must be a number of m/s >= 0")
    return EnvelopeSpec(turbulence_sigma_w=args.turbulence)


def _options(args: argparse.Namespace) -> BridgeOptions:
    from sim_bridge import bridge

    udp = None if args.udp.strip().lower() == "off" else bridge.parse_host_port(args.udp)
    if args.expect and udp is None:
        raise UsageError("--expect needs a socket: it cannot be used with --udp off")
    if args.expect_timeout < 0:
        raise UsageError("--expect-timeout must be >= 0")
    return bridge.BridgeOptions(
        udp=udp,
        bind=bridge.parse_host_port(args.bind, "--bind"),
        tlog=args.tlog,
        truth=args.truth,
        speed=None if args.fast else args.speed,
        expects=[bridge.Expectation.parse(e) for e in args.expect],
        expect_timeout=args.expect_timeout,
        quiet=args.quiet,
    )


def run_command(args: argparse.Namespace) -> int:
    from fdi_service.config import ConfigError
    from fdi_service.mavlink.signing import Signing, load_key
    from sim_bridge import bridge
    from sim_bridge.build import build_simulator, load_dialect
    from sim_bridge.faults import FaultSpecError
    from sim_bridge.telemetry import TelemetryEncoder, TelemetryError, servo_function_parameters

    try:
        scenario = _scenario(args)
        config = _config(args, scenario)
        opts = _options(args)
        rates = _rates(args.rate, args.redundant_units)
        sim = build_simulator(config, args.airframe)
        encoder = TelemetryEncoder(
            load_dialect(), sim.dt, rates, home=sim.config.home,
            parameters=servo_function_parameters(sim.mapping),
        )  # fmt: skip
        if args.signing_key is not None:
            Signing(load_key(args.signing_key)).apply(encoder.mav)  # like an autopilot set up
    except (FaultSpecError, UsageError, TelemetryError, ConfigError, ValueError) as exc:
        print(f"sim-bridge: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sim-bridge: airframe {args.airframe!r}: cannot read ({exc})", file=sys.stderr)
        return 2
    header = {
        "scenario": scenario.name,
        "seed": config.seed,
        "fidelity": config.fidelity,
        "duration_s": config.duration,
        "dt": sim.dt,
        "airframe": args.airframe,
        "faults": [f.to_dict() for f in config.faults],
        "fault_site": config.fault_site,
        "excitation": args.excitation if config.excitation else "none",
        "state_names": list(sim.model.state_names),
        "rates_hz": {k: v for k, v in rates.items() if v},
        "trim": {k: getattr(sim.trim, k) for k in (
            "airspeed", "alpha", "theta", "elevator", "throttle", "aileron", "rudder", "altitude")},
    }  # fmt: skip
    if config.redundant_units:
        header["redundant_units"] = True
    if not args.quiet:
        faults = ", ".join(f.spec for f in config.faults) or "none"
        where = "off" if opts.udp is None else f"{opts.udp[0]}:{opts.udp[1]}"
        print(f"sim-bridge: {config.fidelity} ZAGI, {config.duration:g} s, seed {config.seed}, "
              f"faults: {faults}; UDP {where}", flush=True)  # fmt: skip
    try:
        return bridge.run(sim, encoder, opts, header)
    except (bridge.BridgeError, FloatingPointError) as exc:
        print(f"sim-bridge: {exc}", file=sys.stderr)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--version"]:  # at once, without the parsers (which load the simulator)
        print(f"sim-bridge {package_version()}")
        return 0
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
