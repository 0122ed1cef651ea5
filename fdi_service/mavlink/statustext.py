"""STATUSTEXT (id 253) building with MAVLink 2 chunking, and reassembly for receivers.

``text`` is char[50]; pymavlink's pack() silently cuts longer text. MAVLink 2 adds ``id``
(0 = the whole text in one message) and ``chunk_seq``: longer text goes out as 50-byte chunks
sharing one non-zero id, and a NUL (a chunk shorter than 50 bytes) ends it. When the text is an
exact multiple of 50 bytes, an empty chunk follows so receivers know it ended.
"""

from __future__ import annotations

import types
from dataclasses import dataclass, field
from typing import Any

TEXT_LEN = 50


class StatusTextBuilder:
    """Makes STATUSTEXT messages; owns the rolling chunk id (1..65535) of one sender."""

    def __init__(self, module: types.ModuleType) -> None:
        self.module = module
        self._next_id = 1

    def build(self, severity: int, text: str) -> list[Any]:
        """One message if ``text`` fits in 50 bytes, else its chunks in order."""
        if not 0 <= severity <= 7:
            raise ValueError(f"STATUSTEXT severity {severity} not in 0..7")
        data = text.encode("utf-8", errors="replace")
        if len(data) <= TEXT_LEN:
            return [self.module.MAVLink_statustext_message(severity, data, 0, 0)]
        chunk_id = self._next_id
        self._next_id = self._next_id % 65535 + 1
        chunks = [data[i : i + TEXT_LEN] for i in range(0, len(data), TEXT_LEN)]
        if len(chunks[-1]) == TEXT_LEN:
            chunks.append(b"")  # the terminating NUL needs a chunk of its own
        if len(chunks) > 256:
            raise ValueError(f"STATUSTEXT of {len(data)} bytes needs more than 256 chunks")
        return [
            self.module.MAVLink_statustext_message(severity, chunk, chunk_id, seq)
            for seq, chunk in enumerate(chunks)
        ]


def _text_bytes(msg: Any) -> bytes:
    text = msg.text
    data = text.encode("utf-8", errors="replace") if isinstance(text, str) else bytes(text)
    return data.split(b"\0", 1)[0]


@dataclass
class StatusTextAssembler:
    """Receiver side: joins chunks per (system, component, id); yields complete texts."""

    pending: dict[tuple[int, int, int], dict[int, bytes]] = field(default_factory=dict)

    def add(self, msg: Any) -> tuple[int, str] | None:
        """(severity, text) once a text is complete, else None."""
        data = _text_bytes(msg)
        chunk_id = getattr(msg, "id", 0)
        if chunk_id == 0:
            return msg.severity, data.decode("utf-8", errors="replace")
        key = (msg.get_srcSystem(), msg.get_srcComponent(), chunk_id)
        parts = self.pending.setdefault(key, {})
        parts[msg.chunk_seq] = data
        last = max(parts)
        if len(parts[last]) == TEXT_LEN or len(parts) != last + 1:
            return None
        del self.pending[key]
        joined = b"".join(parts[i] for i in range(last + 1))
        return msg.severity, joined.decode("utf-8", errors="replace")
