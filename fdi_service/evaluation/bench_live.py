"""Live benchmark: the service on loopback fed by the simulator at its default message rates.

The service runs in this process on its own asyncio loop (so its CPU time is this process's
CPU time); the simulator runs as a separate ``sim-bridge`` process at real time. Figures:

- ``cpu_percent_one_core``: process CPU seconds / wall seconds over the simulator's run, in %.
- ``cpu_percent_after_warmup``: the same from WARMUP_S after the simulator started (the first
  HEARTBEAT's profile rebuilds the monitor, and the first steps load the rest of the code) to
  its end: what a daemon flying for hours costs.
- ``step_latency_ms``: per supervisor step, from the moment the datagram that completed the step
  is handed to the service (the protocol callback) until every message the step produced
  (STATUSTEXT, FDI_STATUS, ...) has been passed to the sockets. p50 / p99 / max over all steps.
- ``statustext_latency_ms``: for the steps that sent a STATUSTEXT (few per run: detections,
  isolations, clearings), with their count: from the same moment until the STATUSTEXT has been
  passed to the sockets (the service sends a step's alerts before it builds the step's
  periodic messages, FDI_STATUS among them).
- ``step_age_ms``: per step, from its time on the service's clock (when the first of its data
  arrived) to its handing on: about one step (100 ms) when a step waits for the next one's
  first frame, a fraction of a millisecond when it closes on its own last frame.
- ``bare_receiver_cpu_percent_after_warmup``: the peer, run right after in the same process:
  the same simulator stream into an asyncio loop that only drains the socket. The floor under
  any asyncio service's figure on this machine.
- ``few_calls_floor_cpu_percent_after_warmup``: the second peer, run after it: the bare
  receiver plus what a live path made of a few compiled calls a burst could not do without:
  one compiled pass over the burst's frames (framing and every frame's CRC, the fast log
  path's kernels), the supervisor's step once a step (``Supervisor.step`` on a nominal sample:
  its compiled steady step), FDI_STATUS encoded and sent at 2 Hz. No ingest, no alerts: a
  floor under any rewrite of the ingest that keeps the supervisor's shell.
- ``one_call_floor_cpu_percent_after_warmup``: the third peer, run after it: the bare receiver plus
  one compiled call a burst that frames and checks every frame and, once a step, runs the
  supervisor's steady kernel on its held arguments (``_frames_then_step``), with FDI_STATUS
  encoded once and sent at 2 Hz. No Python a step beyond that call: the floor under a live path
  rewritten whole into compiled code, which would still have to assemble the samples, decode
  them and build what it sends.
- ``one_call_with_shell_cpu_percent_after_warmup``: the fourth peer, run last: the third, with
  what the service's Python does a step whatever its ingest: the step's result built and handed
  to its ``AlertPolicy``, whose periodic messages (FDI_STATUS 2 Hz, the named values and the
  heartbeat 1 Hz) are encoded and sent by pymavlink as the service sends them.

Kernel queueing before the callback is not included. A benchmark, not a test: it prints figures.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.config import load_config, section_to_dataclass
from fdi_service.estimation.fused_step import steady_step
from fdi_service.ingest.tlog_scan import OK, frame_info, frame_status

# isort: off
import fdi_service.estimation.kernels  # noqa: F401 -- sets numba's cache dir before numba loads
from numba import njit

# isort: on

WARMUP_S = 10.0  # seconds of a live run left out of the after-warm-up CPU figure


def _percentiles(samples: Any) -> dict[str, float | int]:
    values = np.asarray(list(samples), dtype=float) * 1000.0
    if values.size == 0:
        return {"n": 0}
    p50, p99 = np.percentile(values, [50, 99])
    return {
        "n": int(values.size),
        "p50": round(float(p50), 3),
        "p99": round(float(p99), 3),
        "max": round(float(values.max()), 3),
    }


async def _run(duration_s: float, scenario: str, speed: float, seed: int) -> dict[str, Any]:
    from fdi_service.service import Service

    config = load_config()
    config["link"].update(connect="udpin:127.0.0.1:0", out=[], send_on_connect=True)
    config["outputs"]["print_alerts"] = False
    service = Service(config)
    stop = asyncio.Event()
    task = asyncio.create_task(service.run(stop))
    while getattr(service.source, "transport", None) is None:
        if task.done():
            return await task  # raises what went wrong
        await asyncio.sleep(0.01)
    port = service.source.local_address[1]
    try:
        cpu = await _fly(port, duration_s, scenario, speed, seed)
    except RuntimeError:
        stop.set()
        await task
        raise
    await asyncio.sleep(0.2)
    stop.set()
    summary = await task
    wall = cpu["wall_s"]
    floor = await _bare_receiver(duration_s, scenario, speed, seed)
    few_calls = await _few_calls_floor(duration_s, scenario, speed, seed)
    one_call = await _one_call_floor(duration_s, scenario, speed, seed)
    with_shell = await _one_call_floor(duration_s, scenario, speed, seed, shell=True)
    return {
        "scenario": scenario,
        "sim_duration_s": duration_s,
        "speed": speed,
        **cpu,
        "bare_receiver_cpu_percent_after_warmup": floor["cpu_percent_after_warmup"],
        "few_calls_floor_cpu_percent_after_warmup": few_calls["cpu_percent_after_warmup"],
        "one_call_floor_cpu_percent_after_warmup": one_call["cpu_percent_after_warmup"],
        "one_call_with_shell_cpu_percent_after_warmup": with_shell["cpu_percent_after_warmup"],
        "frames": summary["codec"]["frames"],
        "frames_per_s": round(summary["codec"]["frames"] / wall, 1),
        "steps": summary["monitor"]["steps"],
        "step_latency_ms": _percentiles(service.step_times_s),
        "statustext_latency_ms": _percentiles(service.latencies_s),
        "step_age_ms": _percentiles(service.step_ages_s),
        "alerts": [a.text for a in service.alerts.sent_alerts],
        "sent": summary["sent"]["sent"],
    }


async def _fly(port: int, duration_s: float, scenario: str, speed: float, seed: int) -> dict:
    """Run the simulator against 127.0.0.1:``port``: this process's CPU over its run, in %
    of one core, and from WARMUP_S after its start to its end."""
    sim_bin = Path(sys.executable).parent / "sim-bridge"
    cpu0, wall0 = time.process_time(), time.perf_counter()
    sim = await asyncio.create_subprocess_exec(
        str(sim_bin), "run", "--udp", f"127.0.0.1:{port}", "--scenario", scenario,
        "--duration", str(duration_s), "--speed", str(speed), "--seed", str(seed), "--quiet",
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    warm: list[tuple[float, float]] = []

    async def after_warmup() -> None:
        await asyncio.sleep(WARMUP_S)
        warm.append((time.process_time(), time.perf_counter()))

    marker = asyncio.create_task(after_warmup())
    try:
        _, err = await asyncio.wait_for(sim.communicate(), duration_s / speed + 60.0)
    finally:
        marker.cancel()
        if sim.returncode is None:
            sim.kill()
            await sim.wait()
    cpu1, wall1 = time.process_time(), time.perf_counter()
    if sim.returncode != 0:
        raise RuntimeError(f"sim-bridge failed ({sim.returncode}): {err.decode()[-500:]}")
    wall = wall1 - wall0
    return {
        "wall_s": round(wall, 2),
        "cpu_percent_one_core": round(100.0 * (cpu1 - cpu0) / wall, 2),
        "cpu_percent_after_warmup": (
            round(100.0 * (cpu1 - warm[0][0]) / (wall1 - warm[0][1]), 2) if warm else None
        ),
    }


async def _bare_receiver(duration_s: float, scenario: str, speed: float, seed: int) -> dict:
    """The peer: the same simulator stream into an asyncio loop that only drains the socket
    (no decoding, no monitor). What any asyncio service pays to receive these datagrams on
    this machine, measured in the same run."""

    def drain(sock: socket.socket) -> None:
        with contextlib.suppress(BlockingIOError, InterruptedError):
            while True:
                sock.recvfrom(65536)

    return await _peer(drain, duration_s, scenario, speed, seed)


async def _peer(
    readable: Callable[[socket.socket], None],
    duration_s: float,
    scenario: str,
    speed: float,
    seed: int,
) -> dict:
    """The simulator's stream into a socket of this loop, ``readable(sock)`` at each wake-up:
    this process's CPU over the flight (``_fly``)."""
    loop = asyncio.get_running_loop()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    loop.add_reader(sock.fileno(), readable, sock)
    try:
        return await _fly(sock.getsockname()[1], duration_s, scenario, speed, seed)
    finally:
        loop.remove_reader(sock.fileno())
        sock.close()


