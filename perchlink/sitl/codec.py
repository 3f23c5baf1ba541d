"""The SITL's MAVLink 2 codec: one framing for every message it sends, and a direct parse of the
lockstep frame (HIL_ACTUATOR_CONTROLS).

pymavlink's ``MAVLink.send`` builds a header object, a bytearray and a CRC object per message; the
SITL sends a few thousand messages per simulated second. :class:`Channel` is a ``pymavlink`` MAVLink
object (its sequence number, signing state, callbacks and counters are pymavlink's own) whose
``send`` frames the message with one precompiled payload packer per message class (built from the
class's own field order, ``struct`` format and CRC_EXTRA), ``fastcrc``'s CRC-16/MCRF4XX (as pymavlink
uses when it is installed) and the same signature (SHA-256 over key and frame, link id and a 48-bit
timestamp that counts up per signed message). The bytes are pymavlink's, byte for byte (tested
against ``msg.pack`` for every message class of the dialect, signed and unsigned); the message object
is left packed as pymavlink leaves it (``get_msgbuf``, ``get_seq``, ``get_srcSystem``...).

:func:`parse_hil_actuator_controls` reads HIL_ACTUATOR_CONTROLS straight from its frame (CRC checked
with CRC_EXTRA, a short MAVLink 2 payload zero-extended) into the pymavlink message pymavlink's
parser would give; anything else goes through pymavlink's parser.
"""

from __future__ import annotations

import hashlib
import struct

from .telemetry import mavlink

try:  # pymavlink uses fastcrc when it is installed; so does this module
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - the slow path: pymavlink's own CRC object
    _mcrf4xx = None

_HEAD2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, msgid low 16, high 8
_CRC = struct.Struct("<H")
_SIG_HEAD = struct.Struct("<BQ")  # link id, timestamp (the first 7 bytes: id + 48-bit timestamp)
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED


