"""Conversions: MAVLink telemetry logs (.tlog) to and from MCAP, and recovery of damaged MCAP files.

A .tlog (MAVProxy, QGroundControl, Mission Planner) is a plain sequence of records, each an 8-byte
big-endian unsigned count of microseconds since the Unix epoch followed by one MAVLink 1 or 2 wire
frame.

* :func:`import_tlog` decodes every frame with pymavlink (ardupilotmega dialect) to the same topics
  a SITL recording has (``/mavlink/<sysid>/<compid>/<MSGNAME>``, ``_dir`` = "in": a tlog does not
  say who sent what) and keeps every frame on ``/mavlink/raw/in``. Log time = tlog time minus the
  first record's time; publish time = the tlog time itself (ns since the epoch), so the tlog can be
  rebuilt exactly. The first record's epoch time is in the ``perchlink.import`` metadata record.
  As for DataFlash and ULog imports, flight-mode changes (vehicle HEARTBEATs), STATUSTEXT and
  parameter changes become ``/sim/event`` events, the parameters (PARAM_VALUE, first value) the
  ``perchlink.parameters`` record, the vehicle and firmware (STATUSTEXT) ``perchlink.import`` entries.
  Frames of unknown message ids are kept raw and counted; frames with a bad CRC are dropped and
  counted; bytes that do not parse are skipped (the reader resynchronises on the next record).
* :func:`import_log` chooses the importer by the file's content (:mod:`.formats`): tlog
  (:func:`import_tlog`), DataFlash binary or text (:mod:`.dataflash`), PX4 ULog (:mod:`.ulog`).
* :func:`export_tlog` writes the raw frames of a recording back out as a .tlog, in file order.
* :func:`recover` copies everything readable from a damaged or unfinished MCAP file into a new,
  complete, indexed one.
"""

from __future__ import annotations

import json
import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from ..errors import InputError
from . import schemas as S
from .mcap_sink import McapSink
from .reader import LogError, read_log

_TS = struct.Struct(">Q")
_DAY_US = 86_400 * 10**6
_EPOCH_MIN_US, _EPOCH_MAX_US = 946_684_800 * 10**6, 4_102_444_800 * 10**6  # 2000 .. 2100


@dataclass
class TlogStats:
    records: int = 0  #: complete records found
    decoded: int = 0  #: frames decoded to a topic
    unknown: dict[int, int] = field(default_factory=dict)  #: message id -> frames kept raw only
    bad_crc: int = 0  #: frames dropped for a bad CRC
    bad_frames: int = 0  #: frames pymavlink refused for another reason (dropped)
    skipped_bytes: int = 0  #: bytes between records that did not parse
    truncated_tail: int = 0  #: bytes of an incomplete last record
    mavlink1: int = 0
    mavlink2: int = 0
    signed: int = 0
    time_went_back: int = 0  #: records stamped before the first one (log time clamped to 0)
    link_lost: int = 0  #: frames missing according to the MAVLink header sequence numbers
    first_us: int | None = None
    last_us: int | None = None

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["unknown"] = {str(k): v for k, v in sorted(self.unknown.items())}
        d["unknown_total"] = sum(self.unknown.values())
        return d


def _frame_len(data: bytes, p: int) -> int | None:
    """Length of the MAVLink frame starting at ``p``, or None if no frame starts there."""
    magic = data[p]
    if magic == 0xFD:
        if p + 3 > len(data):
            return -1
        return 12 + data[p + 1] + (13 if data[p + 2] & 0x01 else 0)
    if magic == 0xFE:
        if p + 2 > len(data):
            return -1
        return 8 + data[p + 1]
    return None


def iter_tlog(data: bytes, stats: TlogStats) -> Iterator[tuple[int, bytes]]:
    """(timestamp in us since the epoch, frame) of every complete record of a tlog's bytes."""
    n = len(data)
    pos = 0
    prev: int | None = None
    while pos + 8 < n:
        (ts,) = _TS.unpack_from(data, pos)
        flen = _frame_len(data, pos + 8)
        plausible = (_EPOCH_MIN_US <= ts <= _EPOCH_MAX_US) if prev is None else abs(ts - prev) <= _DAY_US
        if flen is None or not plausible:
            q = _resync(data, pos + 1, prev)
            if q is None:
                stats.skipped_bytes += n - pos
                return
            stats.skipped_bytes += q - pos
            pos = q
            continue
        end = pos + 8 + flen
        if flen < 0 or end > n:
            stats.truncated_tail = n - pos
            return
        prev = ts
        stats.records += 1
        yield ts, data[pos + 8:end]
        pos = end
    if pos < n:
        stats.truncated_tail = n - pos


