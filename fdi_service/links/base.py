"""What every asyncio link offers the service: start, send bytes, hand received bytes on, close.

Links move bytes only; framing and decoding belong to the codec. ``send`` never blocks and
never raises for a peer that is absent: what cannot go out is counted in ``stats.dropped_out``.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, fields

from fdi_service.links.urls import LinkSpec

OnData = Callable[[bytes], None]
MAX_PENDING_OUT = 256 * 1024  # bytes queued towards a slow peer before new data is dropped
READ_SIZE = 4096  # bytes asked of a stream (TCP, serial) per read
# a peer that went away (a TCP server, a USB serial adapter) is tried again with this backoff,
# forever, and said again on stderr this often while it stays away
RECONNECT_MIN_S = 0.2
RECONNECT_MAX_S = 5.0
REFUSED_REPEAT_S = 30.0


class LinkError(OSError):
    """A link that cannot be opened (port in use, no such device, ...), with the URL."""


@dataclass
class LinkStats:
    bytes_in: int = 0
    reads: int = 0  # datagrams or reads
    bytes_out: int = 0
    writes: int = 0
    dropped_out: int = 0  # sends with no peer, not connected, or a full queue
    errors: int = 0  # socket errors reported and survived (ICMP unreachable, resets, ...)
    connects: int = 0  # TCP (re)connections / accepted clients, serial devices reopened

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Link:
    """Base class; subclasses implement ``start``, ``_write`` and ``close``."""

    def __init__(self, spec: LinkSpec, on_data: OnData | None = None) -> None:
        self.spec = spec
        self.on_data: OnData = on_data or (lambda data: None)
        self.stats = LinkStats()
        self._said_s = -math.inf  # when the link last said something on stderr

    def _say(self, what: str, every_s: float = 0.0) -> None:
        """``what`` on stderr, named by the link's URL; not if something was said less than
        ``every_s`` ago (a peer that stays away is said again every REFUSED_REPEAT_S)."""
        now = time.monotonic()
        if now - self._said_s < every_s:
            return
        self._said_s = now
        print(f"fdi-service: {self.spec.url}: {what}", file=sys.stderr, flush=True)

    @property
    def name(self) -> str:
        return self.spec.url

    async def start(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        if not self._write(data):
            self.stats.dropped_out += 1
            return
        self.stats.bytes_out += len(data)
        self.stats.writes += 1

    def _write(self, data: bytes) -> bool:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    def _received(self, data: bytes) -> None:
        self.stats.bytes_in += len(data)
        self.stats.reads += 1
        self.on_data(data)


def why(exc: OSError) -> str:
    """An OS error's reason in words (the errno's text where it has one)."""
    return os.strerror(exc.errno) if exc.errno else (exc.strerror or type(exc).__name__)
