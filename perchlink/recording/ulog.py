"""PX4 ULog (``.ulg``) to MCAP, losslessly, read with PyPI ``pyulog``.

* Topic ``/px4/<topic>/<multi_id>`` for every logged uORB topic instance (``/px4/sensor_accel/0``,
  ``/px4/sensor_accel/1``, ...).
* Fields as pyulog names them (arrays flattened: ``accelerometer_m_s2[0]``; nested types with
  dots), values as pyulog's numpy arrays hold them (``bool`` as 0/1; padding fields dropped, as
  pyulog does), plus ``_seq``. JSON has no infinity: +-inf (PX4 uses it for "no limit") is written
  as null like NaN; the statistics count them per field (``infinite_values``).
* JSON Schema ``px4.<topic>`` from the log's own format definition: the C type of every field
  (the ULog format has no units; PX4 puts them in field names, e.g. ``_m_s2``, ``_rad``).
* Log time: the message's ``timestamp`` (us since the PX4 boot); the MCAP publish time is the same.
* Written in bulk: each topic's columns JSON-encoded at once (:func:`encode_rows`, the same bytes as
  one ``S.dumps`` per message), then all messages in log-time order through
  :meth:`McapSink.write_encoded` (zstd level 1).
* Parameters: initial values -> metadata ``perchlink.parameters``; in-flight changes (ULog
  parameter messages after the definitions) -> events (kind ``parameter``). Defaults (if logged) ->
  metadata ``perchlink.parameter_defaults``.
* Logged text messages (and tagged ones) -> events (kind ``message``, with ``level``); dropouts ->
  events (kind ``dropout``, ``duration_ms``) and statistics; flight-mode changes
  (``vehicle_status.nav_state``, else ``commander_state.main_state``) -> events (kind ``mode``).
* Info messages (sys_name, ver_hw, ver_sw, sys_uuid, ...) -> metadata ``perchlink.ulog_info``;
  multi-part info (boot console output, perf counters) -> attachments ``ulog/<key>.txt``.
* Metadata ``perchlink.import``: source format, file, sha256, vehicle, firmware, statistics.

Damaged and truncated files: pyulog reads what it can (it resynchronises on sync markers and stops
at an incomplete message); the importer also walks the file's message framing to say where the
readable data ends (``stopped_at``: byte offset, the last good log time).
"""

from __future__ import annotations

import json
import os
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import schemas as S
from .dataflash import sha256_file
from .mcap_sink import McapSink

TOPIC_PREFIX = "/px4/"
ULOG_MAGIC = b"ULog\x01\x12\x35"

#: vehicle_status.nav_state (PX4 msg/vehicle_status.msg)
NAV_STATE = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL",
             6: "AUTO_RCRECOVER", 7: "AUTO_RTGS", 8: "AUTO_LANDENGFAIL", 9: "AUTO_LANDGPSFAIL", 10: "ACRO",
             11: "UNUSED", 12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD", 15: "STAB", 16: "RATTITUDE",
             17: "AUTO_TAKEOFF", 18: "AUTO_LAND", 19: "AUTO_FOLLOW_TARGET", 20: "AUTO_PRECLAND", 21: "ORBIT",
             22: "AUTO_VTOL_TAKEOFF"}
#: commander_state.main_state (PX4 msg/commander_state.msg, v1.11)
MAIN_STATE = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL",
              6: "ACRO", 7: "OFFBOARD", 8: "STAB", 9: "RATTITUDE", 10: "AUTO_TAKEOFF", 11: "AUTO_LAND",
              12: "AUTO_FOLLOW_TARGET", 13: "AUTO_PRECLAND", 14: "ORBIT"}

