"""PX4 ULog (``.ulg``) to MCAP, losslessly: :func:`read_ulog` gives PyPI ``pyulog``'s ``ULog`` (pyulog
parses the header, definitions and non-data messages; the data messages are gathered with numpy).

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
  :meth:`McapSink.write_encoded` (zstd level 1, compressed on worker threads while the import goes on).
* The Foxglove topics of an import (``on_close`` hooks) read what was written from memory
  (``sink.written``, a :class:`_Written`), not from the file.
* Parameters: initial values -> metadata ``perchlink.parameters``; in-flight changes (ULog
  parameter messages after the definitions) -> events (kind ``parameter``). Defaults (if logged) ->
  metadata ``perchlink.parameter_defaults``.
* Logged text messages (and tagged ones) -> events (kind ``message``, with ``level``); dropouts ->
  events (kind ``dropout``, ``duration_ms``) and statistics; flight-mode changes
  (``vehicle_status.nav_state``, else ``commander_state.main_state``) -> events (kind ``mode``).
* Info messages (sys_name, ver_hw, ver_sw, sys_uuid, ...) -> metadata ``perchlink.ulog_info``;
  multi-part info (boot console output, perf counters) -> attachments ``ulog/<key>.txt``.
* Metadata ``perchlink.import``: source format, file, sha256, vehicle, firmware, statistics.

Damaged and truncated files: read as pyulog reads them (it resynchronises on sync markers and stops
at an incomplete message); for a damaged file the importer also walks the file's message framing
(:func:`walk_framing`) to say where the readable data ends (``stopped_at``: byte offset, the last good
log time) and which stretches were skipped.
"""

from __future__ import annotations

import gc
import hashlib
import io
import json
import os
import struct
import threading
import time
from itertools import chain, repeat
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import schemas as S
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


def _constant_columns(names: list[str], cols: list[np.ndarray]) -> tuple[list[bool], list]:
    """Which columns hold one value in every row, bit for bit (-0.0 and 0.0 give different JSON
    tokens), and every column's first value as a Python number. For the field views of one
    structured array (pyulog's ``Data.data``), one comparison of its rows' bytes."""
    n = len(cols[0])
    base = cols[0].base
    fields = getattr(getattr(base, "dtype", None), "fields", None)
    edges: list[int] = []
    if fields and base.ndim == 1 and base.flags.c_contiguous and len(base) == n:
        for k, c in zip(names, cols):  # every column a field view of base, by its name
            f = fields.get(k)
            if f is None or c.base is not base or (f[0] is not c.dtype and f[0] != c.dtype):
                edges = []
                break
            edges += (f[1], f[1] + c.dtype.itemsize)
    if edges:
        first = base[0].tolist()
        pos = {k: i for i, k in enumerate(base.dtype.names)}
        firsts = [first[pos[k]] for k in names]
        if n < 2:
            return [True] * len(cols), firsts
        raw = base.view(np.uint8).reshape(n, base.dtype.itemsize)
        same = np.append((raw == raw[0]).all(axis=0), True)
        return np.logical_and.reduceat(same, edges)[0::2].tolist(), firsts
    out = []
    for c in cols:
        v = c.view(f"u{c.dtype.itemsize}") if c.dtype.kind == "f" else c
        out.append(n < 2 or bool(v[-1] == v[0]) and bool((v == v[0]).all()))
    return out, [c[0].item() for c in cols]


def _keys(names: list[str]) -> list[bytes]:
    """Each name as its JSON string (one orjson call for all, unless a name holds a comma)."""
    keys = S.dumps(names)[1:-1].split(b",")
    return keys if len(keys) == len(names) else [S.dumps(k) for k in names]


def encode_rows(names: list[str], cols: list[np.ndarray]) -> list[bytes]:
    """The JSON object of every row of one topic, ``{"<name>": value, ..., "_seq": row}``: the same
    bytes as ``S.dumps`` of a dict per row (values as Python numbers: float32 as the double it
    equals, NaN and infinities as null), but each column goes through orjson once, as one list, and
    each row is one ``bytes.join`` of its value tokens and the text between them."""
    return _encode(names, cols)[0]


def _seq_ends(n: int) -> list[bytes]:
    """``"_seq":<i>}`` for every i < n: the end of every row, from one orjson pass (the import makes
    them once for its longest topic and gives them to every topic's :func:`_encode`)."""
    if n <= 0:
        return []
    body = S.dumps(np.arange(n))[1:-1].replace(b",", b'}\x00"_seq":')
    return (b'"_seq":' + body + b"}").split(b"\x00")


