"""TCP links: ``tcp`` connects (and reconnects), ``tcpin`` accepts clients."""

from __future__ import annotations

import asyncio
import contextlib

from fdi_service.links.base import (
    MAX_PENDING_OUT,
    READ_SIZE,
    RECONNECT_MAX_S,
    RECONNECT_MIN_S,
    REFUSED_REPEAT_S,
    Link,
    LinkError,
    OnData,
    why,
)
from fdi_service.links.urls import LinkSpec


def _queue_ok(writer: asyncio.StreamWriter) -> bool:
    return writer.transport.get_write_buffer_size() < MAX_PENDING_OUT


class TcpClientLink(Link):
    """Connects to HOST:PORT; when the server goes away it retries with backoff, forever."""

    def __init__(self, spec: LinkSpec, on_data: OnData | None = None) -> None:
        super().__init__(spec, on_data)
        self.writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task | None = None
        self.connected = asyncio.Event()

    async def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name=f"link {self.spec.url}")

    async def _run(self) -> None:
        delay = RECONNECT_MIN_S
        while True:
            try:
                reader, writer = await asyncio.open_connection(*self.spec.address)
            except OSError as exc:
                self.stats.errors += 1
                self._report_refused(exc)
                await asyncio.sleep(delay)
                delay = min(RECONNECT_MAX_S, delay * 2)
                continue
            delay = RECONNECT_MIN_S
            self.stats.connects += 1
            self.writer = writer
            self.connected.set()
            try:
                await _read_until_closed(self, reader)
            finally:
                self.connected.clear()
                self.writer = None
                writer.close()

    def _report_refused(self, exc: OSError) -> None:
        """Say on stderr that the server is not there (first time, then every 30 s)."""
        self._say(
            f"cannot connect ({why(exc)}); retrying ({self.stats.errors} attempts so far)",
            every_s=REFUSED_REPEAT_S,
        )

    def _write(self, data: bytes) -> bool:
        writer = self.writer
        if writer is None or writer.is_closing() or not _queue_ok(writer):
            return False
        writer.write(data)
        return True

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self.writer is not None:
            self.writer.close()


async def _read_until_closed(link: Link, reader: asyncio.StreamReader) -> None:
    """Feed a stream's bytes to ``link`` until the peer closes it; a socket error is counted."""
    try:
        while data := await reader.read(READ_SIZE):
            link._received(data)
    except OSError:
        link.stats.errors += 1


class TcpServerLink(Link):
    """Accepts clients on HOST:PORT; sends to all of them, reads from each."""

    def __init__(self, spec: LinkSpec, on_data: OnData | None = None) -> None:
        super().__init__(spec, on_data)
        self.server: asyncio.Server | None = None
        self.clients: set[asyncio.StreamWriter] = set()

    async def start(self) -> None:
        try:
            self.server = await asyncio.start_server(self._client, *self.spec.address)
        except OSError as exc:
            raise LinkError(exc.errno, f"cannot listen on {self.spec.url}: {exc.strerror}") from exc

    @property
    def local_address(self) -> tuple[str, int]:
        assert self.server is not None, "link not started"
        return self.server.sockets[0].getsockname()[:2]

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.stats.connects += 1
        self.clients.add(writer)
        try:
            await _read_until_closed(self, reader)
        finally:
            self.clients.discard(writer)
            writer.close()

    def _write(self, data: bytes) -> bool:
        sent = False
        for writer in list(self.clients):
            if not writer.is_closing() and _queue_ok(writer):
                writer.write(data)
                sent = True
        return sent

    async def close(self) -> None:
        for writer in list(self.clients):
            writer.close()
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()
            self.server = None
