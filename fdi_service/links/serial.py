"""Serial link (the autopilot's telemetry port) without blocking the event loop.

The device is opened non-blocking, put in raw 8N1 mode at the requested baud with termios, and
watched with ``loop.add_reader``; writes that do not fit in the kernel buffer wait in a bounded
queue drained by ``loop.add_writer``. No thread, no pyserial needed on Linux.
"""

from __future__ import annotations

import asyncio
import os
import termios
import tty

from fdi_service.links.base import MAX_PENDING_OUT, Link, LinkError, OnData
from fdi_service.links.urls import LinkSpec

READ_SIZE = 4096


def baud_constant(baud: int) -> int:
    """termios speed constant for ``baud``; LinkError naming the rates this system knows."""
    constant = getattr(termios, f"B{baud}", None)
    if constant is None:
        known = sorted(int(n[1:]) for n in dir(termios) if n[1:].isdigit() and n[0] == "B")
        raise LinkError(0, f"baud rate {baud} not supported; known: {known}")
    return constant


class SerialLink(Link):
    def __init__(self, spec: LinkSpec, on_data: OnData | None = None) -> None:
        super().__init__(spec, on_data)
        self.fd: int | None = None
        self._pending = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None

    async def start(self) -> None:
        speed = baud_constant(self.spec.baud)
        try:
            fd = os.open(self.spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(exc.errno, f"cannot open {self.spec.url}: {exc.strerror}") from exc
        try:
            tty.setraw(fd)  # no echo, no line discipline, 8 bits
            attrs = termios.tcgetattr(fd)
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise LinkError(0, f"cannot configure {self.spec.url}: {exc}") from exc
        self.fd = fd
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(fd, self._readable)

    def _readable(self) -> None:
        assert self.fd is not None
        try:
            data = os.read(self.fd, READ_SIZE)
        except BlockingIOError:
            return
        except OSError:
            self.stats.errors += 1  # e.g. the USB adapter was unplugged
            self._drop_fd()
            return
        if data:
            self._received(data)

    def _write(self, data: bytes) -> bool:
        if self.fd is None or len(self._pending) + len(data) > MAX_PENDING_OUT:
            return False
        if self._pending:  # keep order: queue behind what is waiting
            self._pending += data
            return True
        try:
            written = os.write(self.fd, data)
        except BlockingIOError:
            written = 0
        except OSError:
            self.stats.errors += 1
            return False
        if written < len(data):
            self._pending += data[written:]
            assert self._loop is not None
            self._loop.add_writer(self.fd, self._writable)
        return True

    def _writable(self) -> None:
        assert self.fd is not None and self._loop is not None
        try:
            written = os.write(self.fd, self._pending)
        except BlockingIOError:
            return
        except OSError:
            self.stats.errors += 1
            self._pending.clear()
            written = 0
        del self._pending[:written]
        if not self._pending:
            self._loop.remove_writer(self.fd)

    def _drop_fd(self) -> None:
        if self.fd is None or self._loop is None:
            return
        self._loop.remove_reader(self.fd)
        self._loop.remove_writer(self.fd)
        os.close(self.fd)
        self.fd = None

    async def close(self) -> None:
        self._drop_fd()
