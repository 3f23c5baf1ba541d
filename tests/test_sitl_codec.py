"""The SITL's MAVLink codec (perchlink.sitl.codec) against pymavlink: the same bytes for every message class
of the dialect, signed and unsigned, with the same sequence numbers and signing timestamps, and the direct
parse of HIL_ACTUATOR_CONTROLS equal to pymavlink's parser."""

from __future__ import annotations

import math
import os
import random

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402

from perchlink.sitl import codec  # noqa: E402
from perchlink.sitl.telemetry import mavlink  # noqa: E402

_INT = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
        "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
        "uint64_t": (0, 2**64 - 1)}


def _value(rng, t: str, n: int):
    if t == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, max(n, 1) + 1)))
    base = next((k for k in sorted(_INT, key=len, reverse=True) if t.startswith(k)), t)

    def one():
        if base in ("float", "double"):
            return rng.choice([0.0, rng.uniform(-1e4, 1e4), math.nan, -0.0, 1e-3])
        lo, hi = _INT[base]
        return rng.choice([0, lo, hi, rng.randrange(lo, hi + 1)])
    return [one() for _ in range(n)] if n else one()


def _message(cls, rng, zero_tail: bool = False):
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    vals = [_value(rng, t, lengths.get(f, 0)) for f, t in zip(cls.fieldnames, cls.fieldtypes)]
    if zero_tail:  # trailing zeros in the payload (MAVLink 2 truncates them)
        last = cls.ordered_fieldnames[-1]
        k = cls.fieldnames.index(last)
        n = lengths.get(last, 0)
        vals[k] = b"" if cls.fieldtypes[k] == "char" else ([0] * n if n else 0)
    return cls(*vals)


def _classes():
    return sorted({c for c in mavlink.mavlink_map.values()}, key=lambda c: c.id)


@pytest.mark.parametrize("signed", [False, True])
def test_frames_are_pymavlinks_bytes_for_every_message(signed):
    rng = random.Random(7)
    key = bytes(range(32))
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ours = codec.Channel(None, srcSystem=1, srcComponent=1)
    sent = []
    ours.file = type("W", (), {"write": lambda self, b: sent.append(bytes(b))})()
    for m in (ref, ours):
        m.signing.link_id = 3
        if signed:
            m.signing.secret_key = key
            m.signing.sign_outgoing = True
            m.signing.timestamp = 123456789
    n = 0
    for cls in _classes():
        for zero_tail in (False, True):
            msg = _message(cls, random.Random(rng.random()), zero_tail)
            twin = _message(cls, random.Random(0), zero_tail)
            twin.__dict__.update(msg.__dict__)
            want = msg.pack(ref)
            ref.seq = (ref.seq + 1) % 256
            ours.send(twin)
            assert sent[-1] == want, cls.msgname
            assert bytes(twin.get_msgbuf()) == want and twin.get_seq() == msg.get_seq()
            assert twin.get_srcSystem() == 1 and twin.get_crc() == msg.get_crc()
            assert twin.get_payload() == msg.get_payload()
            n += 1
    assert ours.seq == ref.seq == n % 256 and ours.total_packets_sent == n
    assert ours.signing.timestamp == ref.signing.timestamp == (123456789 + n if signed else 0)
    # and pymavlink reads every frame back
    rd = mavlink.MAVLink(None)
    rd.robust_parsing = False
    for b in sent[:50]:
        assert rd.decode(bytearray(b)).get_msgId() >= 0


def test_hil_actuator_controls_parsed_as_pymavlink_does():
    rng = random.Random(3)
    dec = mavlink.MAVLink(None)
    for signed in (False, True):
        tx = mavlink.MAVLink(None, srcSystem=rng.randrange(1, 255), srcComponent=rng.randrange(1, 255))
        if signed:
            tx.signing.secret_key, tx.signing.sign_outgoing, tx.signing.link_id = bytes(32), True, 2
        for k in range(200):
            ctl = [rng.choice([math.nan, 0.0, rng.uniform(-1, 1)]) for _ in range(16)]
            if k % 5 == 0:
                ctl = [0.0] * 16  # a short payload (trailing zeros cut)
            m = mavlink.MAVLink_hil_actuator_controls_message(rng.choice([0, rng.randrange(2**63)]), ctl,
                                                              rng.choice([0, 129]), rng.choice([0, 1]))
            raw = bytes(m.pack(tx))
            tx.seq = (tx.seq + 1) % 256
            a, b = dec.decode(bytearray(raw)), codec.parse_hil_actuator_controls(raw)
            assert type(a) is type(b)
            for f in a.fieldnames:
                va, vb = getattr(a, f), getattr(b, f)
                assert repr(va) == repr(vb), f  # NaN-safe, and a list where pymavlink gives one
            assert (b.get_seq(), b.get_srcSystem(), b.get_srcComponent()) == (a.get_seq(), a.get_srcSystem(),
                                                                               a.get_srcComponent())
            assert bytes(b.get_msgbuf()) == raw and b.get_payload() == a.get_payload() and b.get_crc() == a.get_crc()
            assert b._signed == a._signed
    bad = bytearray(raw)
    bad[12] ^= 0x40
    with pytest.raises(mavlink.MAVError):
        dec.decode(bytearray(bad))
    with pytest.raises(codec.BadFrame, match="CRC"):
        codec.parse_hil_actuator_controls(bytes(bad))
    # other messages and odd frames are left to pymavlink's parser
    hb = bytes(mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3).pack(mavlink.MAVLink(None)))
    assert codec.parse_hil_actuator_controls(hb) is None
    assert codec.parse_hil_actuator_controls(raw[:-1]) is None
    m1 = mavlink.MAVLink(None)
    m1.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = bytes(mavlink.MAVLink_hil_actuator_controls_message(0, [0.0] * 16, 0, 0).pack(m1, force_mavlink1=True))
    assert codec.parse_hil_actuator_controls(v1) is None
