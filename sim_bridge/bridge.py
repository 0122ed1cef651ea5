"""The imperative shell: runs a Simulator, sends its MAVLink over UDP, writes tlog and truth.

A plain loop (no asyncio): each model step is simulated, encoded, sent as one datagram per
message to the target, appended to the .tlog and the truth file; between steps the socket is
polled for what the service sends back (STATUSTEXT, FDI_STATUS), which is printed and checked
against ``--expect`` patterns. Pacing: ``speed`` x real time (1 = real time), or ``None`` for
as fast as possible (then the socket is polled without waiting).

.tlog format: for every frame sent, an 8-byte big-endian UNIX time in microseconds (the
simulated time: epoch + t_j, so a seed fixes the bytes) followed by the MAVLink frame, which is
what pymavlink's mavlogdump.py reads. Only what the simulator sends goes into its tlog.
"""

from __future__ import annotations

import errno
import json
import math
import re
import select
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from sim_bridge.simulator import Simulator
from sim_bridge.telemetry import TelemetryEncoder
from sim_bridge.tlog import TlogWriter


class BridgeError(RuntimeError):
    """A run that cannot start or continue (socket, file); the message says what to fix."""


@dataclass
class Expectation:
    """A pattern (case-insensitive regular expression) a received alert must match, optionally
    by a simulated time ``by_s``."""

    pattern: str
    by_s: float | None = None
    met_at: float | None = None
    text: str = ""

    @classmethod
    def parse(cls, spec: str) -> Expectation:
        pattern, by = spec, None
        head, sep, tail = spec.rpartition("@")
        if sep:
            try:
                by = float(tail)
                pattern = head
            except ValueError:
                pass
        if not pattern:
            raise ValueError(f"--expect {spec!r}: empty pattern (use PATTERN or PATTERN@SECONDS)")
        try:
            re.compile(pattern, re.IGNORECASE)
        except re.error as exc:
            raise ValueError(f"--expect {spec!r}: not a valid regular expression: {exc}") from None
        return cls(pattern, by)

    def check(self, line: str, sim_time: float) -> None:
        in_time = self.by_s is None or sim_time <= self.by_s + 1e-9
        if self.met_at is None and in_time and re.search(self.pattern, line, re.IGNORECASE):
            self.met_at, self.text = sim_time, line


@dataclass
class BridgeOptions:
    udp: tuple[str, int] | None = ("127.0.0.1", 14550)
    bind: tuple[str, int] = ("0.0.0.0", 0)
    tlog: Path | None = None
    truth: Path | None = None
    speed: float | None = 1.0  # None: as fast as possible
    expects: list[Expectation] = field(default_factory=list)
    expect_timeout: float = 5.0  # wall seconds to keep listening after the run for expectations
    quiet: bool = False


def parse_host_port(text: str, what: str = "--udp") -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"{what} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:14550")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"{what} {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"{what} {text!r}: port must be in 0..65535")
    return host, number


def open_socket(opts: BridgeOptions) -> tuple[socket.socket, tuple[str, int]] | None:
    """Resolve the target and bind the local socket; BridgeError with a clear reason."""
    if opts.udp is None:
        return None
    host, port = opts.udp
    if port == 0:
        raise BridgeError(f"--udp {host}:0: the target port must be 1..65535")
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise BridgeError(f"--udp {host}:{port}: cannot resolve host ({exc.strerror})") from None
    target = info[0][4][:2]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:  # connect() on UDP sends nothing but looks up the route: fail before the run
            probe.connect(target)
        except OSError as exc:
            raise BridgeError(f"--udp {host}:{port}: cannot send there ({exc.strerror})") from None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(opts.bind)
    except OSError as exc:
        sock.close()
        why = "address already in use" if exc.errno == errno.EADDRINUSE else exc.strerror
        raise BridgeError(f"--bind {opts.bind[0]}:{opts.bind[1]}: cannot bind ({why})") from None
    sock.setblocking(False)
    return sock, target


class Receiver:
    """Decodes what comes back on the socket; prints alerts and checks expectations."""

    def __init__(self, dialect: Any, opts: BridgeOptions, out: IO[str]):
        from fdi_service.mavlink.codec import Codec
        from fdi_service.mavlink.statustext import StatusTextAssembler

        self.codec = Codec(dialect, system_id=1, component_id=1)
        self.texts = StatusTextAssembler()
        self.opts, self.out, self.dialect = opts, out, dialect
        self.received = 0
        self._last_status: tuple | None = None

    def feed(self, data: bytes, sim_time: float) -> None:
        for msg in self.codec.feed(data):
            self.received += 1
            line = self._describe(msg)
            if line is None:
                continue
            if not self.opts.quiet and self._worth_printing(msg):
                print(f"[sim t={sim_time:8.2f} s] {line}", file=self.out, flush=True)
            for e in self.opts.expects:
                e.check(line, sim_time)

    def _worth_printing(self, msg: Any) -> bool:
        """FDI_STATUS comes every step: print it only when state, class or channel change."""
        if msg.get_type() != "FDI_STATUS":
            return True
        key = (msg.state, msg.fault_class, msg.channel)
        changed, self._last_status = key != self._last_status, key
        return changed

    def _describe(self, msg: Any) -> str | None:
        name = msg.get_type()
        if name == "STATUSTEXT":
            done = self.texts.add(msg)
            if done is None:
                return None
            severity, text = done
            return f"STATUSTEXT sev={severity} {text.rstrip(chr(0))}"
        if name == "FDI_STATUS":
            fields = msg.to_dict()
            keep = ("step", "state", "active_filter", "fault_class", "channel", "channel_name",
                    "nqi", "test_statistic", "test_threshold", "confidence")  # fmt: skip
            words = " ".join(f"{k}={self._enum(msg, k, fields.get(k))}" for k in keep)
            return "FDI_STATUS " + words
        return None

    def _enum(self, msg: Any, field: str, value: Any) -> str:
        """Enum fields by name without the enum prefix (FDI_CHANNEL_THETA -> theta)."""
        enum = getattr(msg, "fieldenums_by_name", {}).get(field)
        entry = self.dialect.enums.get(enum, {}).get(value) if enum else None
        if entry is None:
            return _short(value)
        return entry.name.removeprefix(enum + "_").lower()

    def pending(self) -> list[Expectation]:
        return [e for e in self.opts.expects if e.met_at is None]