def _encode(names: list[str], cols: list[np.ndarray], ends: list[bytes] | None = None
            ) -> tuple[list[bytes], list[int]]:
    """:func:`encode_rows`, and which columns hold a null (a NaN or an infinity). A column with one
    value in every row (flags, ids, unused fields: often half of a log's values) is not split into
    tokens: its key and value join the constant text between the varying columns' tokens. ``ends``:
    :func:`_seq_ends` of at least the rows' count (made here if not given)."""
    n = len(cols[0]) if cols else 0
    if not n:
        return [], []
    keys = _keys(names)
    const, firsts = _constant_columns(names, cols)
    ctok = iter(S.dumps([v for v, k in zip(firsts, const) if k])[1:-1].split(b",")) if any(const) else None
    pieces: list = []
    nulls: list[int] = []
    fixed = [b"{"]  # the constant text since the last varying column
    for i, (k, c, same) in enumerate(zip(keys, cols, const)):
        fixed.append((b"," if i else b"") + k + b":")
        if same:
            t = next(ctok)
            fixed.append(t)
            if t == b"null":
                nulls.append(i)
            continue
        text = _column_json(c)
        if c.dtype.kind == "f" and b"n" in text:  # (only "null" has an n; one memchr)
            nulls.append(i)
        pieces.append(repeat(b"".join(fixed), n))
        pieces.append(text[1:-1].split(b","))
        fixed = []
    fixed.append(b",")
    pieces.append(repeat(b"".join(fixed), n))
    pieces.append(ends if ends is not None and len(ends) >= n else _seq_ends(n))  # (zip stops at n)
    return list(map(b"".join, zip(*pieces))), nulls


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


class _Reader(io.BytesIO):
    """The file for pyulog's header pass: remembers where pyulog stopped reading (it closes the file)."""

    end = 16

    def close(self) -> None:
        if not self.closed:
            self.end = self.tell()
        super().close()


def read_ulog(data: bytes) -> Any:
    """The ULog in ``data`` as a :class:`pyulog.ULog` with the same content as ``ULog(path)``.

    pyulog reads the header and the definitions (formats, info, initial parameters, flag bits) and
    parses the few non-data messages of the data section (subscriptions, logged text, parameter
    changes, dropouts, info) with its own message classes; the data messages themselves -- nearly all
    of a log -- are not parsed one by one in Python: the data section's framing is walked once
    (following pyulog's rules for damaged files: a message that cannot be a header advances one byte
    and resynchronises on the next sync marker, an unknown but plausible one is searched for a sync
    marker), their offsets collected per ``msg_id``, and each subscription's payloads gathered with one
    fancy index into pyulog's structured dtype. The result is pyulog's: the same ``data_list`` (field
    names, dtypes, values; a subscription replaced by a later one with the same ``msg_id`` loses its
    earlier data, as in pyulog), ``changed_parameters`` and dropouts stamped with the largest data
    timestamp read so far, ``file_corruption`` and ``last_timestamp``. A log with appended data
    (incompat flag bit 0: crash dumps) is read by pyulog itself.
    """
    return _read(data)[0]


def _read(data: bytes) -> tuple[Any, dict | None]:
    """:func:`read_ulog`, and the :func:`walk_framing` result when the walk shows the file undamaged
    (every message a known type, the framing unbroken up to where it ends; else None)."""
    from pyulog import ULog

    f = _Reader(data)
    u = ULog(f, parse_header_only=True)
    if u.has_data_appended and u._appended_offsets:
        return ULog(io.BytesIO(data)), None
    clean = not u.file_corruption
    p, count = 16, 0
    ok = [t in _VALID_TYPES for t in range(256)]
    while clean and p < f.end:  # the definitions pyulog read: known types, unbroken framing
        if p + 3 > len(data) or not ok[data[p + 2]]:
            clean = False
        p += 3 + (data[p] | data[p + 1] << 8)
        count += 1
    clean = clean and p == f.end
    try:
        frame = _read_data_section(u, data, f.end)
    except AttributeError:  # another pyulog version's internals: let it read everything itself
        return ULog(io.BytesIO(data)), None
    if not clean or frame is None:
        return u, None
    frame["messages"] += count
    return u, frame


def _at(data: bytes, dtype: str) -> np.ndarray:
    """The item of ``dtype`` that starts at every byte of ``data`` (a read-only view: item ``i`` is
    ``data[i:i + itemsize]``), so that one fancy index reads items at any offsets: payloads (``V<size>``)
    copied whole, unaligned integers."""
    dt = np.dtype(dtype)
    return np.ndarray((max(len(data) - dt.itemsize + 1, 0),), dt, data, 0, (1,))


