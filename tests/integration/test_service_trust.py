"""The service in-process on loopback, as an operator relies on it: a silent autopilot is
reported (and data back), the housekeeping tick runs the monitor, replies go only to the
autopilot's address."""

from __future__ import annotations

import asyncio
import hashlib
import itertools
import random
import socket
import statistics
from collections.abc import Callable

import pytest
from _replay_support import shared_sim_frames

from fdi_service.config import load_config
from fdi_service.evaluation.robustness import interleave, signed, spoof_frames
from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.signing import Signing
from fdi_service.mavlink.statustext import StatusTextAssembler
from fdi_service.service import Service
from tests._shared import shared_dialect

pytestmark = pytest.mark.network


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> list[bytes]:
    """The MAVLink frames of a 20 s fault-free simulator run (test_rerun_rrd's and
    test_log_faults' flight too: tests/_shared.py)."""
    return shared_sim_frames(tmp_path_factory, "ok", duration=20.0)


class Peer:
    """A UDP socket on 127.0.0.1 that collects what the service sends it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.received: list[bytes] = []

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    def drain(self) -> list[bytes]:
        while True:
            try:
                self.received.append(self.sock.recv(65536))
            except BlockingIOError:
                return self.received

    def close(self) -> None:
        self.sock.close()


def decoded(fdi, datagrams: list[bytes]) -> list:
    codec = Codec(fdi)
    return [m for d in datagrams for m in codec.feed(d)]


def texts(fdi, datagrams: list[bytes]) -> list[str]:
    assembler = StatusTextAssembler()
    out = []
    for msg in decoded(fdi, datagrams):
        if msg.get_type() == "STATUSTEXT":
            done = assembler.add(msg)
            if done is not None:
                out.append(done[1])
    return out


async def _start(config: dict, fdi) -> tuple[Service, asyncio.Event, asyncio.Task]:
    config["outputs"]["print_alerts"] = False
    service = Service(config, module=fdi)
    stop = asyncio.Event()
    task = asyncio.create_task(service.run(stop))
    await asyncio.wait_for(service.started.wait(), 5)
    return service, stop, task


async def _send(sock: socket.socket, frames: list[bytes], target: tuple, service: Service) -> None:
    for i, frame in enumerate(frames):
        sock.sendto(frame, target)
        if i % 20 == 19:  # let the service keep up (UDP drops what overflows the buffer)
            await asyncio.sleep(0.002)
    deadline = asyncio.get_running_loop().time() + 5
    while service.source.stats.reads < len(frames) and asyncio.get_running_loop().time() < deadline:
        await asyncio.sleep(0.01)


def test_a_silent_autopilot_is_reported_and_data_back_too(fdi, frames):
    async def scenario():
        gcs = Peer()
        config = load_config()
        config["link"].update(connect="udpin:127.0.0.1:0", out=[gcs.url], silence_alert_s=0.5)
        service, stop, task = await _start(config, fdi)
        autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = service.source.local_address
        try:
            await _send(autopilot, frames[:300], target, service)
            steps_when_silent = service.monitor.stats()["steps"]
            # silent for longer than silence_alert_s, and long enough for the housekeeping to
            # close a step by the clock (TICK_LAG_S = 1 s, then one dt: the last step with data
            # was handed on as it completed, so none is left open for the tick to close)
            await asyncio.sleep(1.5)
            during = decoded(fdi, gcs.drain())
            steps_after_silence = service.monitor.stats()["steps"]
            await _send(autopilot, frames[300:600], target, service)
            await asyncio.sleep(0.3)
        finally:
            stop.set()
            summary = await asyncio.wait_for(task, 10)
            autopilot.close()
        all_texts = texts(fdi, gcs.drain())
        gcs.close()
        return summary, all_texts, during, steps_when_silent, steps_after_silence

    summary, all_texts, during, before, after = asyncio.run(scenario())
    silent = [t for t in all_texts if "no data from the autopilot for 0.5 s" in t]
    back = [t for t in all_texts if "data back from the autopilot" in t]
    assert len(silent) == 1 and len(back) == 1
    assert all_texts.index(silent[0]) < all_texts.index(back[0])
    states = [m.state for m in during if m.get_type() == "FDI_STATUS"]
    assert fdi.FDI_STATE_NO_DATA in states
    assert summary["silences"] == 1
    assert after > before  # the housekeeping tick closed steps while nothing came


def test_replies_go_only_to_the_autopilots_address(fdi, frames):
    async def scenario():
        config = load_config()
        config["link"].update(connect="udpin:127.0.0.1:0")
        service, stop, task = await _start(config, fdi)
        target = service.source.local_address
        autopilot, stranger = Peer(), Peer()
        try:
            foreign = Codec(fdi, 77, 1)  # a valid frame, but not from our autopilot's ids
            hb = fdi.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
            for _ in range(20):
                stranger.sock.sendto(foreign.encode(hb), target)
                stranger.sock.sendto(b"\xfd\x09garbage-not-a-frame", target)
            await asyncio.sleep(1.2)  # a heartbeat would have gone out to any peer
            stranger_before = list(stranger.drain())
            await _send(autopilot.sock, frames[:200], target, service)
            await asyncio.sleep(1.2)
        finally:
            stop.set()
            summary = await asyncio.wait_for(task, 10)
        got_autopilot, got_stranger = autopilot.drain(), stranger.drain()
        autopilot.close()
        stranger.close()
        return summary, stranger_before, got_autopilot, got_stranger

    summary, stranger_before, got_autopilot, got_stranger = asyncio.run(scenario())
    assert stranger_before == [] and got_stranger == []
    types = {m.get_type() for m in decoded(fdi, got_autopilot)}
    assert "HEARTBEAT" in types
    assert summary["foreign_frames"] == 20


def test_housekeeping_rides_on_the_autopilots_data_and_its_timer_on_a_quiet_link(fdi, frames):
    """While the autopilot's frames come (every 30 ms) the housekeeping runs on their wake-ups
    only when something is due (a periodic message, the loss window's end), and its timer does
    not wake the loop; once they stop the timer ticks at TICK_S."""
    from fdi_service.service import TICK_S

    async def scenario():
        gcs = Peer()
        config = load_config()
        config["link"].update(connect="udpin:127.0.0.1:0", out=[gcs.url])
        config["outputs"]["print_alerts"] = False
        service = Service(config, module=fdi)
        calls: list[tuple[bool, float]] = []  # (by the data, service time) of each housekeeping
        housekeep = service._housekeep
        service._housekeep = lambda by_data=False: (
            calls.append((by_data, service.now())) or housekeep(by_data)
        )
        stop = asyncio.Event()
        task = asyncio.create_task(service.run(stop))
        await asyncio.wait_for(service.started.wait(), 5)
        autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for frame in frames[:60]:
                autopilot.sendto(frame, service.source.local_address)
                await asyncio.sleep(0.03)
            flowing = list(calls)
            await asyncio.sleep(0.6)
            quiet = calls[len(flowing) :]
        finally:
            stop.set()
            await asyncio.wait_for(task, 10)
            autopilot.close()
        heartbeats = [m for m in decoded(fdi, gcs.drain()) if m.get_type() == "HEARTBEAT"]
        gcs.close()
        return flowing, quiet, heartbeats

    flowing, quiet, heartbeats = asyncio.run(scenario())
    by_data = [t for data, t in flowing if data]
    assert 2 <= len(by_data) <= 15  # what was due in 1.8 s, not every frame's wake-up (60)
    assert len(flowing) - len(by_data) <= 3  # the first at start; a stall of the test may add one
    assert len(quiet) >= 3 and not any(data for data, _ in quiet)
    times = [t for _, t in quiet[1:]]
    ticks = [b - a for a, b in itertools.pairwise(times)]
    assert abs(statistics.median(ticks) - TICK_S) < 0.03  # once quiet, the timer at TICK_S
    assert len(heartbeats) >= 2  # the periodic messages still go (1 Hz)


# -- signing and spoofing (item 1) --------------------------------------------------------------
KEY = hashlib.sha256(b"correct horse battery staple").digest()


@pytest.fixture(scope="module")
def q_frames(tmp_path_factory) -> list[bytes]:
    """Frames of a 50 s run with a pitch-rate (q) sensor bias from 20 s to 40 s (the flight of
    test_replay_times and test_robustness_script too)."""
    return shared_sim_frames(tmp_path_factory, "q", "--fault", "bias:q:0.05@20-40", duration=50.0)


def _spoof(fdi, count: int, rng: random.Random) -> list[bytes]:
    """Unsigned ATTITUDE frames with the autopilot's ids, stamp 0 and random content."""
    mav = fdi.MAVLink(None, srcSystem=1, srcComponent=1)
    return [
        bytes(
            fdi.MAVLink_attitude_message(
                0 if i % 2 else rng.randrange(2**32),
                *(rng.uniform(-3, 3) for _ in range(6)),
            ).pack(mav)
        )
        for i in range(count)
    ]


async def _serve(
    fdi, config: dict, datagrams: list[bytes], watch: Callable | None = None
) -> tuple[dict, list[dict], list]:
    """Send ``datagrams`` to a service with a ground station on 127.0.0.1: its summary, its
    events and what the ground station received. ``watch(service, gcs)``: called once both
    are up, before the first datagram."""
    gcs = Peer()
    config["link"].update(connect="udpin:127.0.0.1:0", out=[gcs.url])
    service, stop, task = await _start(config, fdi)
    if watch is not None:
        watch(service, gcs)
    events: list[dict] = []

    class Events:
        def log(self, step):
            events.extend({"type": e.type, "channel": e.channel} for e in step.step.events)

        def close(self):
            pass

    service.sinks.append(Events())
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        await _send(autopilot, datagrams, service.source.local_address, service)
        await asyncio.sleep(0.3)
    finally:
        stop.set()
        summary = await asyncio.wait_for(task, 10)
        autopilot.close()
    received = gcs.drain()
    gcs.close()
    return summary, events, received


def test_with_required_signing_1000_spoofed_frames_change_nothing(fdi, q_frames, tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")  # a passphrase, as MAVProxy takes
    config = load_config()
    config["link"].update(signing_key=str(key_file), require_signing=True)
    stream = interleave(signed(fdi, q_frames, KEY), _spoof(fdi, 1000, random.Random(1)))
    summary, events, received = asyncio.run(_serve(fdi, config, stream))
    assert summary["refused"]["unsigned"] == 1000
    assert summary["monitor"]["restarts"] == 0
    isolated = [e["channel"] for e in events if e["type"] == "isolated"]
    assert isolated == ["q"]  # the fault found, and nothing else raised
    # what the monitor sends is signed with the same key, and checks out
    checker = fdi.MAVLink(None)
    Signing(KEY, require=True).apply(checker)
    checker.robust_parsing = True
    msgs = [m for d in received for m in (checker.parse_buffer(d) or [])]
    assert msgs and all(m.get_type() != "BAD_DATA" for m in msgs)
    assert checker.signing.goodsig_count == len(msgs)


def test_with_required_signing_a_wrong_key_is_refused(fdi, q_frames, tmp_path):
    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)  # 32 raw bytes
    config = load_config()
    config["link"].update(signing_key=str(key_file), require_signing=True)
    wrong = signed(fdi, q_frames[:500], hashlib.sha256(b"guess").digest())
    summary, events, _ = asyncio.run(_serve(fdi, config, wrong))
    assert summary["refused"]["bad_signature"] == 500
    assert summary["monitor"]["steps"] == 0 and events == []


def test_without_signing_150_stamp_zero_frames_cause_at_most_one_restart(fdi, q_frames):
    spoof = spoof_frames(fdi, 150, random.Random(0), stamp=0)  # all zero, stamp 0
    summary, events, _ = asyncio.run(_serve(fdi, load_config(), interleave(q_frames, spoof)))
    assert summary["monitor"]["restarts"] <= 1
    # all but those that came while the autopilot clock was still within 1 s of 0 or held at the end
    assert summary["refused"]["clock_jump"] >= 140
    isolated = [e["channel"] for e in events if e["type"] == "isolated"]
    assert isolated and isolated[0] == "q"


def test_a_steps_alert_has_left_before_its_periodic_messages_are_built(fdi, q_frames):
    """Whenever the service builds a step's periodic messages (FDI_STATUS among them), every
    alert sent so far, that step's included, has reached a peer on 127.0.0.1: an alert does
    not wait for telemetry. The alert latency is measured to it."""
    behind: list[list[str]] = []  # per periodic build: alerts sent but not yet received
    served = []

    def watch(service: Service, gcs: Peer) -> None:
        served.append(service)
        periodic = service.alerts.periodic

        def watched(now):
            arrived = texts(fdi, list(gcs.drain()))
            behind.append([a.text for a in service.alerts.sent_alerts if a.text not in arrived])
            return periodic(now)

        service.alerts.periodic = watched

    asyncio.run(_serve(fdi, load_config(), q_frames, watch))
    (service,) = served
    sent = [a.text for a in service.alerts.sent_alerts]
    assert any("fault detected" in t for t in sent) and any("sensor fault q" in t for t in sent)
    assert len(behind) > 400 and not any(behind)
    assert len(service.latencies_s) == len(sent)
    assert all(0 < latency < 1 for latency in service.latencies_s)
