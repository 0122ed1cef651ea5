"""The service in-process on loopback: a recorded simulator stream sent over real UDP, clean and
with corruption mixed in. Every good message must still be used; the bad ones are counted."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import random
import socket
from pathlib import Path

import pytest
from _replay_support import sim_frames

from fdi_service.config import load_config
from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.statustext import StatusTextAssembler
from fdi_service.service import EventReport, Service
from tests._shared import shared_dialect

pytestmark = pytest.mark.network


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> list[bytes]:
    """The MAVLink frames of a 70 s paper_bias simulator run (bias on theta from 30 s)."""
    folder = tmp_path_factory.mktemp("sim")
    return sim_frames(folder, "bias", "--scenario", "paper_bias", duration=70.0)


def _corrupt(frames: list[bytes], rng: random.Random) -> tuple[list[bytes], dict[str, int]]:
    """Insert damaged copies, junk and foreign frames between the good frames (kept intact)."""
    stream, counts = [], {"bad_crc": 0, "unknown": 0, "junk": 0}
    unknown = bytes([0xFD, 4, 0, 0, 0, 1, 1]) + (60050).to_bytes(3, "little") + b"abcd" + b"zz"
    for frame in frames:
        roll = rng.random()
        if roll < 0.03:
            bad = bytearray(frame)
            bad[12] ^= 0x55  # a payload byte: the CRC fails
            stream.append(bytes(bad))
            counts["bad_crc"] += 1
        elif roll < 0.05:
            stream.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))
            counts["junk"] += 1
        elif roll < 0.06:
            stream.append(unknown)
            counts["unknown"] += 1
        stream.append(frame)
    return stream, counts


async def _serve(fdi, datagrams: list[bytes], tmp_path: Path) -> tuple[dict, list, dict]:
    config = load_config()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    config["link"].update(
        connect="udpin:127.0.0.1:0", out=[f"udp:127.0.0.1:{gcs.getsockname()[1]}"]
    )
    config["outputs"]["print_alerts"] = False
    service = Service(config, module=fdi)
    report = EventReport(tmp_path / "report.json", service.summary)
    service.sinks.append(report)
    stop = asyncio.Event()
    task = asyncio.create_task(service.run(stop))
    while getattr(service.source, "transport", None) is None:
        await asyncio.sleep(0.01)
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = service.source.local_address
    received = []
    loop = asyncio.get_running_loop()
    for i, datagram in enumerate(datagrams):
        autopilot.sendto(datagram, target)
        if i % 10 == 9 or i == len(datagrams) - 1:
            # UDP drops what overflows the socket buffer: let the service catch up first
            deadline = loop.time() + 5
            while service.source.stats.reads <= i and loop.time() < deadline:
                await asyncio.sleep(0.0005)
            while True:
                try:
                    received.append(gcs.recv(65536))
                except BlockingIOError:
                    break
    await asyncio.sleep(0.3)
    stop.set()  # what SIGTERM does in `fdi-service run`
    summary = await asyncio.wait_for(task, 10)
    while True:
        try:
            received.append(await asyncio.wait_for(loop.sock_recv(gcs, 65536), 0.2))
        except TimeoutError:
            break
    autopilot.close()
    gcs.close()
    return summary, received, json.loads((tmp_path / "report.json").read_text())


def _alerts(fdi, datagrams: list[bytes]) -> list[tuple[int, str]]:
    codec, assembler = Codec(fdi), StatusTextAssembler()
    msgs = [m for d in datagrams for m in codec.feed(d)]
    return [t for t in (assembler.add(m) for m in msgs if m.get_type() == "STATUSTEXT") if t]


def test_corruption_is_counted_and_loses_no_good_message(fdi, frames, tmp_path):
    clean_summary, clean_out, clean_report = asyncio.run(_serve(fdi, frames, tmp_path))
    stream, injected = _corrupt(frames, random.Random(3))
    # junk and damaged frames sometimes share a datagram with the good frame after them
    datagrams = [b"".join(stream[i : i + 2]) for i in range(0, len(stream), 2)]
    dirty_summary, dirty_out, dirty_report = asyncio.run(_serve(fdi, datagrams, tmp_path))

    clean, dirty = clean_summary["codec"], dirty_summary["codec"]
    assert clean["frames"] == len(frames) and clean["bad_crc"] == 0
    assert dirty["frames"] == len(frames)  # every good frame decoded
    # junk can hold start markers of false frames, which fail their CRC too
    assert injected["bad_crc"] <= dirty["bad_crc"] <= injected["bad_crc"] + injected["junk"]
    assert dirty["unknown_ids"] == injected["unknown"]
    assert dirty["bad_bytes"] > 0
    assert dirty_summary["unknown_ids"] == {60050: injected["unknown"]}
    # the monitor used exactly the same messages and made the same decisions
    for key in ("messages_used", "steps", "rejected_steps"):
        assert dirty_summary["monitor"][key] == clean_summary["monitor"][key], key
    assert dirty_summary["monitor"]["bad_frames"] >= injected["bad_crc"]
    strip = [
        {k: e[k] for k in ("step", "type", "fault_class", "channel")}
        for e in clean_report["events"]
    ]
    assert [
        {k: e[k] for k in ("step", "type", "fault_class", "channel")}
        for e in dirty_report["events"]
    ] == strip
    assert [e["type"] for e in strip][:2] == ["detected", "isolated"]
    assert strip[1]["channel"] == "theta"
    # and the ground station got the same alerts both times
    assert _alerts(fdi, clean_out) == _alerts(fdi, dirty_out)
    assert any(text.startswith("FDI: sensor fault theta") for _, text in _alerts(fdi, clean_out))


async def _serve_serial(fdi, frames: list[bytes]) -> tuple[dict, list[str]]:
    """The service reading a pty as its autopilot serial port (raw, 921600 baud)."""
    master, slave = os.openpty()
    try:
        config = load_config()
        config["link"].update(connect=f"{os.ttyname(slave)},921600", out=[])
        config["outputs"]["print_alerts"] = False
        service = Service(config, module=fdi)
        stop = asyncio.Event()
        task = asyncio.create_task(service.run(stop))
        loop = asyncio.get_running_loop()
        while getattr(service.source, "fd", None) is None:
            await asyncio.sleep(0.01)
        os.set_blocking(master, False)
        sent = 0
        for i in range(0, len(frames), 20):
            chunk = b"".join(frames[i : i + 20])
            os.write(master, chunk)
            sent += len(chunk)
            deadline = loop.time() + 5
            while service.source.stats.bytes_in < sent and loop.time() < deadline:
                await asyncio.sleep(0.0005)
            with contextlib.suppress(BlockingIOError):
                os.read(master, 65536)  # what the service sends back on the serial link
        stop.set()
        summary = await asyncio.wait_for(task, 10)
        return summary, [a.text for a in service.alerts.sent_alerts]
    finally:
        os.close(master)
        os.close(slave)


def test_serial_autopilot_link_end_to_end(fdi, frames):
    first_40_s = frames[: len(frames) * 40 // 70]
    summary, alerts = asyncio.run(_serve_serial(fdi, first_40_s))
    assert summary["codec"]["frames"] == len(first_40_s)
    assert summary["codec"]["bad_crc"] == 0
    assert summary["monitor"]["steps"] >= 390
    assert any(a.startswith("FDI: sensor fault theta") for a in alerts), alerts
    link = summary["links"][next(iter(summary["links"]))]
    assert link["writes"] > 0  # heartbeat and alerts went out on the serial port too


class _FlakyMonitor:
    """Stands in for a monitor with a bug on one message type (the rest must still flow); the
    rest of the monitor contract (fdi_service.monitor_contract) does nothing."""

    channel_names = input_names = ()
    batch_route = False
    rehearsal = None
    plot_layout = None

    def __init__(self, module) -> None:
        self.seen = 0
        # every message of the dialect: each one the codec builds is fed and counted
        self.wanted_messages = frozenset(c.msgname for c in module.mavlink_map.values())

    def tick(self, time_s):
        return []

    def note_frames(self, frames=0, bad_frames=0):
        pass

    def close_steps_early(self):
        pass

    def feed(self, msg, time_s):
        if msg.get_type() == "ATTITUDE":
            raise ValueError("boom")
        self.seen += 1
        return []

    def flush(self):
        return []

    def unfit(self):
        return ()

    def stats(self):
        return {"seen": self.seen}


def test_a_message_the_monitor_raises_on_is_dropped_and_counted(fdi, frames):
    config = load_config()
    config["link"].update(connect="udpin:127.0.0.1:0")
    config["outputs"]["print_alerts"] = False
    monitor = _FlakyMonitor(fdi)
    service = Service(config, monitor=monitor, module=fdi)
    service._from_autopilot(b"".join(frames[:200]))
    attitude = sum(1 for m in Codec(fdi).feed(b"".join(frames[:200])) if m.get_type() == "ATTITUDE")
    assert attitude > 0
    assert service.internal_errors == attitude
    assert monitor.seen == 200 - attitude
    assert service.summary()["errors"][0] == "ATTITUDE: ValueError: boom"