def _read_data_section(u: Any, data: bytes, start: int) -> dict | None:
    """Fill ``u`` (a header-only :class:`pyulog.ULog`) with the data section from byte ``start``.
    Returns where the framing ends and why (as :func:`walk_framing`) if nothing in the section was
    damaged or unknown, else None."""
    from pyulog import ULog

    n = len(data)
    sync = ULog.SYNC_BYTES
    doffs: list[int] = []  # offsets of the data messages
    adds: list[tuple[int, Any]] = []  # (data messages before it, subscription)
    stamped: list[tuple[int, str, Any]] = []  # parameter changes and dropouts: (data messages before, kind, obj)
    corrupt = False
    odd = False  # a message of an unknown or unhandled type, or a stop pyulog makes inside the file
    p = start
    n_sync = n_other = 0
    hdr = ULog._MessageHeader()
    keep = doffs.append
    while p + 3 <= n:
        try:  # a run of data messages, kept lean (this loop runs once per message of the file): one
            # that is cut by the file's end or too short for pyulog goes on to the general case below
            while data[p + 2] == 68:  # 'D'
                q = p + 3 + (data[p] | data[p + 1] << 8)
                if q > n or q < p + 5:
                    break
                keep(p)
                p = q
        except IndexError:  # the file ends inside a message header
            break
        size = data[p] | data[p + 1] << 8
        t = data[p + 2]
        q = p + 3 + size
        if q > n:
            break  # less data than the header says: the file is cut
        if t == 68:  # 'D', the common case
            if size < 2:
                odd = True
                break  # pyulog stops here (its struct.error)
            keep(p)
            p = q
            continue
        payload = data[p + 3:q]
        hdr.msg_size, hdr.msg_type = size, t
        try:
            if t == 73:  # 'I'
                m = ULog._MessageInfo(payload, hdr)
                u._msg_info_dict[m.key] = m.value
                u._msg_info_dict_types[m.key] = m.type
            elif t == 77:  # 'M'
                u._add_message_info_multiple(ULog._MessageInfo(payload, hdr, is_info_multiple=True))
            elif t == 80:  # 'P'
                m = ULog._MessageInfo(payload, hdr)
                stamped.append((len(doffs), "P", (m.key, m.value)))
            elif t == 81:  # 'Q'
                u._add_parameter_default(ULog._MessageParameterDefault(payload, hdr))
            elif t == 65:  # 'A'
                adds.append((len(doffs), ULog._MessageAddLogged(payload, hdr, u._message_formats)))
            elif t == 76:  # 'L'
                u._logged_messages.append(ULog.MessageLogging(payload, hdr))
            elif t == 67:  # 'C'
                m = ULog.MessageLoggingTagged(payload, hdr)
                u._logged_messages_tagged.setdefault(m.tag, []).append(m)
            elif t == 79:  # 'O'
                stamped.append((len(doffs), "O", payload))
                struct.unpack("<H", payload)
            elif t == 83:  # 'S'
                n_sync += 1
            elif t == 0 or size == 0 or size > 10000:  # not a message header: one byte on, then the next sync
                corrupt = odd = True
                p += 1
                if u._has_sync:
                    k = data.find(sync, p)
                    if k >= 0:
                        p = k + len(sync)
                    else:
                        u._has_sync = False
                continue
            else:
                odd = True
                k = data.find(sync, p + 3, q) if u._has_sync else -1  # an unknown type: a sync marker in it?
                if k >= 0:
                    corrupt = True
                    p = k + len(sync)
                    continue
        except UnicodeDecodeError:
            raise
        except (IndexError, KeyError, ValueError, OverflowError):
            corrupt = True
        except struct.error:
            odd = True
            break  # pyulog stops reading at a message too short for its fields
        p = q
        n_other += 1
    if p + 3 > n:
        reason = None if p >= n else f"file ends inside a message header at byte {p}"
    else:
        size = data[p] | data[p + 1] << 8
        reason = f"file ends inside a message at byte {p} ({n - p} of {size + 3} bytes)"

    # the data messages: per msg_id, each subscription's payloads in one gather
    offs = np.fromiter(doffs, np.int64, len(doffs))
    nd = len(offs)
    stamps = np.zeros(nd, np.uint64)  # each data message's timestamp (0: not read), for last_timestamp
    subs: dict[int, list[tuple[int, Any]]] = {}
    for k, a in adds:
        subs.setdefault(a.msg_id, []).append((k, a))
    final: dict[int, Any] = {}  # msg_id -> its last subscription, in pyulog's dict order
    for _k, a in adds:
        final[a.msg_id] = a
    if nd:
        u16 = _at(data, "<u2")
        sizes = u16[offs].astype(np.int64) - 2
        mids = u16[offs + 3]
        order = np.argsort(mids, kind="stable")  # (a radix sort: uint16)
        ms = mids[order]
        cuts = [0, *(np.flatnonzero(ms[1:] != ms[:-1]) + 1).tolist(), nd]
        for a_, b_, mid in zip(cuts[:-1], cuts[1:], ms[cuts[:-1]].tolist()):
            sel = order[a_:b_]  # this msg_id's data messages, in file order
            lst = subs.get(mid)
            if not lst:
                u._missing_message_ids.add(mid)
                corrupt = True
                continue
            if len(lst) == 1:  # the common case: one subscription, all its data after it
                if lst[0][0] > sel[0]:
                    u._missing_message_ids.add(mid)
                    corrupt = True
                    sel = sel[sel >= lst[0][0]]
                parts = [(sel, lst[0][1])]
            else:
                seg = np.searchsorted(np.array([k for k, _a in lst]), sel, "right") - 1
                if seg[0] < 0:  # data before its subscription
                    u._missing_message_ids.add(mid)
                    corrupt = True
                parts = [(sel[seg == j], a) for j, (_k, a) in enumerate(lst)]
            for rows, a in parts:
                if not len(rows):
                    continue
                isz = a.dtype.itemsize
                sz = sizes[rows]
                if sz.min() < isz or sz.max() > a.max_data_size:
                    corrupt = True
                    rows = rows[(sz >= isz) & (sz <= a.max_data_size)]
                start5 = offs[rows] + 5
                if a is final[mid]:
                    # every payload copied whole (an item of isz bytes); a memoryview: pyulog's Data is
                    # then a structured array over it, as in pyulog
                    a.buffer = memoryview(_at(data, f"V{isz}")[start5].view(np.uint8))
                stamps[rows] = _at(data, "<u8")[start5 + a.timestamp_offset]
    last = np.maximum.accumulate(np.concatenate([[np.uint64(u._start_timestamp)], stamps]))
    for k, kind, obj in stamped:
        ts = int(last[k])
        if kind == "P":
            u._changed_parameters.append((ts, obj[0], obj[1]))
        else:
            u._dropouts.append(ULog.MessageDropout(obj, None, ts))
    u._last_timestamp = int(last[-1])
    u._sync_seq_cnt += n_sync
    if corrupt:
        u._file_corrupt = True
    for a in reversed(list(final.values())):  # pyulog pops its subscriptions from the end
        if len(a.buffer) > 0:
            u._data_list.append(ULog.Data(a))
    u._data_list.sort(key=lambda ds: (ds.name, ds.multi_id))
    if odd or corrupt:
        return None
    return {"end": p, "messages": nd + n_other, "reason": reason, "damaged": []}


