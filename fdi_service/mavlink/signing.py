"""MAVLink 2 message signing: the key, and setting up a pymavlink parser/encoder with it.

The key is 32 bytes. A key file holds either exactly those 32 bytes, or a passphrase (text),
which is hashed with SHA-256 as MAVProxy's ``signing setup PASSPHRASE`` does, so the same
passphrase on the autopilot (through MAVProxy) and here gives the same key.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

KEY_LEN = 32
SIGNING_EPOCH = 1420070400  # 2015-01-01: signing timestamps count 10 us units from it


class SigningKeyError(ValueError):
    """A key file that cannot be used: the message names the file and why."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's ``signing setup PASSPHRASE`` derives."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    """The key in ``path``: 32 raw bytes, or a passphrase line hashed with SHA-256."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key {path}: cannot read ({exc.strerror})") from None
    if len(data) == KEY_LEN:
        return data
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"signing key {path}: {len(data)} bytes of binary; expected exactly {KEY_LEN} bytes "
            "or a passphrase"
        ) from None
    if not text:
        raise SigningKeyError(f"signing key {path}: empty; expected 32 bytes or a passphrase")
    return key_from_passphrase(text)


@dataclass(frozen=True)
class Signing:
    """How a link signs: the key, whether unsigned or badly signed frames are refused, and the
    link id our signatures carry."""

    key: bytes
    require: bool = False
    link_id: int = 0

    def apply(self, mav: Any) -> None:
        """Set up a pymavlink ``MAVLink`` object to sign what it packs and check what it
        decodes. Without ``require`` unsigned and badly signed frames are still accepted (and
        counted by pymavlink); with it pymavlink refuses them."""
        signing = mav.signing
        signing.secret_key = self.key
        signing.sign_outgoing = True
        signing.link_id = self.link_id
        signing.timestamp = int(max(0.0, time.time() - SIGNING_EPOCH) * 100_000)
        signing.allow_unsigned_callback = None if self.require else _accept_any


def _accept_any(mav: Any, msg_id: int) -> bool:
    return True