@njit(cache=True)
def _good_frames(buf: np.ndarray, crc_extra: np.ndarray) -> int:
    """Frames of ``buf`` (whole frames back to back, as the simulator's datagrams) whose CRC
    checks out: the framing and CRC work of a compiled ingest, in one call a burst."""
    pos, good, n = 0, 0, buf.shape[0]
    while pos < n:
        length, _ = frame_info(buf, pos, n)
        if length < 0 or pos + length > n:
            break
        good += frame_status(buf, pos, pos + length, crc_extra) == OK
        pos += length
    return good


@njit(cache=True)
def _frames_then_step(buf, crc_extra, step, runs, j, z, u, held) -> int:
    """``_good_frames(buf, crc_extra)``, then, when ``step``, the supervisor's steady kernel at
    step ``j`` on its held arguments (``step_kernels.steady_step``): what it flags (-1
    when a run is not in the steady case), or the good frames when not ``step``."""
    good = _good_frames(buf, crc_extra)
    if step:
        return steady_step(runs, True, j, z, u, held)
    return good


@dataclass
class _FloorParts:
    """What the compiled peers share: the dialect's CRC table, the ZAGI supervisor, a nominal
    sample, a codec and an FDI_STATUS message."""

    crc_extra: np.ndarray
    supervisor: Any
    noise: np.ndarray
    control: np.ndarray
    rng: np.random.Generator
    codec: Any
    status: Any

    @classmethod
    def make(cls, seed: int) -> _FloorParts:
        from fdi_service.estimation import Supervisor, SupervisorConfig
        from fdi_service.ingest.layouts import crc_extra_table, dialect_layouts
        from fdi_service.mavlink import dialect
        from fdi_service.mavlink.codec import Codec
        from fdi_service.model.airframe import load_model_airframe

        module = dialect.load()
        model = load_model_airframe("zagi").linear_model()
        config = SupervisorConfig.from_config(load_config()["supervisor"])
        status = module.MAVLink_fdi_status_message(
            0, 0, 0, 0, 0, 0, b"", *[float("nan")] * 7, [1.0] * 9, [1.0] * 9, 0, 0
        )
        return cls(
            crc_extra=crc_extra_table(dialect_layouts(module)),
            supervisor=Supervisor(model, config),
            noise=np.sqrt(np.diag(model.R)),
            control=np.zeros(model.n_inputs),
            rng=np.random.default_rng(seed),
            codec=Codec(module, 1, 191),
            status=status,
        )

    @property
    def dt(self) -> float:
        return self.supervisor.model.dt

    def measurement(self) -> np.ndarray:
        return self.rng.standard_normal(self.noise.size) * self.noise