class _Written:
    """What :func:`import_ulog` wrote, as :class:`~perchlink.recording.reader.Log` reads it back
    (``topics``, ``arrays``, ``events``), from the arrays in memory: the import's Foxglove hook derives
    its topics from it instead of reading the file again. Values as the JSON round trip gives them:
    float64, NaN for NaN and +-inf (null); times in log-time order, ``t`` = log time in s."""

    def __init__(self, topics: list, times: list[np.ndarray], events: list[dict]):
        self._topics = {tp[0]: (tp[2], tp[3], ts) for tp, ts in zip(topics, times)}
        self.topics = {tp[0]: len(ts) for tp, ts in zip(topics, times)}
        if events:
            self.topics[S.EVENT_TOPIC] = len(events)
        self.events = events

    def arrays(self, topic: str) -> dict[str, np.ndarray]:
        names, cols, ts = self._topics[topic]
        order = np.argsort(ts, kind="stable")
        out = {"t": (ts[order].astype(np.int64) * 1000) / 1e9}
        with np.errstate(invalid="ignore"):
            for k, c in zip(names, cols):
                v = c[order].astype(np.float64)
                if c.dtype.kind == "f":
                    v[np.isinf(v)] = np.nan
                out["t_payload" if k == "t" else k] = v
        out["_seq"] = order.astype(np.float64)
        return out


def _mav_type_name(v: Any) -> str | None:
    try:
        from pymavlink import mavutil

        e = mavutil.mavlink.enums["MAV_TYPE"].get(int(v))
        return e.name[len("MAV_TYPE_"):] if e is not None else None
    except Exception:  # noqa: BLE001 - only a label
        return None


