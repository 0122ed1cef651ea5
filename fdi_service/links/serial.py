"""Serial link (the autopilot's telemetry port) without blocking the event loop.

The device is opened non-blocking, put in raw 8N1 mode at the requested baud with termios, and
watched with ``loop.add_reader``; writes that do not fit in the kernel buffer wait in a bounded
queue drained by ``loop.add_writer``. No thread, no pyserial needed on Linux.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import termios
import tty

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


def baud_constant(baud: int) -> int:
    """termios speed constant for ``baud``; LinkError naming the rates this system knows."""
    constant = getattr(termios, f"B{baud}", None)
    if constant is None:
        known = sorted(int(n[1:]) for n in dir(termios) if n[1:].isdigit() and n[0] == "B")
        raise LinkError(0, f"baud rate {baud} not supported; known: {known}")
    return constant


class SerialLink(Link):
    """The device opened at start (LinkError if it cannot be: a typo, a wrong baud rate); if it
    goes away later (a USB adapter unplugged or re-enumerated after a brownout) it is opened
    again by the same name, with backoff, forever: the process stays up, so nothing else would
    bring the monitor back."""

    def __init__(self, spec: LinkSpec, on_data: OnData | None = None) -> None:
        super().__init__(spec, on_data)
        self.fd: int | None = None
        self._pending = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reopening: asyncio.Task | None = None

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._open(baud_constant(self.spec.baud))

    def _open(self, speed: int) -> None:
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
        assert self._loop is not None
        self._loop.add_reader(fd, self._readable)

    def _readable(self) -> None:
        assert self.fd is not None
        try:
            data = os.read(self.fd, READ_SIZE)
        except BlockingIOError:
            return
        except OSError as exc:  # the USB adapter was unplugged
            self._lost(why(exc))
            return
        if not data:  # a raw non-blocking tty reads empty only once hung up (else EAGAIN)
            self._lost("hung up")
            return
        self._received(data)

    def _lost(self, reason: str) -> None:
        """The device went away: stop reading it (a hung-up tty stays readable, and would spin
        the loop) and open it again by its name."""
        self.stats.errors += 1
        self._drop_fd()
        self._say(f"lost ({reason}); opening it again")
        assert self._loop is not None
        self._reopening = self._loop.create_task(self._reopen(), name=f"reopen {self.name}")

    async def _reopen(self) -> None:
        """Open the device again by its name until it is back, with backoff."""
        speed, delay = baud_constant(self.spec.baud), RECONNECT_MIN_S
        while self.fd is None:
            await asyncio.sleep(delay)
            try:
                self._open(speed)
            except LinkError as exc:
                self.stats.errors += 1
                self._say(
                    f"cannot open it ({why(exc)}); retrying ({self.stats.errors} errors)",
                    every_s=REFUSED_REPEAT_S,
                )
                delay = min(RECONNECT_MAX_S, delay * 2)
        self.stats.connects += 1
        self._say("open again")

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
        if self._reopening is not None:
            self._reopening.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reopening
            self._reopening = None
        self._drop_fd()
