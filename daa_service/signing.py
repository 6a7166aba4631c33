"""MAVLink 2 signing: the key file, and signing a pymavlink ``MAVLink`` object's traffic.

Key file: the 32-byte secret key, either as exactly 32 raw bytes or as 64 hexadecimal characters
(surrounding whitespace, e.g. a trailing newline, is ignored). It must be readable by its owner
only: a file any group or other user may read, write or run (``mode & 0o077``) is refused, as
ssh refuses loose private keys. Make one with ``python -c "import os; print(os.urandom(32).hex())"
> daa.key && chmod 600 daa.key``.

With a key, every outgoing message is signed, and every incoming one must carry a valid signature
with a timestamp newer than the last one of its stream (link id, system, component): unsigned,
wrongly signed and replayed messages are refused (pymavlink turns them into ``BAD_DATA``) and
counted in :attr:`Signing.refused` by kind. Unlike pymavlink's own check, a stream's timestamp
only advances on a VALID signature, so a forger cannot lock out a real sender by sending one
bad frame with a timestamp far in the future.
"""

from __future__ import annotations

import hashlib
import hmac
import stat
import struct
import time
from collections import Counter
from pathlib import Path
from typing import Any

KEY_BYTES = 32
EPOCH_2015 = 1_420_070_400
"""Signing timestamps count 10 µs units since 2015-01-01 00:00 UTC."""
NEW_STREAM_SLACK = 6_000_000
"""A new stream is accepted up to one minute (in 10 µs units) behind our own timestamp."""
_TIMESTAMP = struct.Struct("<IH")


class SigningError(Exception):
    """A key file that cannot be used; the message is meant for the user."""


def load_signing_key(path: str | Path) -> bytes:
    """The secret key of ``path`` (32 raw bytes or 64 hex characters); refuses loose permissions."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        data = path.read_bytes()
    except FileNotFoundError:
        raise SigningError(f"signing key file {path} does not exist") from None
    except OSError as error:
        raise SigningError(f"signing key file {path} cannot be read: {error}") from None
    if not stat.S_ISREG(mode):
        raise SigningError(f"signing key file {path} is not a regular file")
    if mode & 0o077:
        raise SigningError(
            f"signing key file {path} has permissions {stat.S_IMODE(mode):04o}: group and others "
            f"must have no access (chmod 600 {path})"
        )
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(text) != 2 * KEY_BYTES or len(key) != KEY_BYTES:
        raise SigningError(
            f"signing key file {path} must hold 32 raw bytes or 64 hexadecimal characters "
            f"(found {len(data)} bytes)"
        )
    return key


class Signing:
    """Signs ``mav``'s outgoing messages with ``key`` and refuses incoming ones not signed with it."""

    def __init__(self, mav: Any, key: bytes, link_id: int = 0) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key has {KEY_BYTES} bytes, not {len(key)}")
        self.refused: Counter[str] = Counter()
        self.accepted = 0
        self._signature_failed = False  # pymavlink then asks whether to take it unsigned
        state = mav.signing
        state.secret_key = key
        state.sign_outgoing = True
        state.link_id = link_id
        state.timestamp = max(int((time.time() - EPOCH_2015) * 100_000), 0)
        state.allow_unsigned_callback = self._unsigned
        mav.check_signature = lambda buffer, system, component: self._check(mav, buffer, system, component)

    def _unsigned(self, _mav: Any, _message_id: int) -> bool:
        if self._signature_failed:
            self._signature_failed = False
        else:
            self.refused["unsigned"] += 1
        return False

    def _check(self, mav: Any, buffer: bytearray, system: int, component: int) -> bool:
        """Verify first, then advance the stream's timestamp (replacing pymavlink's check)."""
        state = mav.signing
        low, high = _TIMESTAMP.unpack(bytes(buffer[-12:-6]))
        timestamp = low + (high << 32)
        expected = hashlib.sha256(state.secret_key + bytes(buffer[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(buffer[-6:])):
            self.refused["bad_signature"] += 1
            self._signature_failed = True
            return False
        stream = (buffer[-13], system, component)
        last = state.stream_timestamps.get(stream)
        if (last is not None and timestamp <= last) or (
            last is None and timestamp + NEW_STREAM_SLACK < state.timestamp
        ):
            self.refused["replayed"] += 1
            self._signature_failed = True
            return False
        state.stream_timestamps[stream] = timestamp
        state.timestamp = max(state.timestamp, timestamp)
        self.accepted += 1
        return True