def _resync(data: bytes, start: int, prev: int | None) -> int | None:
    n = len(data)
    for q in range(start, n - 9):
        if data[q + 8] not in (0xFD, 0xFE):
            continue
        (ts,) = _TS.unpack_from(data, q)
        if (abs(ts - prev) <= _DAY_US) if prev is not None else (_EPOCH_MIN_US <= ts <= _EPOCH_MAX_US):
            return q
    return None


def _mavlink():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


def import_tlog(src: str | os.PathLike, dst: str | os.PathLike, *, on_close=()) -> dict:
    """Convert a .tlog to an MCAP recording; returns the statistics (also written as metadata)."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise InputError("tlog not found", file=src)
    if src.resolve() == dst.resolve():
        raise InputError("the output would overwrite the input", file=dst)
    data = src.read_bytes()
    if not data:
        raise InputError("empty file, not a tlog", file=src)
    from .formats import DESCRIPTION, _is_tlog, sniff

    kind = sniff(data[:65536])
    if kind is not None and kind != "tlog":
        raise InputError(f"not a tlog: its content is {DESCRIPTION[kind]} (import it with --format auto)",
                         file=src)
    if kind is None and not _is_tlog(data[:65536]):
        raise InputError("not a tlog: the start of the file does not parse as tlog records (8-byte "
                         "big-endian microsecond time, then a MAVLink frame, per record)", file=src)
    dialect = _mavlink()
    mav = dialect.MAVLink(None)
    mav.robust_parsing = True
    stats = TlogStats()
    first = next(iter_tlog(data, TlogStats()), None)
    if first is None:
        raise InputError("no MAVLink record found: not a tlog (8-byte big-endian microsecond time, "
                         "then a MAVLink frame, per record)", file=src)
    types: dict[type, S.MavlinkType] = {}
    topics: dict[tuple[type, int, int], str] = {}
    seqs: dict[str, int] = {}
    link_seq: dict[tuple[int, int], int] = {}
    raw_topic = S.RAW_TOPICS["in"]
    t0 = first[0]
    meta = {"perchlink": {"source": "tlog import", "source_file": src.name},
            "perchlink.import": {"source_file": src.name, "first_epoch_us": str(t0),
                                 "first_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0 / 1e6)),
                                 "log_time": "tlog time minus first_epoch_us"}}
    sink = McapSink(dst, metadata=meta, flush_interval_s=None, flush_thread=False, on_close=on_close)
    ev = _TlogEvents(sink)
    try:
        for ts, frame in iter_tlog(data, stats):
            try:
                msg = mav.decode(bytearray(frame))
            except Exception as e:  # noqa: BLE001 - pymavlink raises MAVError and struct errors
                if "CRC" in str(e):
                    stats.bad_crc += 1
                else:
                    stats.bad_frames += 1
                continue
            if stats.first_us is None:
                stats.first_us = ts
            stats.last_us = ts
            if frame[0] == 0xFD:
                stats.mavlink2 += 1
                if frame[2] & 0x01:
                    stats.signed += 1
            else:
                stats.mavlink1 += 1
            key_link = (msg.get_srcSystem(), msg.get_srcComponent())
            s = msg.get_seq()
            last = link_seq.get(key_link)
            if last is not None and s != last:  # equal: a repeated frame, not a loss
                stats.link_lost += (s - last - 1) % 256
            link_seq[key_link] = s
            dt = ts - t0
            if dt < 0:
                stats.time_went_back += 1
                dt = 0
            t = dt / 1e6
            pub = ts * 1000
            cls = type(msg)
            info = types.get(cls)
            if info is None and cls not in types:
                info = types[cls] = S.mavlink_type(cls)
            if info is None:
                mid = _msgid(frame)
                stats.unknown[mid] = stats.unknown.get(mid, 0) + 1
            else:
                key = (cls, key_link[0], key_link[1])
                topic = topics.get(key)
                if topic is None:
                    topic = topics[key] = f"/mavlink/{key[1]}/{key[2]}/{info.name}"
                p = info.payload(msg)
                n = seqs.get(topic, 0)
                seqs[topic] = n + 1
                p["_seq"] = n
                p["_dir"] = "in"
                sink.write(topic, t, p, info.schema_name, publish_ns=pub)
                stats.decoded += 1
                if info.name in _TLOG_EVENTS:
                    ev.see(info.name, msg, p, t, pub)
            sink.write_raw(raw_topic, t, frame, publish_ns=pub,
                           metadata={"direction": "in", "source": "tlog"})
        result = stats.as_dict()
        result.update(source=str(src), output=str(dst), topics=len(seqs) + (1 if stats.records else 0),
                      source_format="tlog", vehicle=ev.vehicle, firmware=ev.firmware, parameters=len(ev.params),
                      parameter_changes=ev.changes, modes=ev.modes, events=ev.n)
        sink.add_metadata("perchlink.parameters", {k: repr(v) for k, v in ev.params.items()})
        sink.add_metadata("perchlink.import", {**meta["perchlink.import"], "source_format": "tlog",
                                               "vehicle": ev.vehicle, "firmware": ev.firmware,
                                               "modes": json.dumps([[round(t, 6), m] for t, m in ev.modes]),
                                               **{k: json.dumps(v) if isinstance(v, dict) else str(v)
                                                  for k, v in stats.as_dict().items()}})
    finally:
        sink.close()
    return result


def import_log(src: str | os.PathLike, dst: str | os.PathLike, fmt: str = "auto", *, foxglove=None,
               aircraft=None) -> dict:
    """Convert a flight log to MCAP, choosing the reader by content (``fmt`` = ``auto``, ``tlog``,
    ``dataflash`` or ``ulog``: a file that is not what ``fmt`` says is refused with the reason).
    Returns the importer's statistics with ``source_format`` set, and under ``foxglove`` what the
    Foxglove topics were derived from (attitude, position; see :mod:`perchlink.recording.foxglove`):
    ``foxglove`` = True / False / None (the process default); ``aircraft`` (an Aircraft) is drawn in the
    3-D scene at its default configuration (without one: the body frame and the cg only)."""
    from .foxglove import make_layer, write_flight_topics

    return _import(src, dst, fmt, make_layer(foxglove, aircraft), write_flight_topics)


def _import(src, dst, fmt: str, layer, write_flight_topics) -> dict:
    from .formats import check_format

    src, dst = Path(src), Path(dst)
    kind = check_format(src, fmt)
    if kind == "mcap":
        raise InputError("already an MCAP recording: nothing to import (use it as it is, or 'log recover')",
                         file=src)
    if dst.exists() and src.resolve() == dst.resolve():
        raise InputError("the output would overwrite the input", file=dst)
    fox: dict = {}

    def add_foxglove(sink) -> None:
        try:
            fox.update(write_flight_topics(sink, layer) or {})
        except Exception as e:  # noqa: BLE001 - the import itself stands; say why the 3-D topics are missing
            fox["error"] = f"Foxglove topics not written: {type(e).__name__}: {e}"

    hooks = [add_foxglove] if layer is not None else []
    if kind == "tlog":
        res = import_tlog(src, dst, on_close=hooks)
        res["source_format"] = "tlog"
    elif kind == "ulog":
        from .ulog import import_ulog

        res = import_ulog(src, dst, on_close=hooks)
    else:
        from . import dataflash

        if kind == "dataflash_bin":
            res = dataflash.import_dataflash_bin(src, dst, on_close=hooks)
        else:
            res = dataflash.import_dataflash_text(src, dst, on_close=hooks)
    if layer is not None:
        res["foxglove"] = fox
    return res


_TLOG_EVENTS = frozenset(("HEARTBEAT", "STATUSTEXT", "PARAM_VALUE"))


class _TlogEvents:
    """Events and identity from a tlog's messages, as the DataFlash and ULog imports give them: flight-mode
    changes of every vehicle (non-GCS HEARTBEAT sources), STATUSTEXT, parameters (PARAM_VALUE: first
    value -> ``perchlink.parameters``, later different values -> ``parameter`` events)."""

    def __init__(self, sink: McapSink):
        self.sink = sink
        self.n = 0
        self.mode: dict[tuple[int, int], int] = {}
        self.modes: list[tuple[float, str]] = []
        self.params: dict[str, float] = {}
        self.current: dict[str, float] = {}
        self.changes = 0
        self.vehicle = ""
        self.firmware = ""

    def event(self, t: float, pub: int, kind: str, text: str, **fields) -> None:
        p = {"kind": kind, "text": text, **fields, "_seq": self.n}
        self.n += 1
        self.sink.write(S.EVENT_TOPIC, t, p, S.SCHEMA_EVENT, publish_ns=pub)

    def see(self, name: str, msg, p: dict, t: float, pub: int) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if name == "HEARTBEAT":
            if p["type"] == 6 or p["autopilot"] == 8:  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
                return
            if not self.vehicle:
                from pymavlink import mavutil

                enums = mavutil.mavlink.enums
                ty, ap = enums["MAV_TYPE"].get(p["type"]), enums["MAV_AUTOPILOT"].get(p["autopilot"])
                names = [e.name.split("_", 2)[-1] if e is not None else "?" for e in (ap, ty)]
                self.vehicle = f"{names[0]} ({names[1]})"
            cm = p["custom_mode"]
            if self.mode.get(src) != cm:
                from pymavlink import mavutil

                self.mode[src] = cm
                label = mavutil.mode_string_v10(msg)
                self.modes.append((t, label))
                self.event(t, pub, "mode", f"mode {label} ({cm})", mode=label, mode_number=cm, system=src[0],
                           component=src[1])
        elif name == "STATUSTEXT":
            text = p.get("text", "")
            if not self.firmware and text.startswith(("ArduPlane", "ArduCopter", "ArduRover", "ArduSub", "PX4")):
                self.firmware = text
            self.event(t, pub, "message", text, severity=p.get("severity"), system=src[0], component=src[1])
        elif name == "PARAM_VALUE":
            pid, v = p.get("param_id", ""), p.get("param_value")
            old = self.current.get(pid)
            if old is None:
                self.params[pid] = self.current[pid] = v
            elif old != v and not (v != v and old != old):
                self.current[pid] = v
                self.changes += 1
                self.event(t, pub, "parameter", f"{pid} = {v:g} (was {old:g})", name=pid, value=v, old_value=old)


def _msgid(frame: bytes) -> int:
    if frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5]


def export_tlog(src: str | os.PathLike, dst: str | os.PathLike, direction: str | None = None) -> dict:
    """Write the raw MAVLink frames of a recording as a .tlog (publish time as the tlog time)."""
    log = read_log(src)
    if not any(c.message_encoding == S.RAW_ENCODING for c in log.channels.values()):
        raise LogError("no raw MAVLink channel (/mavlink/raw/...) to rebuild a tlog from", file=src)
    dst = Path(dst)
    n = nbytes = 0
    with open(dst, "wb") as f:
        for _t, pub, _d, frame in log.iter_raw(direction):
            f.write(_TS.pack(pub // 1000))
            f.write(frame)
            n += 1
            nbytes += 8 + len(frame)
    return {"source": str(src), "output": str(dst), "frames": n, "bytes": nbytes,
            "truncated_source": log.truncated, "warnings": list(log.warnings)}


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> dict:
    """Copy everything readable from ``src`` into a complete, indexed MCAP file ``dst``.

    Messages keep their channel, sequence number, log and publish times and data. If ``src`` had no
    ``perchlink.summary`` record one is rebuilt (``closed_cleanly`` = "false"); a
    ``perchlink.recovered`` record says where the data came from and what was lost."""
    from mcap.writer import LIBRARY_IDENTIFIER, Writer

    src, dst = Path(src), Path(dst)
    if dst.exists() and src.exists() and src.resolve() == dst.resolve():
        raise InputError("the output would overwrite the input", file=dst)
    log = read_log(src)
    counts = dict(log.topics)
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="", library=log.library or f"perchlink/{__version__}; {LIBRARY_IDENTIFIER}")
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        for cid, ch in sorted(log.channels.items()):
            sid = 0
            if ch.schema_id:
                sc = log.schemas.get(ch.schema_id)
                if sc is None:
                    continue  # a channel whose schema was lost cannot be described
                if sc.id not in sids:
                    sids[sc.id] = w.register_schema(sc.name, sc.encoding, sc.data)
                sid = sids[sc.id]
            cids[cid] = w.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
        written = 0
        for cid, seq, lt, pt, data in log.iter_records():
            new = cids.get(cid)
            if new is not None:
                w.add_message(new, log_time=lt, data=bytes(data), publish_time=pt, sequence=seq)
                written += 1
        for name, md in log.metadata.items():
            w.add_metadata(name, md)
        if "perchlink.summary" not in log.metadata:
            w.add_metadata("perchlink.summary", {
                "message_counts": json.dumps(counts), "events": json.dumps(S._finite(log.events), default=str),
                "t_start": repr(log.t_start), "t_end": repr(log.t_end), "duration": repr(log.duration),
                "closed_cleanly": "false"})
        for name, blob in log.attachments.items():
            w.add_attachment(create_time=0, log_time=0, name=name,
                             media_type=log.attachment_media_types.get(name, "application/octet-stream"),
                             data=blob)
        report = {"source": str(src), "output": str(dst), "truncated": log.truncated,
                  "messages": written, "topics": counts, "duration": log.duration,
                  "bytes_read": log.bytes_read, "file_size": log.file_size,
                  "gaps": {k: [list(g) for g in v] for k, v in log.gaps.items()},
                  "warnings": list(log.warnings)}
        w.add_metadata("perchlink.recovered", {
            "source_file": src.name, "truncated": str(log.truncated).lower(), "messages": str(written),
            "bytes_read": str(log.bytes_read), "file_size": str(log.file_size),
            "warnings": json.dumps(log.warnings), "recovered_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ")})
        w.finish()
    return report