def _drain(sock: socket.socket) -> tuple[bytes, Any]:
    """Every datagram waiting on ``sock``, joined, and the last one's sender."""
    data, peer = [], None
    with contextlib.suppress(BlockingIOError, InterruptedError):
        while True:
            datagram, peer = sock.recvfrom(65536)
            data.append(datagram)
    return b"".join(data), peer


async def _few_calls_floor(duration_s: float, scenario: str, speed: float, seed: int) -> dict:
    """The second peer (see the module's docstring), on the simulator's stream."""
    parts = _FloorParts.make(seed)
    crc_extra, codec = parts.crc_extra, parts.codec
    last = {"step": -math.inf, "status": -math.inf}
    _good_frames(np.frombuffer(codec.encode(parts.status), np.uint8), crc_extra)  # compiled

    def burst(sock: socket.socket) -> None:
        data, peer = _drain(sock)
        if not data:
            return
        _good_frames(np.frombuffer(data, np.uint8), crc_extra)
        now = time.monotonic()
        if now - last["step"] >= 0.8 * parts.dt:
            last["step"] = now
            parts.supervisor.step(parts.measurement(), parts.control)
        if now - last["status"] >= 0.5 and peer is not None:
            last["status"] = now
            sock.sendto(codec.encode(parts.status), peer)

    return await _peer(burst, duration_s, scenario, speed, seed)