def import_ulog(src: str | os.PathLike, dst: str | os.PathLike, *, on_close=()) -> dict:
    """Convert a PX4 ULog to MCAP; returns the statistics (also in the ``perchlink.import`` metadata)."""
    # the import makes a few hundred thousand objects (the JSON tokens) and no reference cycles: no
    # cyclic garbage collection while it runs
    was = gc.isenabled()
    gc.disable()
    try:
        return _import_ulog(Path(src), Path(dst), on_close)
    finally:
        if was:
            gc.enable()


def _import_ulog(src: Path, dst: Path, on_close) -> dict:
    if not src.is_file():
        raise InputError("log not found", file=src)
    if dst.exists() and src.resolve() == dst.resolve():
        raise InputError("the output would overwrite the input", file=dst)
    data = src.read_bytes()
    if not data.startswith(ULOG_MAGIC):
        raise InputError(f"not a ULog (starts with {data[:8]!r}, expected {ULOG_MAGIC!r})", file=src)
    # the file's hash on another thread while it is read (hashlib lets go of the GIL)
    digest: list[str] = []
    hasher = threading.Thread(target=lambda: digest.append(hashlib.sha256(data).hexdigest()), daemon=True)
    hasher.start()
    try:
        u, frame = _read(data)
    except Exception as e:  # noqa: BLE001 - pyulog raises anything on a bad file
        raise InputError(f"pyulog cannot read it: {type(e).__name__}: {e}", file=src) from None
    if frame is None:  # damaged: where the readable data ends and the stretches skipped
        frame = walk_framing(data)
    start_us = int(u.start_timestamp)

    # every (timestamp, topic, row), merged into log-time order
    topics: list[tuple[str, str, list[str], list[np.ndarray]]] = []
    times: list[np.ndarray] = []
    infinite: dict[str, int] = {}
    schemas: dict[str, dict] = {}
    encoded: list[list[bytes]] = []  # every topic's messages, JSON-encoded (one orjson pass per column)
    ends = _seq_ends(max((len(d.data["timestamp"]) for d in u.data_list), default=0))
    for d in sorted(u.data_list, key=lambda d: (d.name, d.multi_id)):
        names = [f.field_name for f in d.field_data]
        types = [(f.field_name, f.type_str) for f in d.field_data]
        ts = np.asarray(d.data["timestamp"], dtype=np.uint64)
        sname = f"px4.{d.name}"
        schema = _schema(d.name, types)
        S.register(sname, schema)
        schemas[sname] = schema
        cols = [d.data[k] for k in names]
        rows, nulls = _encode(names, cols, ends)
        for i in nulls:  # a column with a null: NaN or an infinity (counted)
            ninf = int(np.isinf(cols[i]).sum())
            if ninf:
                infinite[f"{TOPIC_PREFIX}{d.name}/{d.multi_id}.{names[i]}"] = ninf
        encoded.append(rows)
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
        for name, schema in schemas.items():  # (encoded with orjson: the JSON of json.dumps, faster)
            sink.add_schema(name, S.dumps(schema))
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
            # written in log-time order in bulk
            flat = list(chain.from_iterable(encoded))
            ordered = list(map(flat.__getitem__, order.tolist()))
            del flat, encoded
            ns = t_all[order].astype(np.uint64) * np.uint64(1000)
            sink.write_encoded([(tp[0], tp[1]) for tp in topics], k_all[order], r_all[order], ns, ordered)
            stats["first_time"], stats["last_time"] = float(t_o[0]), float(t_o[-1])
            stats["time_outliers"], stats["last_good_time"] = _outliers(t_all, k_all, topics, start_us)
        else:
            stats["first_time"] = stats["last_time"] = None
        events = _events(u)
        last_good = stats.get("last_good_time")
        written_events = []
        for i, (t, kind, text, fields) in enumerate(sorted(events, key=lambda e: e[0])):
            p = {"kind": kind, "text": text, **fields, "_seq": i}
            if kind in ("dropout", "parameter") and last_good is not None and t / 1e6 > last_good + 10:
                # pyulog stamps these with the largest timestamp seen so far: here an outlier's
                p["time_unreliable"] = True
                p["text"] = text + " (when is unknown: its time is that of a message stamped outside the log)"
            sink.write(S.EVENT_TOPIC, max(t, 0) / 1e6, p, S.SCHEMA_EVENT)
            ev = {"t": int(max(t, 0) / 1e6 * 1e9 + 0.5) / 1e9, **p}  # the log time as the sink stores it
            ev.pop("_seq")
            written_events.append(ev)
        sink.written = _Written(topics, times, written_events)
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
        hasher.join()
        imp = {"source_format": "ulog", "source_file": src.name, "sha256": digest[0],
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
