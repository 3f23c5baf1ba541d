"""What a telemetry replay sends: the MAVLink frames of a recording, in order, with their log times.

:func:`load_source` reads a perchlink MCAP log or a ``.tlog`` (MAVProxy, QGroundControl: each
message is an 8-byte big-endian timestamp in microseconds since the Unix epoch followed by the raw
MAVLink 1 or 2 frame) into a :class:`ReplaySource`: one compact table of frames (log time, bytes,
message id, source system and component).

An imported DataFlash or ULog flight (``/ardupilot/*``, ``/px4/*`` topics and no MAVLink) is
re-sent as the telemetry its vehicle would have sent (:mod:`perchlink.replay.synth`: HEARTBEAT with
the flight mode, ATTITUDE, VFR_HUD, GLOBAL_POSITION_INT, GPS_RAW_INT, SERVO_OUTPUT_RAW,
STATUSTEXT), counted in :attr:`ReplaySource.synthesized`.

From a perchlink MCAP log only the outgoing stream (vehicle -> GCS) is kept: the raw frames of the
``/mavlink/raw/out`` channel byte for byte, plus decoded-only messages (``/mavlink/<sys>/<comp>/<NAME>``
with ``_dir`` "out" and no raw frame at the same log time) re-packed as MAVLink 2 with their recorded
system and component ids. From a tlog every frame is kept except those sent by a ground station (a
source whose HEARTBEAT says ``MAV_TYPE_GCS``), unless ``all_sources``. What cannot be re-sent is
counted in :attr:`ReplaySource.not_resendable` (name -> (count, reason)), never dropped silently.
"""

from __future__ import annotations

import math
import mmap
import os
import re
import struct
from array import array
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import InputError

MAGIC_V2, MAGIC_V1 = 0xFD, 0xFE
HEARTBEAT_ID = 0
_TS = struct.Struct(">Q")
#: A tlog timestamp must lie between 1990 and 2100 (microseconds since the Unix epoch).
_TS_MIN, _TS_MAX = 631_152_000 * 10**6, 4_102_444_800 * 10**6
_MAV_TOPIC = re.compile(r"^/mavlink/(\d+)/(\d+)/([A-Za-z0-9_]+)$")
_BY_NAME = {cls.msgname: cls for cls in mavlink.mavlink_map.values()}
#: MCAP log times above this are wall-clock (Unix epoch) times, not simulation times.
_EPOCH_LOG_TIME_S = 1e6


def msg_name(msgid: int) -> str:
    cls = mavlink.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else f"MSG_ID_{msgid}"


