"""`fdi-service run`: the onboard daemon on a live MAVLink link.

Configuration comes from the bundled defaults, then ``--config FILE``, then the flags; the
result is validated before any socket opens, so a bad value stops the start with the key, the
value and what is allowed (exit 2). SIGTERM and SIGINT stop it cleanly: the open step is
flushed, the Rerun recording and the report are closed, then the links.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
from typing import Any

from fdi_service.config import ConfigError, load_config
from fdi_service.links import LinkError
from fdi_service.outputs.paths import check_output_file


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="monitor a live MAVLink link and alert on sensor/actuator faults",
        description="Watch an autopilot's MAVLink streams, run the RAKF supervisor, and send "
        "STATUSTEXT alerts, FDI_STATUS and NAMED_VALUE_FLOAT telemetry and a heartbeat.",
    )
    p.add_argument(
        "--connect",
        metavar="URL",
        help="autopilot link: udpin:HOST:PORT or udp:HOST:PORT (listen, like pymavlink's "
        "--master), udpout:HOST:PORT (send), tcp:HOST:PORT, tcpin:HOST:PORT, /dev/ttyX,BAUD "
        "(default: [link] connect, udpin:127.0.0.1:14550)",
    )
    p.add_argument(
        "--out",
        action="append",
        default=None,
        metavar="URL",
        help="extra output link for alerts and telemetry; udp:HOST:PORT sends, as MAVProxy's "
        "--out (repeatable; replaces [link] out)",
    )
    p.add_argument("--config", metavar="FILE", help="TOML file overriding the defaults")
    p.add_argument(
        "--airframe",
        metavar="FILE|NAME",
        help="airframe to monitor (bundled name such as zagi or carbonz, or a file made by "
        "fdi-service identify); overrides [airframe] name",
    )
    p.add_argument(
        "--rerun",
        metavar="spawn|serve|save:PATH|connect[:URL]",
        help="log steps to Rerun: spawn a viewer, serve over gRPC (memory bounded by "
        "[rerun] server_memory_limit), save an .rrd file, or push to a running viewer",
    )
    p.add_argument("--report", metavar="PATH", help="write events and stats as JSON on exit")
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key: 32 bytes, or a passphrase (hashed with SHA-256 as "
        "MAVProxy's `signing setup` does); our frames are signed ([link] signing_key)",
    )
    p.add_argument(
        "--require-signing",
        action="store_true",
        help="drop (and count) unsigned or badly signed frames from the autopilot",
    )
    p.add_argument("--system-id", type=int, help="our MAVLink system id (default 1)")
    p.add_argument("--component-id", type=int, help="our component id (default 191)")
    p.add_argument("--status-rate", type=float, metavar="HZ", help="FDI_STATUS rate")
    p.add_argument(
        "--no-send-on-connect",
        action="store_true",
        help="send alerts only to --out links, not back on the autopilot link",
    )
    p.add_argument("--quiet", action="store_true", help="do not echo alerts on stdout")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--summary-json", action="store_true", help="print the exit summary as JSON")
    p.set_defaults(func=main)


def build_config(args: argparse.Namespace) -> dict[str, Any]:
    """Defaults < --config file < flags."""
    from fdi_service.config import with_airframe

    config = with_airframe(load_config(args.config), getattr(args, "airframe", None))
    link = config.setdefault("link", {})
    outputs = config.setdefault("outputs", {})
    if args.connect is not None:
        link["connect"] = args.connect
    if args.out is not None:
        link["out"] = list(args.out)
    if args.system_id is not None:
        link["system_id"] = args.system_id
    if args.component_id is not None:
        link["component_id"] = args.component_id
    if args.no_send_on_connect:
        link["send_on_connect"] = False
    if args.signing_key is not None:
        link["signing_key"] = args.signing_key
    if args.require_signing:
        link["require_signing"] = True
    if args.status_rate is not None:
        outputs["status_rate_hz"] = args.status_rate
    if args.quiet:
        outputs["print_alerts"] = False
    if args.rerun is not None:
        save = rerun_options(args.rerun).get("save")  # refuse a bad value before anything opens
        if save is not None:
            check_output_file(save, "--rerun save:")
    if args.report is not None:
        check_output_file(args.report, "--report")
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration", args.duration, "must be a positive number of seconds")
    return config


class _RerunSink:
    """Adapts RerunLogger (log_step/close) to the service's step sinks (log/close)."""

    def __init__(self, logger: Any) -> None:
        self.logger = logger
        self.log = logger.log_step
        self.close = logger.close