def x25(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` continuing from ``crc`` (MAVLink's X.25 checksum)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data, crc)
    c = mavlink.x25crc()
    c.crc = crc
    c.accumulate(data)
    return c.crc


_Header = mavlink.MAVLink_header


def _header(msgid: int, incompat: int, compat: int, mlen: int, seq: int, sysid: int, comp: int):
    """A pymavlink MAVLink_header with these fields (its attributes set directly: what its __init__ sets)."""
    h = _Header.__new__(_Header)
    h.__dict__ = {"mlen": mlen, "seq": seq, "srcSystem": sysid, "srcComponent": comp, "msgId": msgid,
                  "incompat_flags": incompat, "compat_flags": compat}
    return h


def _payload_packer(cls):
    """``f(msg) -> payload bytes`` for one message class: its fields in wire order (char fields as the raw
    bytes pymavlink keeps, arrays element by element), packed by the class's own Struct: the arguments
    pymavlink's generated ``pack`` passes, in the same order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    args = []
    for f in cls.ordered_fieldnames:
        n = lengths.get(f, 0)
        if types[f] == "char":
            args.append(f"m._{f}_raw")
        elif n:
            args.extend(f"m.{f}[{i}]" for i in range(n))
        else:
            args.append(f"m.{f}")
    return eval(f"lambda m: _p({', '.join(args)})", {"_p": cls.unpacker.pack})  # noqa: S307 - names from pymavlink


class _Layout:
    __slots__ = ("payload", "crc_extra", "msgid")

    def __init__(self, cls):
        self.payload = _payload_packer(cls)
        self.crc_extra = bytes([cls.crc_extra])
        self.msgid = cls.id


_LAYOUTS: dict[type, _Layout] = {}


def layout(cls) -> _Layout:
    lay = _LAYOUTS.get(cls)
    if lay is None:
        lay = _LAYOUTS[cls] = _Layout(cls)
    return lay


def frame(mav, msg) -> bytes:
    """``msg`` framed as MAVLink 2 on channel ``mav`` (its sequence number, system and component ids,
    signing): the bytes ``msg.pack(mav)`` returns, with the same effects on ``msg`` (packed: its header,
    payload, CRC and buffer set) and on the signing timestamp. The caller advances ``mav.seq``."""
    lay = _LAYOUTS.get(type(msg)) or layout(type(msg))
    full = lay.payload(msg)
    # MAVLink 2 drops the payload's trailing zeros (one byte at least stays)
    payload = full.rstrip(b"\x00") or full[:1]
    plen = len(payload)
    sg = mav.signing
    signed = sg.sign_outgoing
    mid = lay.msgid
    flags = _SIGNED if signed else 0
    seq, sysid, comp = mav.seq, mav.srcSystem, mav.srcComponent
    body = _HEAD2.pack(0xFD, plen, flags, 0, seq, sysid, comp, mid & 0xFFFF, mid >> 16) + payload
    crc = x25(body[1:] + lay.crc_extra)
    buf = body + _CRC.pack(crc)
    if signed:
        buf += _SIG_HEAD.pack(sg.link_id, sg.timestamp)[:7]
        buf += hashlib.sha256(sg.secret_key + buf).digest()[:6]
        sg.timestamp += 1
    msg._payload = payload
    msg._header = _header(mid, flags, 0, plen, seq, sysid, comp)
    msg._crc = crc
    msg._msgbuf = bytearray(buf)
    return buf


class Channel(mavlink.MAVLink):
    """A pymavlink MAVLink channel whose ``send`` frames with :func:`frame` (the same bytes and effects as
    pymavlink's ``send``: sequence number, counters, the send callback)."""

    def send(self, mavmsg, force_mavlink1: bool = False) -> None:
        if force_mavlink1:  # not used by the SITL (MAVLink 2 only): pymavlink's own framing
            return super().send(mavmsg, force_mavlink1=True)
        buf = frame(self, mavmsg)
        self.file.write(buf)
        self.seq = (self.seq + 1) % 256
        self.total_packets_sent += 1
        self.total_bytes_sent += len(buf)
        if self.send_callback is not None:
            self.send_callback(mavmsg, *self.send_callback_args, **self.send_callback_kwargs)


# ------------------------------------------------------------------ the lockstep frame, parsed directly

_HIL = mavlink.MAVLink_hil_actuator_controls_message
_HIL_ID = _HIL.id
_HIL_LEN = _HIL.unpacker.size
_HIL_CRC_EXTRA = bytes([_HIL.crc_extra])
_HIL_UNPACK = _HIL.unpacker.unpack
_ZEROS = bytes(_HIL_LEN)
_HIL_DICT = dict(_HIL(0, [0.0] * 16, 0, 0).__dict__)  # a constructed message's attributes, fields overwritten


class BadFrame(Exception):
    """A HIL_ACTUATOR_CONTROLS frame whose CRC does not match."""


def parse_hil_actuator_controls(frame_bytes: bytes):
    """The HIL_ACTUATOR_CONTROLS message of one whole MAVLink 2 frame (as :func:`.links.split_frames` cuts
    them), or None when the frame is something else (or not a plain one: let pymavlink's parser read it).
    Raises :class:`BadFrame` on a CRC mismatch. The message is the one pymavlink's parser returns: the same
    field values (controls a list), header (sequence, system, component) and buffer (its parser,
    given no signing key, as the adapter's is)."""
    f = frame_bytes
    if len(f) < 12 or f[0] != 0xFD or f[7] != (_HIL_ID & 0xFF) or f[8] != (_HIL_ID >> 8) or f[9] != 0:
        return None
    plen = f[1]
    if plen > _HIL_LEN or f[3] != 0 or len(f) != 12 + plen + (13 if f[2] & _SIGNED else 0):
        return None
    crc = x25(f[1:10 + plen] + _HIL_CRC_EXTRA)
    if crc != f[10 + plen] | (f[11 + plen] << 8):
        raise BadFrame("invalid MAVLink CRC")
    payload = f[10:10 + plen]
    v = _HIL_UNPACK(payload + _ZEROS[plen:] if plen < _HIL_LEN else payload)
    buf = bytearray(f)
    # the attributes _HIL(time_usec, controls, mode, flags) and pymavlink's parser set (wire order: time_usec,
    # flags, controls[16], mode); _signed False as that parser's without a key (the adapter checks signatures)
    d = dict(_HIL_DICT)
    d.update(_header=_header(_HIL_ID, f[2], f[3], plen, f[4], f[5], f[6]), _payload=buf[6:10 + plen],
             _msgbuf=buf, _crc=crc, time_usec=v[0], controls=list(v[2:18]), mode=v[18], flags=v[1])
    msg = _HIL.__new__(_HIL)
    msg.__dict__ = d
    return msg


__all__ = ["Channel", "frame", "layout", "x25", "parse_hil_actuator_controls", "BadFrame"]
