"""asyncio links over real sockets on 127.0.0.1 (and a pty standing in for a serial port)."""

from __future__ import annotations

import asyncio
import os
import socket

import pytest

from fdi_service.links import LinkError, LinkUrlError, make_link, parse_link_url
from fdi_service.mavlink.codec import Codec
from tests._shared import shared_dialect

pytestmark = pytest.mark.network
TIMEOUT = 5.0


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


def _heartbeat(fdi, codec: Codec) -> bytes:
    return codec.encode(fdi.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3))


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, TIMEOUT))


class Collector:
    """on_data callback that decodes with a codec and wakes a waiter per message."""

    def __init__(self, fdi) -> None:
        self.codec = Codec(fdi)
        self.msgs: list = []
        self.event = asyncio.Event()

    def __call__(self, data: bytes) -> None:
        self.msgs += self.codec.feed(data)
        self.event.set()

    async def wait(self, count: int) -> list:
        while len(self.msgs) < count:
            self.event.clear()
            await self.event.wait()
        return self.msgs


@pytest.mark.parametrize(
    ("url", "kind", "address"),
    [
        ("udpin:0.0.0.0:14550", "udpin", ("0.0.0.0", 14550)),
        ("udpin::14550", "udpin", ("127.0.0.1", 14550)),  # no host: local only
        ("udp:127.0.0.1:14551", "udpin", ("127.0.0.1", 14551)),  # pymavlink's --master udp:
        ("udpout:10.0.0.2:14550", "udpout", ("10.0.0.2", 14550)),
        ("udp:0.0.0.0:14550", "udpin", ("0.0.0.0", 14550)),
        ("tcp:127.0.0.1:5760", "tcp", ("127.0.0.1", 5760)),
        ("tcpin:0.0.0.0:5760", "tcpin", ("0.0.0.0", 5760)),
        ("udpin:[::1]:14550", "udpin", ("::1", 14550)),
    ],
)
def test_network_urls(url, kind, address):
    spec = parse_link_url(url)
    assert (spec.kind, spec.address) == (kind, address)


def test_udp_sends_as_an_output_like_mavproxys_out():
    spec = parse_link_url("udp:192.168.1.10:14550", "out")
    assert (spec.kind, spec.address) == ("udpout", ("192.168.1.10", 14550))
    with pytest.raises(LinkUrlError, match="wildcard"):
        parse_link_url("udp:0.0.0.0:14550", "out")


def test_serial_urls():
    assert parse_link_url("/dev/ttyAMA0,921600").device == "/dev/ttyAMA0"
    assert parse_link_url("/dev/ttyAMA0,921600").baud == 921600
    assert parse_link_url("serial:/dev/ttyUSB0:115200").baud == 115200
    assert parse_link_url("/dev/ttyS1").baud == 57600


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("udpin:0.0.0.0", "missing :PORT"),
        ("udp:127.0.0.1:port", "not a number"),
        ("udp:127.0.0.1:70000", "not in 1..65535"),
        ("udpout:0.0.0.0:14550", "wildcard"),
        ("tcp:127.0.0.1:0", "port 0 only"),
        ("http:example.org:80", "unknown scheme"),
        ("/dev/ttyS0,fast", "baud rate 'fast'"),
        ("serial:ttyS0:57600", "absolute path"),
        ("", "empty"),
    ],
)
def test_bad_urls_name_the_problem_and_the_forms(url, why):
    with pytest.raises(LinkUrlError, match=why) as info:
        parse_link_url(url)
    assert "allowed forms" in str(info.value)


def test_udpin_receives_and_answers_the_sender(fdi):
    async def scenario():
        got = Collector(fdi)
        link = make_link("udpin:127.0.0.1:0", got)
        await link.start()
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.setblocking(False)
        try:
            sender = Codec(fdi, 1, 1)
            for _ in range(3):
                peer.sendto(_heartbeat(fdi, sender), link.local_address)
            msgs = await got.wait(3)
            assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 3
            link.send(_heartbeat(fdi, Codec(fdi, 1, 191)))
            loop = asyncio.get_running_loop()
            data = await loop.sock_recv(peer, 2048)
            (reply,) = Codec(fdi).feed(data)
            assert reply.get_srcComponent() == 191
            assert link.stats.reads == 3 and link.stats.writes == 1
        finally:
            peer.close()
            await link.close()

    run(scenario())


def test_udpin_without_peer_counts_the_drop(fdi):
    async def scenario():
        link = make_link("udpin:127.0.0.1:0")
        await link.start()
        link.send(b"\xfd")
        await link.close()
        return link.stats

    stats = run(scenario())
    assert stats.dropped_out == 1 and stats.writes == 0


def test_udpout_sends_and_receives_replies_and_survives_no_listener(fdi):
    async def scenario():
        server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        server.bind(("127.0.0.1", 0))
        server.setblocking(False)
        port = server.getsockname()[1]
        got = Collector(fdi)
        link = make_link(f"udpout:127.0.0.1:{port}", got)
        await link.start()
        loop = asyncio.get_running_loop()
        try:
            link.send(_heartbeat(fdi, Codec(fdi, 1, 191)))
            data, addr = await loop.sock_recvfrom(server, 2048)
            assert Codec(fdi).feed(data)[0].get_type() == "HEARTBEAT"
            server.sendto(_heartbeat(fdi, Codec(fdi, 1, 1)), addr)
            assert (await got.wait(1))[0].get_srcComponent() == 1
        finally:
            server.close()
        # nobody listens any more: sends still "go", ICMP errors are counted, nothing raises
        for _ in range(5):
            link.send(b"x")
            await asyncio.sleep(0.01)
        await link.close()
        return link.stats

    stats = run(scenario())
    assert stats.writes == 6


