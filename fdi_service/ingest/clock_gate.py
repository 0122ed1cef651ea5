"""Holds back a message whose autopilot clock jumps until the stream confirms the jump.

An autopilot reboot sends every stream's boot time back to zero; so can one forged or
replayed frame. The assembler restarts the filter on a jump, so a single frame must not be
able to cause one. Per stream (message type), a stamp that goes back by more than
``backstep_s`` or ahead by more than ``max_gap_s`` is held; when ``confirm`` consecutive frames
of that stream agree with each other on the new clock, the jump is real (a reboot): they are
handed on, in order. A frame on the old clock in between shows the held ones were strays:
they are dropped and counted. Sans-I/O: messages in, messages out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from fdi_service.ingest.fields import boot_stamp_s, stamp_wraps, unwrap_stamp


@dataclass
class _Stream:
    stamp: float
    wall: float | None = None  # the caller's time when ``stamp`` was accepted
    held: list[tuple[float, Any]] = field(default_factory=list)


class ClockGate:
    def __init__(
        self,
        backstep_s: float = 1.0,
        max_gap_s: float = 2.0,
        confirm: int = 5,
        stamp: Callable[[Any, str], float | None] = boot_stamp_s,
    ) -> None:
        self.backstep_s, self.max_gap_s, self.confirm = backstep_s, max_gap_s, confirm
        self.stamp = stamp
        self.streams: dict[str, _Stream] = {}
        self.refused = 0  # frames held on a jump the stream did not confirm, then dropped
        self.confirmed = 0  # jumps confirmed (reboots or clock resets)

    def feed(self, msg: Any, now: float | None = None) -> list[Any]:
        """The messages to hand on now (none while a jump waits for confirmation). ``now``
        (the caller's clock) lets a stream come back after a silence as long as the silence
        was: that is a link outage, not a jump."""
        name = msg.get_type()
        stamp = self.stamp(msg, name)
        if stamp is None:
            return [msg]
        stream = self.streams.get(name)
        if stream is None:
            self.streams[name] = _Stream(stamp, now)
            return [msg]
        silence = 0.0 if now is None or stream.wall is None else max(0.0, now - stream.wall)
        if self._fits(stream.stamp, stamp, name, silence):
            self.refused += len(stream.held)  # strays: the old clock goes on
            stream.held.clear()
            if stamp >= stream.stamp:
                stream.stamp, stream.wall = stamp, now
            return [msg]
        if stream.held and not self._fits(stream.held[-1][0], stamp, name):
            self.refused += len(stream.held)  # the held ones do not agree with each other
            stream.held.clear()
        stream.held.append((stamp, msg))
        if len(stream.held) < self.confirm:
            return []
        self.confirmed += 1
        out = [m for _, m in stream.held]
        stream.stamp, stream.wall = stream.held[-1][0], now
        stream.held.clear()
        return out

    def _fits(self, previous: float, stamp: float, name: str, silence: float = 0.0) -> bool:
        if stamp_wraps(name):  # its wrap is not a jump
            stamp = unwrap_stamp(stamp, previous)
        step = stamp - previous
        return -self.backstep_s <= step <= self.max_gap_s + silence
