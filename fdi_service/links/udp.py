"""UDP links: ``udpin`` listens (replies go to recent senders), ``udpout`` sends to one peer."""

from __future__ import annotations

import asyncio
import socket
import time
from collections import OrderedDict
from collections.abc import Callable

from fdi_service.links.base import Link, LinkError, OnData
from fdi_service.links.urls import LinkSpec

PEER_TIMEOUT_S = 30.0  # a udpin peer silent this long no longer gets our messages
MAX_PEERS = 8  # a flood from many source ports cannot grow the table (oldest peer goes)
RECEIVE_BUFFER = 4 * 1024 * 1024  # bytes: a burst waits in the kernel instead of being lost
READ_BATCH = 256  # datagrams read per wake-up of the event loop


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, link: _UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.link._datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # e.g. ECONNREFUSED when nobody listens at a udpout peer yet: keep going
        self.link.stats.errors += 1


class _UdpLink(Link):
    def __init__(self, spec: LinkSpec, on_data: OnData | None = None) -> None:
        super().__init__(spec, on_data)
        self.transport: asyncio.DatagramTransport | None = None

    def _datagram(self, data: bytes, addr: tuple) -> None:
        self._received(data)

    def _enlarge_receive_buffer(self) -> None:
        sock = self.transport.get_extra_info("socket") if self.transport else None
        if sock is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            except OSError:
                self.stats.errors += 1  # the kernel's limit stays: counted, not fatal

    @property
    def local_address(self) -> tuple[str, int]:
        assert self.transport is not None, "link not started"
        return self.transport.get_extra_info("sockname")[:2]

    async def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None


class UdpInLink(_UdpLink):
    """Listens on HOST:PORT. Like pymavlink's udpin it can only answer peers that sent first.

    With ``confirm_peers`` (the service's autopilot link) a sender becomes a peer only when the
    receiver calls :meth:`confirm_sender` for its datagram (a frame from the autopilot was in
    it), so garbage or a stranger's traffic gets nothing back. The table holds MAX_PEERS.
    """

    def __init__(self, spec: LinkSpec, on_data: OnData | None = None) -> None:
        super().__init__(spec, on_data)
        self.peers: OrderedDict[tuple, float] = OrderedDict()
        self.confirm_peers = False
        self._sender: tuple | None = None  # address of the datagram being handled
        self.sock: socket.socket | None = None
        # shed(datagram) -> True drops it unread (set by the service: other ids' frames)
        self.shed: Callable[[bytes], bool] | None = None
        self.shed_datagrams = 0
        self.backlogged = False  # the last read stopped with datagrams still waiting

    async def start(self) -> None:
        # A plain non-blocking socket read in batches: asyncio's datagram transport reads one
        # datagram per wake-up of the event loop, which under a flood costs more than the data.
        host, port = self.spec.address
        try:
            family, kind, proto, _, address = socket.getaddrinfo(
                host, port, type=socket.SOCK_DGRAM
            )[0]
            sock = socket.socket(family, kind, proto)
        except OSError as exc:
            raise LinkError(exc.errno, f"cannot listen on {self.spec.url}: {exc}") from exc
        try:
            sock.setblocking(False)
            sock.bind(address)
        except OSError as exc:
            sock.close()
            raise LinkError(exc.errno, f"cannot listen on {self.spec.url}: {exc.strerror}") from exc
        self.sock = self.transport = sock  # type: ignore[assignment]
        self._enlarge_receive_buffer()
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(sock.fileno(), self._readable)

    def _enlarge_receive_buffer(self) -> None:
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        except OSError:
            self.stats.errors += 1  # the kernel's limit stays: counted, not fatal

    @property
    def local_address(self) -> tuple[str, int]:
        assert self.sock is not None, "link not started"
        return self.sock.getsockname()[:2]

    def _readable(self) -> None:
        """Drain up to READ_BATCH datagrams per wake-up; the loop's other work goes on between."""
        recvfrom, shed = self.sock.recvfrom, self.shed
        self.backlogged = True  # until the socket is found empty
        for _ in range(READ_BATCH):
            try:
                data, addr = recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                self.backlogged = False
                return
            except OSError:  # ICMP errors reported on the socket: count and go on
                self.stats.errors += 1
                self.backlogged = False
                return
            if shed is not None and shed(data):
                self.shed_datagrams += 1  # foreign traffic goes first, before any other work
                continue
            self._datagram(data, addr)

    async def close(self) -> None:
        if self.sock is not None:
            self._loop.remove_reader(self.sock.fileno())
            self.sock.close()
            self.sock = self.transport = None

    def _datagram(self, data: bytes, addr: tuple) -> None:
        self._sender = addr
        if not self.confirm_peers:
            self._add_peer(addr)
        try:
            self._received(data)
        finally:
            self._sender = None

    def confirm_sender(self) -> None:
        """The datagram being handled came from our peer: answer its address from now on."""
        if self._sender is not None:
            self._add_peer(self._sender)

    def _add_peer(self, addr: tuple) -> None:
        self.peers[addr] = time.monotonic()
        self.peers.move_to_end(addr)
        while len(self.peers) > MAX_PEERS:
            self.peers.popitem(last=False)

    def _write(self, data: bytes) -> bool:
        if self.sock is None:
            return False
        now = time.monotonic()
        live = [p for p, seen in self.peers.items() if now - seen < PEER_TIMEOUT_S]
        sent = False
        for peer in live:
            try:
                self.sock.sendto(data, peer)
                sent = True
            except (BlockingIOError, InterruptedError):
                pass  # the kernel's send buffer is full: this one is dropped (counted)
            except OSError:
                self.stats.errors += 1
        return sent


class UdpOutLink(_UdpLink):
    """Sends to HOST:PORT from an ephemeral port, and receives what that peer sends back."""

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.transport, _ = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), remote_addr=self.spec.address
            )
        except OSError as exc:
            raise LinkError(exc.errno, f"cannot send to {self.spec.url}: {exc.strerror}") from exc
        self._enlarge_receive_buffer()

    def _write(self, data: bytes) -> bool:
        if self.transport is None:
            return False
        self.transport.sendto(data)
        return True