def test_port_in_use_is_a_clear_error():
    async def scenario():
        first = make_link("udpin:127.0.0.1:0")
        await first.start()
        port = first.local_address[1]
        try:
            with pytest.raises(LinkError, match=f"cannot listen on udpin:127.0.0.1:{port}"):
                await make_link(f"udpin:127.0.0.1:{port}").start()
        finally:
            await first.close()

    run(scenario())


def test_tcp_client_exchanges_and_reconnects(fdi):
    async def scenario():
        received = asyncio.Queue()
        writers = []

        async def handle(reader, writer):
            writers.append(writer)
            writer.write(_heartbeat(fdi, Codec(fdi, 1, 1)))
            await writer.drain()
            received.put_nowait(await reader.read(2048))

        server = await asyncio.start_server(handle, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        got = Collector(fdi)
        link = make_link(f"tcp:127.0.0.1:{port}", got)
        await link.start()
        try:
            await got.wait(1)
            await link.connected.wait()
            link.send(_heartbeat(fdi, Codec(fdi, 1, 191)))
            data = await received.get()
            assert Codec(fdi).feed(data)[0].get_srcComponent() == 191
            writers[0].close()  # the server drops us: the link must come back by itself
            await got.wait(2)
            assert link.stats.connects == 2
        finally:
            await link.close()
            server.close()
            await server.wait_closed()

    run(scenario())


def test_tcp_client_with_no_server_keeps_trying_and_drops_sends():
    async def scenario():
        probe = socket.socket()
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()  # nothing listens on port now
        link = make_link(f"tcp:127.0.0.1:{port}")
        await link.start()
        await asyncio.sleep(0.5)
        link.send(b"abc")
        await link.close()
        return link.stats

    stats = run(scenario())
    assert stats.errors >= 2 and stats.dropped_out == 1 and stats.connects == 0


def test_tcpin_accepts_a_client(fdi):
    async def scenario():
        got = Collector(fdi)
        link = make_link("tcpin:127.0.0.1:0", got)
        await link.start()
        reader, writer = await asyncio.open_connection(*link.local_address)
        try:
            writer.write(_heartbeat(fdi, Codec(fdi, 1, 1)))
            await got.wait(1)
            link.send(_heartbeat(fdi, Codec(fdi, 1, 191)))
            data = await reader.read(2048)
            assert Codec(fdi).feed(data)[0].get_srcComponent() == 191
        finally:
            writer.close()
            await link.close()

    run(scenario())


def test_serial_link_on_a_pty(fdi):
    async def scenario():
        master, slave = os.openpty()
        name = os.ttyname(slave)
        got = Collector(fdi)
        link = make_link(f"{name},921600", got)
        await link.start()
        loop = asyncio.get_running_loop()
        try:
            os.write(master, b"\x00junk" + _heartbeat(fdi, Codec(fdi, 1, 1)))
            assert (await got.wait(1))[0].get_type() == "HEARTBEAT"
            frame = _heartbeat(fdi, Codec(fdi, 1, 191))
            link.send(frame)
            data = b""
            while len(data) < len(frame):
                await asyncio.sleep(0.01)
                data += await loop.run_in_executor(None, os.read, master, 2048)
            assert Codec(fdi).feed(data)[0].get_srcComponent() == 191
        finally:
            await link.close()
            os.close(master)
            os.close(slave)

    run(scenario())


def test_a_serial_device_that_goes_away_is_opened_again_by_its_name(fdi, tmp_path, capfd):
    """A USB adapter unplugged mid-flight and back (here a pty behind the device's name, its
    other end closed, then a new pty at that name): the link reads again from the new one, and
    says it lost and reopened the device. Before, the link stayed deaf while the daemon ran."""

    async def scenario():
        name = tmp_path / "ttyACM0"  # the name the daemon was given
        first_master, first_slave = os.openpty()
        name.symlink_to(os.ttyname(first_slave))
        got = Collector(fdi)
        link = make_link(f"{name},57600", got)
        await link.start()
        try:
            os.write(first_master, _heartbeat(fdi, Codec(fdi, 1, 1)))
            assert len(await asyncio.wait_for(got.wait(1), 5)) == 1
            os.close(first_master)  # unplugged: the link's reads fail (EIO)
            await asyncio.sleep(0.3)
            assert link.fd is None and link.stats.errors >= 1
            master, slave = os.openpty()  # plugged in again, under the same name
            name.unlink()
            name.symlink_to(os.ttyname(slave))
            for _ in range(100):  # the backoff starts at 0.2 s
                if link.fd is not None:
                    break
                await asyncio.sleep(0.05)
            assert link.fd is not None and link.stats.connects == 1
            os.write(master, _heartbeat(fdi, Codec(fdi, 1, 1)))
            assert len(await asyncio.wait_for(got.wait(2), 5)) == 2  # through the new device
        finally:
            await link.close()
            for fd in (first_slave, master, slave):
                os.close(fd)

    run(scenario())
    err = capfd.readouterr().err
    assert "opening it again" in err and "open again" in err


def test_serial_errors_are_clear():
    async def scenario():
        with pytest.raises(LinkError, match="cannot open /dev/nonexistent-tty"):
            await make_link("/dev/nonexistent-tty,57600").start()
        with pytest.raises(LinkError, match="baud rate 12345 not supported"):
            await make_link("/dev/null,12345").start()

    run(scenario())
