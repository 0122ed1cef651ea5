"""Sans-I/O MAVLink codec: bytes in -> messages out, messages in -> bytes out.

No sockets, no clocks: links feed received bytes to :meth:`Codec.feed` and send what
:meth:`Codec.encode` returns. Framing is done here rather than by pymavlink's stream parser,
because that parser trusts the length byte of a corrupt frame and so swallows the good messages
after it. Here a frame that fails its CRC costs one byte: the search for the next start marker
resumes just after the bad frame's first byte, so every good frame around garbage is kept.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from fdi_service.mavlink import dialect as dialect_mod
from fdi_service.mavlink.plain import PlainDecoder, Unbuilt
from fdi_service.mavlink.signing import Signing

STX_V1 = 0xFE
STX_V2 = 0xFD
HEADER_V1 = 6
HEADER_V2 = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_BUFFER = 64 * 1024  # a stream that never frames is dropped past this, and counted

MAV_COMP_ID_ONBOARD_COMPUTER = 191


@dataclass
class CodecStats:
    """What the codec saw. bad_bytes are bytes skipped outside any valid frame."""

    bytes_in: int = 0
    frames: int = 0  # frames with a valid CRC, decoded
    bad_crc: int = 0  # frame candidates whose CRC failed (each corrupt frame counts once)
    bad_frames: int = 0  # other undecodable frames (bad flags, bad payload)
    unknown_ids: int = 0  # well-formed frames of a message id our dialect does not know
    bad_bytes: int = 0
    seq_lost: int = 0  # sequence-number gaps per (system, component): messages lost upstream
    unsigned_refused: int = 0  # frames refused for want of a signature (require_signing)
    bad_signature: int = 0  # frames whose signature did not check out (wrong key, replayed)
    foreign: int = 0  # frames of ids accept_ids refuses: never handed on
    unbuilt: int = 0  # good frames of ours of ids nobody reads (build_only): counted, not built
    frames_out: int = 0
    bytes_out: int = 0
    unknown_by_id: dict[int, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "bytes_in": self.bytes_in,
            "frames": self.frames,
            "bad_crc": self.bad_crc,
            "bad_frames": self.bad_frames,
            "unknown_ids": self.unknown_ids,
            "bad_bytes": self.bad_bytes,
            "seq_lost": self.seq_lost,
            "unsigned_refused": self.unsigned_refused,
            "bad_signature": self.bad_signature,
            "foreign": self.foreign,
            "unbuilt": self.unbuilt,
            "frames_out": self.frames_out,
            "bytes_out": self.bytes_out,
        }


class Codec:
    """One MAVLink endpoint: decodes what it is fed, encodes with our own ids and sequence.

    ``system_id``/``component_id`` are what we send as; the default component is
    MAV_COMP_ID_ONBOARD_COMPUTER. One Codec per link keeps per-link parse state separate.
    """

    def __init__(
        self,
        module: types.ModuleType | None = None,
        system_id: int = 1,
        component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        signing: Signing | None = None,
        accept_ids: Callable[[int, int], bool] | None = None,
    ) -> None:
        self.module = module if module is not None else dialect_mod.load()
        if not (0 < system_id < 256 and 0 < component_id < 256):
            raise ValueError(f"system/component id {system_id}/{component_id} not in 1..255")
        self._mav = self.module.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        if signing is not None:
            signing.apply(self._mav)
        # pymavlink's decode only where signatures are checked: the plain decoder knows none
        self._plain = PlainDecoder(self.module) if signing is None else None
        # The one place that decides whose frames are handed on: a datagram that is just one
        # frame of other ids is stepped over on its header (a flood costs no CRC work); inside
        # a stream, after the CRC has shown the frame real.
        self.accept_ids = accept_ids
        self._buf = bytearray()
        self._resync_until = 0  # bytes of a CRC-failed frame: later failures inside are not new
        self._had_leftover = False  # bytes of earlier data were waiting when this feed began
        self._last_seq: dict[tuple[int, int], int] = {}
        self.seq_lost_by: dict[tuple[int, int], int] = {}  # (system, component) -> frames lost
        self.stats = CodecStats()

    def build_only(self, ids: frozenset[int] | None) -> None:
        """Build the messages of these ids only (None: all). A good frame of another plain id
        is counted (``stats.frames``, ``stats.unbuilt``) and its sequence tracked, but not
        handed on. A signed link decodes everything with pymavlink, so builds everything."""
        if self._plain is not None:
            self._plain.built = ids

    @property
    def system_id(self) -> int:
        return self._mav.srcSystem

    @property
    def component_id(self) -> int:
        return self._mav.srcComponent

    # -- receiving -------------------------------------------------------------------------
    def feed(self, data: bytes) -> list[Any]:
        """Decode every complete frame in ``data`` (plus what was buffered); keep the tail."""
        whole = self._whole_frame(data)
        if whole is not None:
            return [] if whole is False else [whole]
        self.stats.bytes_in += len(data)
        buf = self._buf
        self._had_leftover = bool(buf)
        buf.extend(data)
        out: list[Any] = []
        pos = 0
        n = len(buf)
        while pos < n:
            start = _next_stx(buf, pos)
            if start < 0:
                self._skip(n - pos)
                pos = n
                break
            if start > pos:
                self._skip(start - pos)
                pos = start
            length = _frame_length(buf, pos, n)
            if length is None:  # header incomplete
                break
            if length < 0:  # impossible header: not a frame start
                self._reject(pos, bad_crc=False)
                pos += 1
                continue
            if pos + length > n:  # incomplete: wait for more bytes, unless it is a false start
                if self._valid_frame_after(buf, pos + 1, n):
                    self._reject(pos, bad_crc=False, length=length)
                    pos += 1
                    continue
                break
            if self.accept_ids is not None and self._foreign(buf, pos, length, n):
                self.stats.foreign += 1
                pos += length
                continue
            frame = buf[pos : pos + length]
            credible = partial(self._credible_unknown, buf, pos, length, n)
            msg = self._decode(frame, pos, credible)
            if msg is None:
                pos += 1  # resynchronise just after this false or corrupt start
                continue
            pos += length
            if msg is not False:
                out.append(msg)
        del buf[:pos]
        self._resync_until = max(0, self._resync_until - pos)
        if len(buf) > MAX_BUFFER:
            self._skip(len(buf))
            buf.clear()
        return out

    def _whole_frame(self, data: bytes) -> Any | None:
        """The usual datagram, exactly one good frame of a plain message of ours with nothing
        buffered, decoded without the framing loop (which would find just that frame and end
        in the same state); False for one that is not handed on (counted). None: nothing was
        changed, the loop decides."""
        n = len(data)
        if self._plain is None or self._buf or n < 8 or data[0] not in (STX_V1, STX_V2):
            return None
        if _frame_length(data, 0, n) != n:
            return None
        if self.accept_ids is not None and not self.accept_ids(*_sender_ids(data, 0)):
            return None  # foreign: counted by the loop
        msg = self._plain.decode(bytearray(data))
        if msg is None:
            return None
        self.stats.bytes_in += n
        self._had_leftover = False
        self._resync_until = max(0, self._resync_until - n)
        return self._decoded(msg, ids_checked=True)

    def _foreign(self, buf: bytearray, pos: int, length: int, n: int) -> bool:
        """A frame of ids we do not take that is exactly the data fed (one datagram, nothing
        buffered before it): skipped by its length without a CRC check, since it can cover no
        other frame. Inside a stream a false marker's length could, so there the CRC decides."""
        if pos != 0 or length != n or self._had_leftover:
            return False  # only a whole datagram that is exactly one frame
        assert self.accept_ids is not None
        return not self.accept_ids(*_sender_ids(buf, pos))

    def _valid_frame_at(self, buf: bytearray, pos: int, n: int) -> bool:
        """True if a complete frame of a known id with a good CRC starts exactly at ``pos``."""
        if buf[pos] not in (STX_V1, STX_V2):
            return False
        length = _frame_length(buf, pos, n)
        if length is None or length < 0 or pos + length > n:
            return False
        # A look-ahead checks the CRC only: checking the signature here would record its
        # timestamp, and the real decode of the same frame would then be refused as a replay.
        signing = self._mav.signing
        key, signing.secret_key = signing.secret_key, None
        try:
            msg = self._mav.decode(buf[pos : pos + length])
        except Exception:
            return False
        finally:
            signing.secret_key = key
        return not isinstance(msg, self.module.MAVLink_unknown)

    def _valid_frame_after(self, buf: bytearray, pos: int, n: int) -> bool:
        """True if a complete frame with a good CRC starts after ``pos``.

        A start marker whose (corrupt) length reaches past the data would otherwise hold back
        every good frame behind it until enough bytes arrive, on UDP possibly forever.
        """
        while (pos := _next_stx(buf, pos, n)) >= 0:
            if self._valid_frame_at(buf, pos, n):
                return True
            pos += 1
        return False

    def _credible_unknown(self, buf: bytearray, pos: int, length: int, n: int) -> bool:
        """Is the unknown-id frame at ``pos`` real (another dialect's), not a marker in junk?

        An unknown id has no CRC extra to check it with. Its claimed length would swallow the
        good frames behind a false marker, so it counts as a frame only if no good frame
        starts inside it and the data ends with it or a good frame follows it.
        """
        end = pos + length
        inner = pos + 1
        while (inner := _next_stx(buf, inner, end)) >= 0:
            if self._valid_frame_at(buf, inner, n):
                return False
            inner += 1
        return end == n or self._valid_frame_at(buf, end, n)

    def _decode(self, frame: bytearray, pos: int, credible: Callable[[], bool]) -> Any:
        """A message, False for a frame we drop (credible unknown id), None for a bad frame."""
        msg = self._plain.decode(frame) if self._plain is not None else None
        if msg is not None:
            return self._decoded(msg)
        try:
            msg = self._mav.decode(frame)
        except self.module.MAVError as exc:
            if "signature" in str(exc):  # CRC good, signature missing or wrong: a whole frame
                self._refused_signature(frame)
                return False
            self._reject(pos, bad_crc="CRC" in str(exc), length=len(frame))
            return None
        except Exception:  # pymavlink raises struct.error and friends on mangled payloads
            self._reject(pos, bad_crc=False, length=len(frame))
            return None
        if isinstance(msg, self.module.MAVLink_unknown):
            if not credible():
                self._reject(pos, bad_crc=False)
                return None
            msg_id = int(msg.get_type().split("_")[-1])
            self.stats.unknown_ids += 1
            self.stats.unknown_by_id[msg_id] = self.stats.unknown_by_id.get(msg_id, 0) + 1
            return False
        return self._decoded(msg)

    def _decoded(self, msg: Any, ids_checked: bool = False) -> Any:
        """A decoded frame's message, or False for one not handed on: of ids we do not take,
        or of a message nobody reads (an :class:`Unbuilt`); both counted."""
        self.stats.frames += 1
        unbuilt = type(msg) is Unbuilt
        if unbuilt:
            system, component, seq = msg.system, msg.component, msg.seq
        else:
            header = msg._header  # pymavlink's get_srcSystem() and friends read it
            system, component, seq = header.srcSystem, header.srcComponent, header.seq
        self._track_seq(system, component, seq)
        if not (ids_checked or self.accept_ids is None or self.accept_ids(system, component)):
            self.stats.foreign += 1
            return False
        if unbuilt:
            self.stats.unbuilt += 1
            return False
        return msg

    def _refused_signature(self, frame: bytearray) -> None:
        signed = frame[0] == STX_V2 and frame[2] & IFLAG_SIGNED
        if signed:
            self.stats.bad_signature += 1
        else:
            self.stats.unsigned_refused += 1

    def _reject(self, pos: int, bad_crc: bool, length: int = 1) -> None:
        self.stats.bad_bytes += 1
        if pos < self._resync_until:
            return  # a false start inside a frame already counted
        if bad_crc:
            self.stats.bad_crc += 1
            self._resync_until = pos + length
        elif length > 1:
            self.stats.bad_frames += 1
            self._resync_until = pos + length

    def _skip(self, count: int) -> None:
        self.stats.bad_bytes += count

    def _track_seq(self, system: int, component: int, seq: int) -> None:
        key = (system, component)
        last = self._last_seq.get(key)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap < 128:  # larger gaps are a restart or reordering, not loss
                self.stats.seq_lost += gap
                if gap:
                    self.seq_lost_by[key] = self.seq_lost_by.get(key, 0) + gap
        self._last_seq[key] = seq

    # -- sending ---------------------------------------------------------------------------
    def encode(self, msg: Any) -> bytes:
        """MAVLink 2 frame of ``msg`` with our system/component id and the next sequence."""
        data = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.frames_out += 1
        self.stats.bytes_out += len(data)
        return data


def _next_stx(buf: bytearray, pos: int, end: int | None = None) -> int:
    end = len(buf) if end is None else end
    a = buf.find(STX_V2, pos, end)
    b = buf.find(STX_V1, pos, end)
    if a < 0:
        return b
    if b < 0:
        return a
    return min(a, b)


def _sender_ids(buf: bytes | bytearray, pos: int) -> tuple[int, int]:
    """(system, component) of the frame header at ``pos``, MAVLink 2 or 1."""
    if buf[pos] == STX_V2:
        return buf[pos + 5], buf[pos + 6]
    return buf[pos + 3], buf[pos + 4]


def _frame_length(buf: bytearray, pos: int, n: int) -> int | None:
    """Total length of the frame starting at ``pos``; None if unknown yet, -1 if impossible."""
    if n - pos < 3:
        return None
    payload = buf[pos + 1]
    if buf[pos] == STX_V1:
        return HEADER_V1 + payload + CRC_LEN
    incompat = buf[pos + 2]
    if incompat & ~IFLAG_SIGNED:
        return -1
    signed = SIGNATURE_LEN if incompat & IFLAG_SIGNED else 0
    return HEADER_V2 + payload + CRC_LEN + signed
