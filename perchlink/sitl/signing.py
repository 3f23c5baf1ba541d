"""MAVLink 2 signing: the key file, the signing clock, and the check of every received frame.

With a key, every outgoing frame is signed (pymavlink does that per link) and every received frame
must carry a correct signature with a timestamp newer than the last one of its stream (link id,
system, component); a new stream more than a minute old is a replay. See docs/sitl.md.
"""

from __future__ import annotations

import hashlib
import os
import time

from ..errors import InputError

SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 us from here


def load_signing_key(path: str | os.PathLike) -> bytes:
    """The 32-byte MAVLink 2 signing key from a key file.

    The file holds either exactly 64 hexadecimal characters (the key itself) or a passphrase; the
    key of a passphrase is ``sha256(passphrase)``, as MAVProxy's ``signing key PASSPHRASE``.
    Leading and trailing whitespace (the final newline) is ignored.
    """
    try:
        text = open(path, "rb").read()
    except OSError as e:
        raise InputError(f"cannot read the signing key: {e.strerror}", file=path) from None
    s = text.strip()
    if not s:
        raise InputError("the signing key file is empty", file=path)
    if len(s) == 64 and all(c in b"0123456789abcdefABCDEF" for c in s):
        return bytes.fromhex(s.decode())
    return hashlib.sha256(s).digest()


def signing_timestamp_now() -> int:
    """Wall clock in MAVLink signing units (10 us since 2015-01-01)."""
    return int((max(time.time(), SIGNING_EPOCH) - SIGNING_EPOCH) * 1e5)


class SigningMixin:
    """The check of received signatures, for :class:`~perchlink.sitl.adapter.MavlinkAdapter`.

    Uses the adapter's ``key`` (32 bytes), ``links`` and ``_stream_ts`` (last timestamp per stream).
    """

    def _check_signature(self, frame: bytes) -> str | None:
        if frame[0] != 0xFD or not frame[2] & 0x01:
            return "unsigned"
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        key = (frame[-13], frame[5], frame[6])  # link id, system, component
        last = self._stream_ts.get(key)
        if last is not None and ts <= last:
            return "replay"
        if last is None and ts + 60 * 100000 < signing_timestamp_now():
            return "replay"  # a new stream more than a minute old: a recording played back
        if len(self._stream_ts) > 4096:
            self._stream_ts.clear()
        self._stream_ts[key] = ts
        for link in self.links:
            if ts > link.mav.signing.timestamp:
                link.mav.signing.timestamp = ts
        return None


__all__ = ["load_signing_key", "signing_timestamp_now", "SIGNING_EPOCH", "SigningMixin"]