async def _one_call_floor(
    duration_s: float, scenario: str, speed: float, seed: int, shell: bool = False
) -> dict:
    """The third peer (see the module's docstring): the measurements are drawn before the
    flight, and the step index is the only Python state a step. With ``shell`` (the fourth
    peer), each step's result is built (``compiled_step.steady_result``) and handed to the
    service's own ``AlertPolicy``, whose messages (FDI_STATUS 2 Hz, the named values and the
    heartbeat 1 Hz) are encoded and sent as the service does."""
    from fdi_service.estimation.compiled_step import steady_result
    from fdi_service.outputs.alerts import AlertPolicy, AlertsConfig

    parts = _FloorParts.make(seed)
    batch = parts.supervisor._batch
    for _ in range(batch.config.startup_holdoff_steps + 5):  # out of the start-up hold-off
        parts.supervisor.step(parts.measurement(), parts.control)
    held = batch.kernel_arguments.kept.held
    measurements = np.stack([parts.measurement() for _ in range(1000)])[:, None, :]
    control = parts.control.reshape(1, -1)
    status, codec = parts.codec.encode(parts.status), parts.codec
    outputs = section_to_dataclass(AlertsConfig, load_config()["outputs"], "outputs")
    policy = AlertPolicy(outputs, codec.module)
    crc_extra, runs = parts.crc_extra, batch.everyone
    last = {"step": -math.inf, "status": -math.inf, "j": batch.j}

    def call(data: bytes, step: bool) -> int:
        j = last["j"]
        z = measurements[j % len(measurements)]
        return _frames_then_step(np.frombuffer(data, np.uint8), crc_extra, step, runs, j, z,
                                 control, held)  # fmt: skip

    call(status, True)  # compiled, and one step taken
    last["j"] += 1

    def burst(sock: socket.socket) -> None:
        data, peer = _drain(sock)
        if not data:
            return
        now = time.monotonic()
        step = now - last["step"] >= 0.8 * parts.dt
        call(data, step)
        if step:
            last["step"], last["j"] = now, last["j"] + 1
        if peer is None:
            return
        if shell:
            if step:
                for msg in policy.on_step(steady_result(batch, last["j"] - 1), now):
                    sock.sendto(codec.encode(msg), peer)
        elif now - last["status"] >= 0.5:
            last["status"] = now
            sock.sendto(status, peer)

    return await _peer(burst, duration_s, scenario, speed, seed)


def bench_live(
    duration_s: float = 70.0, scenario: str = "paper_bias", speed: float = 1.0, seed: int = 0
) -> dict[str, Any]:
    """Run the simulator against the service on loopback and return the figures (see above)."""
    return asyncio.run(_run(duration_s, scenario, speed, seed))


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    parser = argparse.ArgumentParser(
        prog="python -m fdi_service.evaluation.bench_live",
        description="The service on loopback fed by the simulator at real time: CPU, latency "
        "and its peers' floors, as JSON.",
    )
    parser.add_argument("duration_s", nargs="?", type=float, default=70.0,
                        help="seconds of simulated flight (default 70)")  # fmt: skip
    args = parser.parse_args(argv)
    if not args.duration_s > 0:
        parser.error(f"duration_s must be positive, got {args.duration_s:g}")
    print(json.dumps(bench_live(args.duration_s), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
