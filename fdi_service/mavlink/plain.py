"""Unsigned frames of number-only messages decoded without pymavlink's ``MAVLink.decode``.

Live, decoding is most of the shell's work per frame, and pymavlink's decode is a long general
function (signing, arrays, strings, header objects) run for every frame. The autopilot's
telemetry is almost all messages of plain numbers (ATTITUDE, HIGHRES_IMU, SERVO_OUTPUT_RAW, ...):
for those, one precompiled ``struct`` unpack and the message class's own dictionary give the
very object pymavlink builds (same class, same attributes and values; the tests compare them).

Only what pymavlink would accept without a question is taken here: a known id whose fields are
all single numbers, an unsigned frame, a matching X.25 CRC (pymavlink's own CRC function). For
anything else (signed frames, strings or arrays, unknown ids, a bad CRC) :meth:`decode` returns
None and the caller asks pymavlink, so errors, counts and signing checks stay pymavlink's.
Sans-I/O: bytes in, a message out.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any, NamedTuple

STX_V1 = 0xFE
HEADER_V1 = 6
HEADER_V2 = 10
CRC_LEN = 2


@dataclass(frozen=True)
class _Plain:
    """How to build one message class from its payload."""

    cls: type
    size: int  # the full payload (pymavlink zero-pads a MAVLink 2 payload cut short)
    unpack_from: Callable[[bytearray, int], tuple]
    in_field_order: Callable[[tuple], tuple]  # wire order -> the class's ``fieldnames`` order
    crc_extra: bytes  # the one byte appended to the CRC'd bytes
    fixed: tuple[tuple[str, Any], ...]  # the attributes every instance of the class carries


def _is_plain(cls: Any) -> bool:
    return "char" not in cls.fieldtypes and not any(cls.array_lengths)


def _plain_of(cls: Any) -> _Plain:
    picks = operator.itemgetter(*cls.orders) if len(cls.orders) > 1 else None
    fixed = (
        ("_fieldnames", cls.fieldnames),
        ("_type", cls.msgname),
        ("_signed", False),
        ("_link_id", None),
        ("_instances", None),
        ("_instance_field", cls.instance_field),
        ("_instance_offset", cls.instance_offset),
    )
    return _Plain(
        cls=cls,
        size=cls.unpacker.size,
        unpack_from=cls.unpacker.unpack_from,
        in_field_order=picks if picks is not None else (lambda values: values),
        crc_extra=bytes((cls.crc_extra,)),
        fixed=fixed,
    )


def _crc_function(module: Any) -> Callable[[bytes], int]:
    """pymavlink's X.25 CRC of some bytes: its C function when it has one, else its class."""
    fast = getattr(module, "mcrf4xx", None)
    if fast is not None and module.x25crc is getattr(module, "_x25crc_fast", None):
        return fast  # fastcrc's C function; its seed defaults to X.25's 0xFFFF
    return lambda data: module.x25crc(data).crc


@cache
def plain_table(module: Any) -> dict[int, _Plain]:
    """The number-only messages of the dialect ``module``, by id."""
    return {mid: _plain_of(cls) for mid, cls in module.mavlink_map.items() if _is_plain(cls)}


class Unbuilt(NamedTuple):
    """A good frame of a plain message nobody reads: checked, but no message built."""

    msg_id: int
    seq: int
    system: int
    component: int


class PlainDecoder:
    """Decodes a whole frame (framed by the caller) of a plain message, or says it cannot.

    ``built``: the ids whose messages are wanted (None: all). A good frame of another plain id
    is checked as any (length, CRC) but comes back as an :class:`Unbuilt`, its header only
    (live, a quarter of the simulator's frames are of messages the monitor does not read).
    """

    def __init__(self, module: Any, built: frozenset[int] | None = None) -> None:
        self.table = plain_table(module)
        self.crc = _crc_function(module)
        self.header = module.MAVLink_header
        self.built = built

    def decode(self, frame: bytearray) -> Any | None:
        """The message pymavlink's decode would return for ``frame`` (an :class:`Unbuilt` for
        an id not in ``built``), or None: ask pymavlink."""
        if frame[0] == STX_V1:
            head, msg_id, incompat, compat = HEADER_V1, frame[5], 0, 0
            seq, system, component = frame[2], frame[3], frame[4]
        else:
            head, incompat, compat = HEADER_V2, frame[2], frame[3]
            if incompat:  # signed (or a flag pymavlink would judge)
                return None
            msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
            seq, system, component = frame[4], frame[5], frame[6]
        plain = self.table.get(msg_id)
        mlen = frame[1]
        if plain is None or mlen != len(frame) - head - CRC_LEN:
            return None
        crc = frame[-2] | frame[-1] << 8
        if crc != self.crc(bytes(frame[1:-CRC_LEN]) + plain.crc_extra):
            return None
        if self.built is not None and msg_id not in self.built:
            return Unbuilt(msg_id, seq, system, component)
        if mlen >= plain.size:  # a longer payload (a newer dialect's extensions) is cut
            values = plain.unpack_from(frame, head)
        else:  # MAVLink 2 cut the trailing zeros
            values = plain.unpack_from(frame[head:-CRC_LEN] + bytes(plain.size - mlen), 0)
        values = plain.in_field_order(values)
        msg = plain.cls.__new__(plain.cls)
        attrs = msg.__dict__
        attrs.update(plain.fixed)
        attrs.update(zip(plain.cls.fieldnames, values, strict=True))
        # as pymavlink sets them after building (its _payload starts at 6 for either version)
        attrs["_msgbuf"] = frame
        attrs["_payload"] = frame[6:-CRC_LEN]
        attrs["_crc"] = crc
        attrs["_header"] = self.header(msg_id, incompat, compat, mlen, seq, system, component)
        return msg