def rerun_options(option: str) -> dict[str, Any]:
    """--rerun value -> RerunLogger keyword arguments."""
    if option == "spawn":
        return {"spawn": True}
    if option == "serve":
        return {"serve": True}
    if option.startswith("save:") and option[5:]:
        return {"save": option[5:]}
    if option == "connect" or option.startswith("connect:"):
        return {"connect": option[8:]}  # empty: the [rerun] connect_url
    raise ConfigError("--rerun", option, "must be spawn, serve, save:PATH or connect[:URL]")


def rerun_sink(
    option: str, config: dict[str, Any], monitor: Any, provenance: Any = None
) -> _RerunSink:
    """A step sink for ``--rerun`` (fdi_service.outputs.rerun_log) fitting the monitor."""
    from fdi_service.outputs.rerun_factory import rerun_logger_for

    sinks = rerun_options(option)
    return _RerunSink(
        rerun_logger_for(monitor, config.get("rerun"), provenance=provenance, **sinks)
    )


async def serve(args: argparse.Namespace, config: dict[str, Any]) -> dict[str, Any]:
    from fdi_service.mavlink import dialect
    from fdi_service.provenance import for_config
    from fdi_service.service import EventReport, Service

    module = dialect.load()
    service = Service(config, module=module)
    provenance = for_config(config)
    if args.rerun:
        service.sinks.append(rerun_sink(args.rerun, config, service.monitor, provenance))
    if args.report:
        service.sinks.append(EventReport(args.report, service.summary, provenance))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    if args.duration:
        loop.call_later(args.duration, stop.set)
    task = asyncio.create_task(service.run(stop))
    started = asyncio.create_task(service.started.wait())
    await asyncio.wait([task, started], return_when=asyncio.FIRST_COMPLETED)
    started.cancel()
    if service.started.is_set():
        lc = service.link_config
        print(provenance.line(), flush=True)  # what made every alert and file of this run
        print(
            f"fdi-service: monitoring {lc.connect} as {lc.system_id}/{lc.component_id}"
            f"{' -> ' + ', '.join(lc.out) if lc.out else ''} (dialect {module.__file__})",
            flush=True,
        )
    return {**await task, "provenance": provenance.as_dict()}


def _print_summary(summary: dict[str, Any]) -> None:
    mon, codec, sent = summary["monitor"], summary["codec"], summary["sent"]["sent"]
    print(
        f"fdi-service: stopped after {summary['uptime_s']:.1f} s; "
        f"frames {codec['frames']} (bad CRC {codec['bad_crc']}, bad frames {codec['bad_frames']}, "
        f"unknown ids {codec['unknown_ids']}, junk bytes {codec['bad_bytes']}); "
        f"steps {mon.get('steps', 0)}, events {mon.get('events', {})}; "
        f"sent STATUSTEXT {sent['STATUSTEXT']}, FDI_STATUS {sent['FDI_STATUS']}, "
        f"HEARTBEAT {sent['HEARTBEAT']}; refused {summary['refused']}, foreign frames "
        f"{summary['foreign_frames']}, autopilot frames lost {summary['autopilot_frames_lost']}"
    )
    for problem in mon.get("airframe_problems") or []:  # as replay says them (an identified one)
        print(f"fdi-service: the stream does not fit the airframe: {problem}", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    from fdi_service.rehearsal import RehearsalError

    config = build_config(args)
    try:
        summary = asyncio.run(serve(args, config))
    except LinkError as exc:
        print(f"fdi-service: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except RehearsalError as exc:  # it would fail so at the first real fault: not in flight
        print(f"fdi-service: {exc}; not started", file=sys.stderr)
        return 1
    if args.summary_json:
        print(json.dumps(summary, default=str))
    else:
        _print_summary(summary)
    return 0