def frame_header(buf, p: int = 0) -> tuple[int, int, int, int, int] | None:
    """(frame length, seq, sysid, compid, msgid) of the MAVLink frame starting at ``buf[p]``, or None
    if no complete frame starts there."""
    n = len(buf) - p
    if n < 8:
        return None
    magic = buf[p]
    if magic == MAGIC_V2:
        if n < 12:
            return None
        plen, incompat = buf[p + 1], buf[p + 2]
        total = 12 + plen + (13 if incompat & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        if total > n:
            return None
        msgid = buf[p + 7] | (buf[p + 8] << 8) | (buf[p + 9] << 16)
        return total, buf[p + 4], buf[p + 5], buf[p + 6], msgid
    if magic == MAGIC_V1:
        total = 8 + buf[p + 1]
        if total > n:
            return None
        return total, buf[p + 2], buf[p + 3], buf[p + 4], buf[p + 5]
    return None


@dataclass
class Heartbeat:
    """The recorded vehicle as its HEARTBEAT describes it (what synthesized heartbeats carry)."""

    sysid: int
    compid: int
    type: int = mavlink.MAV_TYPE_GENERIC
    autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = mavlink.MAV_STATE_ACTIVE
    recorded: bool = True

    def message(self) -> mavlink.MAVLink_heartbeat_message:
        return mavlink.MAVLink_heartbeat_message(self.type, self.autopilot, self.base_mode, self.custom_mode,
                                                 self.system_status, 3)


@dataclass
class ReplaySource:
    """The frames of one recording, in replay order (log time non-decreasing).

    ``t`` are log seconds (perchlink MCAP: the recorded simulation time; tlog or wall-clock MCAP:
    seconds since the first message). Frame ``k`` is ``frame(k)``; ``msgid``, ``sysid``, ``compid``
    and ``repacked`` (1 = re-packed from a decoded message) are per-frame arrays.
    """

    path: Path
    kind: str  # "mcap" or "tlog"
    t: array = field(default_factory=lambda: array("d"))
    offsets: array = field(default_factory=lambda: array("q", [0]))
    blob: bytearray = field(default_factory=bytearray)
    msgid: array = field(default_factory=lambda: array("l"))
    sysid: array = field(default_factory=lambda: array("B"))
    compid: array = field(default_factory=lambda: array("B"))
    repacked: array = field(default_factory=lambda: array("B"))
    #: Wall-clock time (s since the Unix epoch) of log time 0, when known (tlogs).
    epoch0: float | None = None
    #: name -> (count, reason) of recorded messages that are not re-sent.
    not_resendable: dict[str, tuple[int, str]] = field(default_factory=dict)
    #: What was left out on purpose (direction "in", ground-station sources): description -> count.
    excluded: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    #: Messages made from a DataFlash/ULog import's flight data (no MAVLink in the log): name -> count.
    synthesized: dict[str, int] = field(default_factory=dict)
    #: The vehicle heartbeats are synthesized for, and the recorded heartbeats of it: (t, Heartbeat).
    vehicle: Heartbeat | None = None
    vehicle_heartbeats: list[tuple[float, Heartbeat]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)

    def frame(self, k: int) -> bytes:
        return bytes(self.blob[self.offsets[k]:self.offsets[k + 1]])

    def append(self, t: float, data: bytes, hdr: tuple[int, int, int, int, int], repacked: bool = False) -> None:
        self.t.append(t)
        self.blob += data
        self.offsets.append(len(self.blob))
        self.msgid.append(hdr[4])
        self.sysid.append(hdr[2])
        self.compid.append(hdr[3])
        self.repacked.append(1 if repacked else 0)

    @property
    def t_first(self) -> float:
        return self.t[0] if len(self.t) else 0.0

    @property
    def t_last(self) -> float:
        return self.t[-1] if len(self.t) else 0.0

    def counts(self) -> dict[str, int]:
        """Frames per message name."""
        c = Counter(self.msgid)
        return {msg_name(k): v for k, v in sorted(c.items(), key=lambda kv: msg_name(kv[0]))}

    def heartbeat_at(self, t: float) -> Heartbeat:
        """The vehicle's most recent recorded heartbeat at or before log time ``t`` (else its first)."""
        hb = self.vehicle_heartbeats
        if not hb:
            return self.vehicle  # type: ignore[return-value]
        lo, hi = 0, len(hb)
        while lo < hi:
            mid = (lo + hi) // 2
            if hb[mid][0] <= t:
                lo = mid + 1
            else:
                hi = mid
        return hb[max(lo - 1, 0)][1]

    def _note(self, name: str, reason: str, n: int = 1) -> None:
        c, _ = self.not_resendable.get(name, (0, reason))
        self.not_resendable[name] = (c + n, reason)


# ---------------------------------------------------------------------------- loading


def load_source(path: str | os.PathLike, *, all_sources: bool = False) -> ReplaySource:
    """Read a perchlink MCAP log or a tlog for replay. Anything else raises InputError."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file", file=p)
    if p.is_dir():
        raise InputError("is a directory, not a log file", file=p)
    try:
        with open(p, "rb") as f:
            head = f.read(8)
    except OSError as e:
        raise InputError(f"cannot open: {e.strerror or e}", file=p) from None
    if not head:
        raise InputError("empty file (0 bytes), not a recording", file=p)
    from ..recording.reader import MAGIC

    if head == MAGIC[:len(head)]:
        src = _load_mcap(p)
    else:
        src = _load_tlog(p, all_sources=all_sources)
    _find_vehicle(src, perchlink=src.kind == "mcap")
    return src


def _load_mcap(p: Path) -> ReplaySource:
    from ..recording import schemas as S
    from ..recording.reader import LogError, read_log

    try:
        log = read_log(p)
    except LogError as e:
        raise InputError(e.reason, file=p) from None
    src = ReplaySource(p, "mcap")
    src.warnings += log.warnings
    raw_cids = {cid: c.metadata.get("direction", "") for cid, c in log.channels.items()
                if c.message_encoding == S.RAW_ENCODING}
    decoded: dict[int, tuple[int, int, str]] = {}
    for cid, c in log.channels.items():
        m = _MAV_TOPIC.match(c.topic)
        if m and c.message_encoding == "json":
            decoded[cid] = (int(m.group(1)), int(m.group(2)), m.group(3))
    epoch = log.t_start > _EPOCH_LOG_TIME_S
    items: list[tuple[int, int, bytes, tuple, bool]] = []  # (t_ns, order, data, header, repacked)
    covered: Counter = Counter()
    bad_raw = 0
    n_in = 0
    order = 0
    if raw_cids:
        topics = sorted({log.channels[c].topic for c in raw_cids})
        for cid, _seq, lt, _pt, data in log.iter_records(topics):
            d = raw_cids.get(cid)
            if d is None:
                continue
            data = bytes(data)
            hdr = frame_header(data)
            if hdr is None or hdr[0] != len(data):
                bad_raw += 1
                continue
            covered[(hdr[2], hdr[3], hdr[4], lt)] += 1
            if d != "out":
                n_in += 1
                continue
            items.append((lt, order, data, hdr, False))
            order += 1
    if bad_raw:
        src._note("(malformed raw frame)", "not a complete MAVLink frame", bad_raw)
    # decoded messages without a raw frame at the same log time: re-pack the outgoing ones
    packers: dict[tuple[int, int], mavlink.MAVLink] = {}
    if decoded:
        topics = sorted({log.channels[c].topic for c in decoded})
        for cid, _seq, lt, _pt, data in log.iter_records(topics):
            key = decoded.get(cid)
            if key is None:
                continue
            sysid, compid, name = key
            cls = _BY_NAME.get(name)
            k = (sysid, compid, cls.id if cls is not None else -1, lt)
            if covered[k] > 0:
                covered[k] -= 1
                continue
            try:
                payload = S.loads(data)
            except ValueError:
                src._note(name, "decoded message is not valid JSON")
                continue
            if payload.get("_dir", "out") != "out":
                n_in += 1
                continue
            if cls is None:
                src._note(name, "decoded-only message of a type unknown to the ardupilotmega dialect")
                continue
            try:
                msg = _message_from_payload(cls, payload)
                mav = packers.get((sysid, compid))
                if mav is None:
                    mav = packers[(sysid, compid)] = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
                buf = msg.pack(mav)
                mav.seq = (mav.seq + 1) % 256
            except Exception as e:  # noqa: BLE001 - any field that does not pack
                src._note(name, f"decoded-only message that does not re-pack ({type(e).__name__}: {e})")
                continue
            items.append((lt, order, buf, frame_header(buf), True))
            order += 1
    if n_in:
        src.excluded["received messages (direction 'in')"] = n_in
    items.sort(key=lambda it: (it[0], it[1]))
    t0_ns = items[0][0] if (epoch and items) else 0
    for lt, _o, data, hdr, rp in items:
        src.append((lt - t0_ns) / 1e9, data, hdr, rp)
    if epoch:
        src.epoch0 = t0_ns / 1e9
    if not len(src) and not items:
        from .synth import can_synthesize, synthesize

        if can_synthesize(log):
            frames, counts, notes = synthesize(log)
            for t, buf in frames:
                src.append(t, buf, frame_header(buf), True)
            src.synthesized = counts
            src.warnings += [f"made from the log's flight data: {n}" for n in notes]
    if not len(src):
        have = ", ".join(list(log.topics)[:12]) + (" ..." if len(log.topics) > 12 else "") or "none"
        raise InputError("no outgoing MAVLink messages to replay (a batch-simulation log has none: record a "
                         "SITL run, replay a tlog, or use --through-model); topics: " + have, file=p)
    return src


def _message_from_payload(cls, payload: dict):
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    args = {}
    for f in cls.fieldnames:
        if f not in payload:
            raise ValueError(f"field '{f}' missing")
        v = payload[f]
        t = types[f]
        if t == "char":
            v = (v or "").encode("utf-8")
        elif t in ("float", "double"):
            if lengths.get(f, 0):
                v = [math.nan if x is None else float(x) for x in v]
            else:
                v = math.nan if v is None else float(v)
        elif lengths.get(f, 0):
            v = [int(x) for x in v]
        else:
            v = int(v)
        args[f] = v
    return cls(**args)


def _load_tlog(p: Path, *, all_sources: bool) -> ReplaySource:
    src = ReplaySource(p, "tlog")
    size = p.stat().st_size
    with open(p, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        buf = memoryview(mm)
        try:
            _parse_tlog(src, buf, size, all_sources)
        finally:
            buf.release()
    return src


def _not_a_log(p: Path, why: str) -> InputError:
    return InputError(f"not a recording perchlink can replay: neither an MCAP file nor a MAVLink telemetry "
                      f"log (.tlog) ({why})", file=p)


def _parse_tlog(src: ReplaySource, buf, size: int, all_sources: bool) -> None:
    p = src.path
    pos = 0
    frames: list[tuple[int, int, int, int, int, int]] = []  # (ts_us, start, length, sys, comp, msgid)
    skipped_bytes, resyncs = 0, 0
    last_ts = None
    while pos + 8 < size:
        (ts,) = _TS.unpack_from(buf, pos)
        hdr = frame_header(buf, pos + 8)
        ok = hdr is not None and _TS_MIN <= ts <= _TS_MAX and (last_ts is None or abs(ts - last_ts) < 86_400 * 10**6)
        if not ok:
            if not frames:
                raise _not_a_log(p, f"no timestamped MAVLink frame at the start; it begins with {bytes(buf[:12])!r}")
            nxt = _resync(buf, pos + 1, size, last_ts)
            resyncs += 1
            if nxt is None:
                skipped_bytes += size - pos
                break
            skipped_bytes += nxt - pos
            pos = nxt
            continue
        frames.append((ts, pos + 8, hdr[0], hdr[2], hdr[3], hdr[4]))
        last_ts = ts
        pos += 8 + hdr[0]
    if pos < size and pos + 8 >= size and frames:
        skipped_bytes += size - pos
    if not frames:
        raise _not_a_log(p, "no timestamped MAVLink frame found")
    # The first frames must be real MAVLink (CRC checked), or this is some other binary file.
    checker = mavlink.MAVLink(None)
    checked = good = 0
    for _ts, start, length, _s, _c, msgid in frames[:50]:
        if msgid not in mavlink.mavlink_map:
            continue
        checked += 1
        try:
            checker.decode(bytearray(buf[start:start + length]))
            good += 1
        except Exception:  # noqa: BLE001 - a CRC or length failure
            pass
    if checked and good * 2 < checked:
        raise _not_a_log(p, f"only {good} of the first {checked} frames pass the MAVLink CRC check")
    if not checked and len(frames) < 3:
        raise _not_a_log(p, "no known MAVLink message in it")
    if skipped_bytes:
        src.warnings.append(f"{skipped_bytes} bytes that are not timestamped MAVLink frames were skipped "
                            f"({resyncs} resynchronisations)")
    gcs: set[tuple[int, int]] = set()
    if not all_sources:
        for _ts, start, length, s, c, msgid in frames:
            if msgid == HEARTBEAT_ID and (s, c) not in gcs:
                hb = _decode_heartbeat(bytes(buf[start:start + length]))
                if hb is not None and hb.type == mavlink.MAV_TYPE_GCS:
                    gcs.add((s, c))
    ts0 = frames[0][0]
    src.epoch0 = ts0 / 1e6
    t_prev = 0.0
    back = 0
    for ts, start, length, s, c, msgid in frames:
        if (s, c) in gcs:
            key = f"frames from ground station {s}/{c}"
            src.excluded[key] = src.excluded.get(key, 0) + 1
            continue
        t = (ts - ts0) / 1e6
        if t < t_prev:
            back = max(back, t_prev - t)
            t = t_prev
        t_prev = t
        src.append(t, bytes(buf[start:start + length]), (length, 0, s, c, msgid))
    if back > 1.0:
        src.warnings.append(f"timestamps go back by up to {back:.1f} s; those frames are replayed in file order")
    if not len(src):
        raise InputError("no vehicle messages to replay (every frame is from a ground station; "
                         "use --all-sources to replay them anyway)", file=p)


def _resync(buf, start: int, size: int, last_ts: int | None) -> int | None:
    """The next offset >= start where a plausible timestamp is followed by a complete frame."""
    for q in range(start, size - 9):
        if buf[q + 8] not in (MAGIC_V1, MAGIC_V2):
            continue
        (ts,) = _TS.unpack_from(buf, q)
        if not (_TS_MIN <= ts <= _TS_MAX):
            continue
        if last_ts is not None and abs(ts - last_ts) > 86_400 * 10**6:
            continue
        if frame_header(buf, q + 8) is not None:
            return q
    return None


def _decode_heartbeat(frame: bytes) -> Heartbeat | None:
    try:
        m = mavlink.MAVLink(None).decode(bytearray(frame))
    except Exception:  # noqa: BLE001 - damaged frame
        return None
    if m.get_type() != "HEARTBEAT":
        return None
    return Heartbeat(m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot, m.base_mode, m.custom_mode,
                     m.system_status)


def _find_vehicle(src: ReplaySource, *, perchlink: bool) -> None:
    """The vehicle heartbeats are synthesized for: the non-GCS heartbeat source with the most
    heartbeats (an autopilot preferred); without any heartbeat, the source with the most frames."""
    per_source: dict[tuple[int, int], list[tuple[float, Heartbeat]]] = {}
    for k in range(len(src)):
        if src.msgid[k] != HEARTBEAT_ID:
            continue
        hb = _decode_heartbeat(src.frame(k))
        if hb is None or hb.type == mavlink.MAV_TYPE_GCS:
            continue
        per_source.setdefault((hb.sysid, hb.compid), []).append((src.t[k], hb))
    if per_source:
        def rank(item):
            (s, c), hbs = item
            autopilot = hbs[0][1].autopilot != mavlink.MAV_AUTOPILOT_INVALID
            return (autopilot, len(hbs), -c)

        (_s, _c), hbs = max(per_source.items(), key=rank)
        src.vehicle_heartbeats = hbs
        src.vehicle = hbs[0][1]
        return
    c = Counter(zip(src.sysid, src.compid))
    (s, comp), _n = c.most_common(1)[0]
    vtype = mavlink.MAV_TYPE_FIXED_WING if perchlink else mavlink.MAV_TYPE_GENERIC
    src.vehicle = Heartbeat(s, comp, vtype, recorded=False)
