"""UDP links: ``udpin`` listens (replies go to recent senders), ``udpout`` sends to one peer."""

from __future__ import annotations

import asyncio
import socket
import time
from collections import OrderedDict

from fdi_service.links.base import Link, LinkError, OnData
from fdi_service.links.urls import LinkSpec

PEER_TIMEOUT_S = 30.0  # a udpin peer silent this long no longer gets our messages
MAX_PEERS = 8  # a flood from many source ports cannot grow the table (oldest peer goes)
RECEIVE_BUFFER = 4 * 1024 * 1024  # bytes: a burst waits in the kernel instead of being lost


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

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self.transport, _ = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), local_addr=self.spec.address
            )
        except OSError as exc:
            raise LinkError(exc.errno, f"cannot listen on {self.spec.url}: {exc.strerror}") from exc
        self._enlarge_receive_buffer()

    def _datagram(self, data: bytes, addr: tuple) -> None:
        self._sender = addr
        if not self.confirm_peers:
            self._add_peer(addr)
        try:
            super()._datagram(data, addr)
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
        if self.transport is None:
            return False
        now = time.monotonic()
        live = [p for p, seen in self.peers.items() if now - seen < PEER_TIMEOUT_S]
        for peer in live:
            self.transport.sendto(data, peer)
        return bool(live)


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