def _short(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def _open_tlog(path: Path, epoch_s: float) -> TlogWriter:
    try:
        return TlogWriter(path.open("wb"), epoch_s)
    except OSError as exc:
        raise BridgeError(f"--tlog {path}: cannot write ({exc.strerror})") from None


class TruthWriter:
    def __init__(self, path: Path, header: dict[str, Any]):
        try:
            self.f = path.open("w", encoding="utf-8")
        except OSError as exc:
            raise BridgeError(f"--truth {path}: cannot write ({exc.strerror})") from None
        self.f.write(json.dumps({"header": header}, sort_keys=True) + "\n")

    def write(self, record: dict[str, Any]) -> None:
        self.f.write(json.dumps(record, sort_keys=True, allow_nan=False) + "\n")

    def close(self) -> None:
        self.f.close()


def run(
    sim: Simulator,
    encoder: TelemetryEncoder,
    opts: BridgeOptions,
    header: dict[str, Any] | None = None,
    out: IO[str] = sys.stdout,
) -> int:
    """Run the whole simulation; 0 on success, 3 if an expectation was not met."""
    opened = open_socket(opts)
    sock, target = opened if opened else (None, None)
    receiver = Receiver(encoder.dialect, opts, out)
    tlog = _open_tlog(opts.tlog, encoder.epoch_s) if opts.tlog else None
    truth = TruthWriter(opts.truth, header or {}) if opts.truth else None
    sent = 0
    t_sim = 0.0
    wall0 = time.monotonic()
    try:
        for output in sim:
            t_sim = output.frame.time_s
            for _, data in encoder.encode(output.frame):
                if tlog:
                    tlog.write(t_sim, data)
                if sock is not None:
                    _send(sock, data, target)
                sent += 1
            if truth:
                truth.write(output.truth)
            if sock is not None:
                deadline = None if opts.speed is None else wall0 + (t_sim + sim.dt) / opts.speed
                _poll(sock, receiver, t_sim, deadline)
            elif opts.speed is not None:
                time.sleep(max(0.0, wall0 + (t_sim + sim.dt) / opts.speed - time.monotonic()))
        if sock is not None and receiver.pending():
            end = time.monotonic() + opts.expect_timeout
            while receiver.pending() and time.monotonic() < end:
                _poll(sock, receiver, t_sim, min(end, time.monotonic() + 0.05))
    finally:
        for closer in (tlog, truth, sock):
            if closer is not None:
                closer.close()
    wall = time.monotonic() - wall0
    if not opts.quiet:
        print(
            f"sim-bridge: {sim.step_index} steps ({t_sim:.1f} s simulated) in {wall:.2f} s, "
            f"{sent} messages sent, {receiver.received} received",
            file=out,
        )
    missing = receiver.pending()
    for e in opts.expects:
        if e.met_at is not None and not opts.quiet:
            print(f"sim-bridge: expectation {e.pattern!r} met at t={e.met_at:.2f} s", file=out)
    for e in missing:
        by = f" by t={e.by_s:g} s" if e.by_s is not None else ""
        print(f"sim-bridge: expected alert {e.pattern!r} did not arrive{by}", file=sys.stderr)
    return 3 if missing else 0


def _send(sock: socket.socket, data: bytes, target: tuple[str, int]) -> None:
    try:
        sock.sendto(data, target)
    except BlockingIOError:
        pass  # the kernel buffer is full: drop, as a radio link would
    except ConnectionRefusedError:
        pass  # an ICMP "port unreachable" from an earlier datagram: nobody listens yet
    except OSError as exc:
        raise BridgeError(f"--udp {target[0]}:{target[1]}: cannot send ({exc.strerror})") from None


def _poll(sock: socket.socket, receiver: Receiver, t_sim: float, deadline: float | None) -> None:
    """Read what has arrived; wait until ``deadline`` (wall, monotonic) if one is given."""
    while True:
        timeout = 0.0 if deadline is None else max(0.0, deadline - time.monotonic())
        ready, _, _ = select.select([sock], [], [], timeout)
        if ready:
            try:
                data = sock.recv(65535)
            except (BlockingIOError, ConnectionRefusedError):
                data = b""
            if data:
                receiver.feed(data, t_sim)
            continue
        if deadline is None or time.monotonic() >= deadline:
            return