_INT = {"int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-(2**15), 2**15 - 1),
        "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
        "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1), "char": (0, 255), "bool": (0, 1)}
_VALID_TYPES = set(b"BFIMPQADLCORS")
_HDR = struct.Struct("<HB")
_MAX_US = (2**64 - 1) // 1000  # the largest timestamp (us) an MCAP log time (uint64 ns) can hold
_ZSTD_LEVEL = 1  # zstd level of the imported chunks: level 3 takes ~1.5x as long for a ~15 % smaller file


def _schema(name: str, fields: list[tuple[str, str]]) -> dict:
    props: dict[str, dict] = {}
    for f, t in fields:
        if t in ("float", "double"):
            props[f] = {"type": "number", "description": f"{t}; null = NaN"}
        elif t in _INT:
            lo, hi = _INT[t]
            props[f] = {"type": "integer", "minimum": lo, "maximum": hi, "description": t}
        else:
            props[f] = {"description": t}
    props["_seq"] = dict(S._SEQ)
    return {
        "$schema": S.JSON_SCHEMA_DRAFT,
        "title": f"px4.{name}",
        "description": f"PX4 uORB topic {name} from a ULog, fields as pyulog names them (arrays flattened "
                       "as name[i]); C types from the log's format definition (ULog has no units: PX4 puts "
                       "them in the field names). timestamp = us since boot.",
        "type": "object",
        "properties": props,
        "required": [f for f, _ in fields] + ["_seq"],
    }


def _column_json(c: np.ndarray) -> bytes:
    """One column as a JSON list, as ``S.dumps(c.tolist())`` writes it (orjson formats a float64 or
    integer numpy array exactly as the Python numbers; float32 goes through the float64 it equals)."""
    if c.dtype.kind == "f":
        return S.dumps(c.astype(np.float64))
    if c.dtype.kind in "iu":
        return S.dumps(np.ascontiguousarray(c))
    return S.dumps(c.tolist())


def encode_rows(names: list[str], cols: list[np.ndarray]) -> list[bytes]:
    """The JSON object of every row of one topic, ``{"<name>": value, ..., "_seq": row}``: the same
    bytes as ``S.dumps`` of a dict per row (values as Python numbers: float32 as the double it
    equals, NaN and infinities as null), but each column goes through orjson once, as one list."""
    n = len(cols[0]) if cols else 0
    if not n:
        return []
    keys = [S.dumps(k).replace(b"%", b"%%") for k in names]
    template = b"{" + b"".join(k + b":%b," for k in keys) + b'"_seq":%b}'
    toks = [_column_json(c)[1:-1].split(b",") for c in cols]
    toks.append(_column_json(np.arange(n))[1:-1].split(b","))
    return list(map(template.__mod__, zip(*toks)))


def walk_framing(data: bytes) -> dict:
    """Walk the ULog message framing (uint16 size, uint8 type, payload) from the end of the 16-byte
    header, as pyulog does: after a damaged header, resynchronise on the next sync marker (the bytes
    pyulog looks for). Returns where the readable data ends (``end``), why it ends early
    (``reason``: None for a complete file) and the damaged stretches (``damaged``: [offset, bytes])."""
    from pyulog import ULog

    sync = ULog.SYNC_BYTES
    n = len(data)
    p = 16
    count = 0
    damaged: list[list[int]] = []
    reason = None
    ok = [t in _VALID_TYPES for t in range(256)]
    while p + 3 <= n:
        mtype = data[p + 2]
        if ok[mtype]:  # the common case, kept lean (this loop runs once per message of the file)
            q = p + 3 + (data[p] | data[p + 1] << 8)
            if q <= n:
                p = q
                count += 1
                continue
        size, mtype = _HDR.unpack_from(data, p)
        if mtype not in _VALID_TYPES:
            q = data.find(sync, p)
            if q < 0:
                reason = f"byte {p}: not a ULog message header (type 0x{mtype:02x}) and no sync marker after it"
                damaged.append([p, n - p])
                break
            damaged.append([p, q + len(sync) - p])
            p = q + len(sync)
            continue
        if p + 3 + size > n:
            reason = f"file ends inside a message at byte {p} ({n - p} of {size + 3} bytes)"
            break
        p += 3 + size
        count += 1
    else:
        if p < n:
            reason = f"file ends inside a message header at byte {p}"
    return {"end": p, "messages": count, "reason": reason, "damaged": damaged}


def _mav_type_name(v: Any) -> str | None:
    try:
        from pymavlink import mavutil

        e = mavutil.mavlink.enums["MAV_TYPE"].get(int(v))
        return e.name[len("MAV_TYPE_"):] if e is not None else None
    except Exception:  # noqa: BLE001 - only a label
        return None


def import_ulog(src: str | os.PathLike, dst: str | os.PathLike, *, on_close=()) -> dict:
    """Convert a PX4 ULog to MCAP; returns the statistics (also in the ``perchlink.import`` metadata)."""
    from pyulog import ULog

    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise InputError("log not found", file=src)
    if dst.exists() and src.resolve() == dst.resolve():
        raise InputError("the output would overwrite the input", file=dst)
    data = src.read_bytes()
    if not data.startswith(ULOG_MAGIC):
        raise InputError(f"not a ULog (starts with {data[:8]!r}, expected {ULOG_MAGIC!r})", file=src)
    try:
        u = ULog(str(src))
    except Exception as e:  # noqa: BLE001 - pyulog raises anything on a bad file
        raise InputError(f"pyulog cannot read it: {type(e).__name__}: {e}", file=src) from None
    frame = walk_framing(data)
    start_us = int(u.start_timestamp)

    # every (timestamp, topic, row), merged into log-time order
    topics: list[tuple[str, str, list[str], list[np.ndarray]]] = []
    times: list[np.ndarray] = []
    infinite: dict[str, int] = {}
    with np.errstate(invalid="ignore"):  # inf + -inf in the finiteness test below
        for d in sorted(u.data_list, key=lambda d: (d.name, d.multi_id)):
            names = [f.field_name for f in d.field_data]
            types = [(f.field_name, f.type_str) for f in d.field_data]
            ts = np.asarray(d.data["timestamp"], dtype=np.uint64)
            sname = f"px4.{d.name}"
            S.register(sname, _schema(d.name, types))
            cols = [d.data[k] for k in names]
            for k in names:
                a = d.data[k]
                if a.dtype.kind == "f" and not np.isfinite(np.add.reduce(a, dtype=np.float64)):
                    ninf = int(np.isinf(a).sum())  # (a finite sum: no inf, no NaN; the common case)
                    if ninf:
                        infinite[f"{TOPIC_PREFIX}{d.name}/{d.multi_id}.{k}"] = ninf
            topics.append((f"{TOPIC_PREFIX}{d.name}/{d.multi_id}", sname, names, cols))
            times.append(ts)
    n_all = sum(len(t) for t in times)
    meta = {"perchlink": {"source": "ulog import", "source_file": src.name}}
    sink = McapSink(dst, metadata=meta, flush_interval_s=None, flush_thread=False, level=_ZSTD_LEVEL,
                    on_close=on_close)
    stats: dict[str, Any] = {"messages": n_all, "topics": len(topics),
                             "types": len({d.name for d in u.data_list}), "bytes": len(data),
                             "bytes_read": frame["end"], "file_corruption": bool(u.file_corruption),
                             "dropouts": len(u.dropouts),
                             "dropout_ms": int(sum(x.duration for x in u.dropouts)),
                             "infinite_values": infinite}
    try:
        if n_all:
            bad = 0
            for ts in times:  # damaged data: a timestamp that no clock reaches (MCAP log time is uint64 ns)
                wrong = np.nonzero(ts > _MAX_US)[0]
                for i in wrong:
                    ts[i] = ts[i - 1] if i > 0 else 0
                bad += len(wrong)
            stats["bad_timestamps"] = bad
            t_all = np.concatenate(times).astype(np.int64)
            k_all = np.concatenate([np.full(len(t), i, np.int32) for i, t in enumerate(times)])
            r_all = np.concatenate([np.arange(len(t), dtype=np.int64) for t in times])
            order = np.argsort(t_all, kind="stable")
            t_o = t_all[order] / 1e6
            # every message JSON-encoded a topic at a time (one orjson pass per column), then written
            # in log-time order in bulk
            encoded: list[bytes] = []
            for tp in topics:
                encoded.extend(encode_rows(tp[2], tp[3]))
            ordered = list(map(encoded.__getitem__, order.tolist()))
            ns = t_all[order].astype(np.uint64) * np.uint64(1000)
            sink.write_encoded([(tp[0], tp[1]) for tp in topics], k_all[order], r_all[order], ns, ordered)
            stats["first_time"], stats["last_time"] = float(t_o[0]), float(t_o[-1])
            stats["time_outliers"], stats["last_good_time"] = _outliers(t_all, k_all, topics, start_us)
        else:
            stats["first_time"] = stats["last_time"] = None
        events = _events(u)
        last_good = stats.get("last_good_time")
        for i, (t, kind, text, fields) in enumerate(sorted(events, key=lambda e: e[0])):
            p = {"kind": kind, "text": text, **fields, "_seq": i}
            if kind in ("dropout", "parameter") and last_good is not None and t / 1e6 > last_good + 10:
                # pyulog stamps these with the largest timestamp seen so far: here an outlier's
                p["time_unreliable"] = True
                p["text"] = text + " (when is unknown: its time is that of a message stamped outside the log)"
            sink.write(S.EVENT_TOPIC, max(t, 0) / 1e6, p, S.SCHEMA_EVENT)
        params = {k: v for k, v in u.initial_parameters.items()}
        sink.add_metadata("perchlink.parameters", {k: repr(v) if isinstance(v, float) else str(v)
                                                   for k, v in params.items()})
        if u.has_default_parameters:
            try:
                dp = u.get_default_parameters(0)
                sink.add_metadata("perchlink.parameter_defaults", {k: repr(v) for k, v in dp.items()})
            except Exception:  # noqa: BLE001 - optional
                pass
        info = {k: (v if isinstance(v, str) else str(v)) for k, v in u.msg_info_dict.items()}
        sink.add_metadata("perchlink.ulog_info", info)
        for key, parts in u.msg_info_multiple_dict.items():
            text = "\n".join("".join(str(x) for x in p) for p in parts)
            sink.add_attachment(f"ulog/{key}.txt", text)
        stopped = None
        if frame["reason"] is not None:
            stopped = {"offset": frame["end"], "time": stats.get("last_good_time"), "reason": frame["reason"]}
        stats["stopped_at"] = stopped
        stats["skipped_regions"] = frame["damaged"][:20]
        stats["skipped_regions_total"] = len(frame["damaged"])
        stats["skipped_bytes"] = sum(x[1] for x in frame["damaged"])
        stats["complete"] = stopped is None and not frame["damaged"] and not u.file_corruption
        stats["changed_parameters"] = sum(1 for e in events if e[1] == "parameter")
        stats["logged_messages"] = sum(1 for e in events if e[1] == "message")
        vehicle = " ".join(x for x in (info.get("sys_name"), info.get("ver_hw")) if x)
        mt = _mav_type_name(params.get("MAV_TYPE")) if "MAV_TYPE" in params else None
        if mt:
            vehicle += f" ({mt})"
        firmware = " ".join(x for x in (info.get("sys_name"), info.get("ver_sw_branch"), info.get("ver_sw"))
                            if x)
        modes = [(t / 1e6, f["mode"]) for t, k, _x, f in sorted(events, key=lambda e: e[0]) if k == "mode"]
        per_topic = {tp[0]: (len(tp[3][0]) if tp[3] else 0) for tp in topics}
        imp = {"source_format": "ulog", "source_file": src.name, "sha256": sha256_file(src),
               "vehicle": vehicle, "firmware": firmware, "sys_uuid": info.get("sys_uuid", ""),
               "clock": "timestamp (us since boot)",
               "log_time": "each message's timestamp (s since the PX4 boot)",
               "start_timestamp_us": str(start_us), "last_timestamp_us": str(int(u.last_timestamp)),
               "parameters": str(len(params)), "modes": json.dumps([[round(t, 6), m] for t, m in modes]),
               "imported_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "stats": json.dumps(stats)}
        sink.add_metadata("perchlink.import", imp)
    finally:
        sink.close()
    res = dict(stats)
    res.update(source=str(src), output=str(dst), source_format="ulog", vehicle=vehicle, firmware=firmware,
               message_types=per_topic, parameters=len(params), modes=modes, events=len(events))
    return res


def _outliers(t_all: np.ndarray, k_all: np.ndarray, topics: list, start_us: int) -> list:
    """Messages stamped far outside the span where the log's data lies (latched uORB messages
    published long before logging started, or a field that is not boot time): [topic, time s], at
    most 20, and the last time of the other messages. They are imported as stamped; this only says
    why the duration may look long."""
    if len(t_all) < 10:
        return [], (float(t_all.max()) / 1e6 if len(t_all) else None)
    lo, hi = np.percentile(t_all, [0.1, 99.9])
    margin = max(10e6, 0.1 * (hi - lo))
    bad = np.nonzero((t_all < min(lo, start_us) - margin) | (t_all > hi + margin))[0]
    good = np.ones(len(t_all), bool)
    good[bad] = False
    last = float(t_all[good].max()) / 1e6 if good.any() else None
    return [[topics[int(k_all[i])][0], float(t_all[i]) / 1e6] for i in bad[:20]], last


def _events(u: Any) -> list[tuple[int, str, str, dict]]:
    out: list[tuple[int, str, str, dict]] = []
    for m in u.logged_messages:
        out.append((int(m.timestamp), "message", str(m.message), {"level": m.log_level_str()}))
    for tag, msgs in (u.logged_messages_tagged or {}).items():
        for m in msgs:
            out.append((int(m.timestamp), "message", str(m.message), {"level": m.log_level_str(), "tag": tag}))
    initial = u.initial_parameters
    last = dict(initial)
    for ts, name, value in u.changed_parameters:
        old = last.get(name)
        last[name] = value
        out.append((int(ts), "parameter", f"{name} = {value} (was {old})",
                    {"name": name, "value": value, "old_value": old}))
    for d in u.dropouts:
        out.append((int(d.timestamp), "dropout", f"logging dropout: {d.duration} ms lost",
                    {"duration_ms": int(d.duration)}))
    src = [d for d in u.data_list if d.name == "vehicle_status" and "nav_state" in d.data]
    table, field = NAV_STATE, "nav_state"
    if not src:
        src = [d for d in u.data_list if d.name == "commander_state" and "main_state" in d.data]
        table, field = MAIN_STATE, "main_state"
    if src:
        d = min(src, key=lambda d: d.multi_id)
        prev = None
        for ts, v in zip(d.data["timestamp"].tolist(), d.data[field].tolist()):
            if v != prev:
                name = table.get(int(v), f"UNKNOWN({v})")
                out.append((int(ts), "mode", f"mode {name} ({v})",
                            {"mode": name, "mode_number": int(v), "source": f"{d.name}.{field}"}))
                prev = v
    return out
