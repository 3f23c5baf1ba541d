"""ArduPilot DataFlash logs (binary ``.bin`` and text ``.log``) to MCAP, losslessly.

Every message type and every field of the log becomes an MCAP channel:

* Topic ``/ardupilot/<MSG>``; messages with an instance field (FMTU marks it with the unit ``#``:
  ``IMU.I``, ``GPS.I``, ``BARO.I``, ...) get one topic per instance, ``/ardupilot/IMU/0``,
  ``/ardupilot/IMU/1``. Old logs have no FMTU, hence no instances.
* JSON Schema ``ardupilot.<MSG>`` built from the log's own FMT record (field names and format
  characters), its FMTU record (units via UNIT, multipliers via MULT) and these rules; the property
  description names the DataFlash format character, the C type and the units.
* Payload: the fields by their log names, values exactly as pymavlink's ``DFReader`` message
  attributes return them: format characters that carry a scale (``c``, ``C``, ``e``, ``E`` = x0.01,
  ``L`` = x1e-7) **are** applied (ATT.Roll in degrees, GPS.Lat in degrees); the FMTU multipliers
  (MULT) are **not** applied (DFReader does not either): the schema gives them (``multiplier``: value
  x multiplier = the unit's base), and the unit DFReader reports (``cm`` for m x 0.01, ...).
  Strings as strings (``n``, ``N``, ``Z``); ``a`` (int16[32]) as an array; the data of FILE records
  (bytes) base64-encoded. Plus ``_seq`` (per-topic sequence number, from 0).
* Log time: the log's own clock, as DFReader's with ``zero_time_base``: ``TimeUS`` (us since boot) for
  logs that have it; ``TimeMS`` (ms since boot) for old logs, GPS records by their ``T`` field there;
  a record without a time field (FMT, PARM and MSG in old logs, ...) takes the last time seen, and
  the ones before the first timed record the log's first time.
* Parameters: metadata record ``perchlink.parameters`` {name: first value}; a later PARM record with a
  different value is an in-flight change: an event (kind ``parameter``). The PARM topic is kept.
* Events on ``/sim/event``: MSG text (kind ``message``), MODE (kind ``mode``: ``mode`` name from
  pymavlink's mode mapping for the vehicle type, ``mode_number``, ``reason``), parameter changes.
* Metadata ``perchlink.import``: source format, file name, sha256, vehicle, firmware (MSG/VER text),
  clock, and the statistics (below). FILE records (files the autopilot embedded in its log) are
  reassembled into MCAP attachments ``dataflash/<name>``.

A damaged or truncated binary log is imported as far as it is readable: bytes that do not form a
record are skipped (the reader resynchronises on the next ``0xA3 0x95 <known type>`` header, as
DFReader does) and reported with their offsets; an incomplete last record ends the import and is
reported (``stopped_at``: byte offset and log time of the end of the last good record).

The binary reader unpacks the records with :mod:`struct` from the log's FMT definitions (the same
scan as ``DFReader_binary._parse_next``, without building a DFMessage per record); the text reader
splits the lines as ``DFReader_text`` does. The tests check both against DFReader record for record.
"""

from __future__ import annotations

import array
import base64
import hashlib
import json
import math
import os
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError
from . import schemas as S
from .mcap_sink import McapSink

TOPIC_PREFIX = "/ardupilot/"
HEAD1, HEAD2 = 0xA3, 0x95
FMT_TYPE = 0x80

_CTYPE = {"a": "int16_t[32]", "b": "int8_t", "B": "uint8_t", "g": "float16", "h": "int16_t",
          "H": "uint16_t", "i": "int32_t", "I": "uint32_t", "f": "float", "n": "char[4]", "N": "char[16]",
          "Z": "char[64]", "c": "int16_t", "C": "uint16_t", "e": "int32_t", "E": "uint32_t",
          "L": "int32_t", "d": "double", "M": "uint8_t", "q": "int64_t", "Q": "uint64_t"}
_INT_RANGE = {"b": (-128, 127), "B": (0, 255), "h": (-(2**15), 2**15 - 1), "H": (0, 2**16 - 1),
              "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1), "M": (-128, 127),
              "q": (-(2**63), 2**63 - 1), "Q": (0, 2**64 - 1)}
_STR_LEN = {"n": 4, "N": 16, "Z": 64}


def _df():
    from pymavlink import DFReader

    return DFReader


def _decode_str(v: bytes) -> str:
    """As DFReader: UTF-8 (ISO-8859-1 if that fails) of the whole field, cut at the first NUL."""
    try:
        s = v.decode("utf-8")
    except UnicodeDecodeError:
        s = v.decode("ISO-8859-1")
    i = s.find("\0")
    return s if i < 0 else s[:i]


@dataclass
class DataflashStats:
    messages: int = 0  #: records imported
    types: int = 0  #: message types defined (FMT records)
    bytes: int = 0  #: file size
    bytes_read: int = 0  #: end of the last good record (byte offset)
    skipped_bytes: int = 0  #: bytes that did not form a record (skipped, the reader resynchronised)
    skipped_regions: list = field(default_factory=list)  #: [offset, length] of skipped stretches
    unknown_types: dict = field(default_factory=dict)  #: message type id -> headers with no FMT
    truncated_tail: int = 0  #: bytes of an incomplete last record
    bad_records: int = 0  #: records whose body could not be decoded (skipped)
    time_went_back: int = 0  #: records stamped before the previous one (kept as stamped)
    first_time: float | None = None  #: s, log clock
    last_time: float | None = None
    stopped_at: dict | None = None  #: where the import stopped early: offset, time, reason

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["unknown_types"] = {str(k): v for k, v in sorted(self.unknown_types.items())}
        d["skipped_regions_total"] = len(self.skipped_regions)
        d["skipped_regions"] = self.skipped_regions[:20]
        d["complete"] = self.stopped_at is None and not self.skipped_bytes
        return d


class _Type:
    """One DataFlash message type: pymavlink's DFFormat plus what the converter needs."""

    __slots__ = ("df", "name", "columns", "st", "length", "conv", "time", "inst", "topics", "schema_name",
                 "registered", "is_gps", "id")

    def __init__(self, df_fmt: Any):
        self.df = df_fmt
        self.id = df_fmt.type
        self.name = df_fmt.name
        self.columns = tuple(df_fmt.columns)
        self.length = df_fmt.len
        try:
            self.st = struct.Struct(df_fmt.msg_struct)
        except struct.error:
            self.st = None
        self.topics: dict[Any, str] = {}
        self.schema_name = f"ardupilot.{self.name}"
        self.registered = False
        self.is_gps = self.name in ("GPS", "GPS2")
        self.refresh()

    def refresh(self) -> None:
        """Recompute the converters and the instance field (after FMTU changed the DFFormat)."""
        df = self.df
        conv = []
        for i, c in enumerate(df.format[: len(self.columns)]):
            mult = df.msg_mults[i] if i < len(df.msg_mults) else None
            if c in "nNZ":
                conv.append((i, "b64" if (c == "Z" and self.name == "FILE") else "str"))
            elif c == "a":
                conv.append((i, "arr"))
            elif mult is not None:
                conv.append((i, 1 / mult if 0.0 < mult < 1.0 else mult, mult < 1.0))
        self.conv = tuple(conv)
        cols = self.columns
        self.time = None
        if cols and cols[0] == "TimeUS":
            self.time = "us"
        elif cols and cols[0] == "TimeMS":
            self.time = "ms"
        self.inst = self.columns.index(df.instance_field) if df.instance_field in self.columns else None

    def values(self, body: tuple) -> list:
        v = list(body)
        for c in self.conv:
            i, kind = c[0], c[1]
            if kind == "str":
                v[i] = _decode_str(v[i])
            elif kind == "b64":
                v[i] = base64.b64encode(v[i]).decode()
            elif kind == "arr":
                v[i] = array.array("h", v[i]).tolist()
            elif c[2]:
                v[i] = v[i] / kind
            else:
                v[i] = v[i] * kind
        return v

    def schema(self) -> dict:
        df = self.df
        props: dict[str, dict] = {}
        for i, col in enumerate(self.columns):
            c = df.format[i] if i < len(df.format) else "?"
            mult = df.msg_mults[i] if i < len(df.msg_mults) else None
            desc = f"DataFlash format '{c}' ({_CTYPE.get(c, '?')})"
            if c in _STR_LEN:
                prop: dict = {"type": "string", "maxLength": _STR_LEN[c]}
                if c == "Z" and self.name == "FILE":
                    prop = {"type": "string", "contentEncoding": "base64"}
                    desc += ", the 64 bytes base64-encoded"
            elif c == "a":
                prop = {"type": "array", "items": {"type": "integer", "minimum": -(2**15), "maximum": 2**15 - 1},
                        "minItems": 32, "maxItems": 32}
            elif mult is not None:
                prop = {"type": "number"}
                desc += f" x {mult:g} (applied, as DFReader)"
            elif c in _INT_RANGE:
                lo, hi = _INT_RANGE[c]
                prop = {"type": "integer", "minimum": lo, "maximum": hi}
            else:
                prop = {"type": "number"}
                desc += "; null = NaN"
            unit = df.units[i] if df.units and i < len(df.units) else ""
            if col == df.instance_field:
                desc += "; instance number (FMTU unit '#')"
            elif unit:
                desc += f"; units: {unit}"
                prop["unit"] = unit
            m = _fmtu_mult(df, i)
            if m is not None:
                desc += f"; FMTU multiplier {m:g} not applied"
                prop["multiplier"] = m
            prop["description"] = desc
            props[col] = prop
        props["_seq"] = dict(S._SEQ)
        return {
            "$schema": S.JSON_SCHEMA_DRAFT,
            "title": self.schema_name,
            "description": f"ArduPilot DataFlash message {self.name} (type {self.id}, format '{df.format}'), "
                           "fields as pymavlink's DFReader returns them. 'unit' = the unit DFReader reports; "
                           "'multiplier' = the log's FMTU multiplier (MULT), not applied to the value.",
            "type": "object",
            "properties": props,
            "required": list(dict.fromkeys(self.columns)) + ["_seq"],
        }


def _fmtu_mult(df: Any, i: int) -> float | None:
    ids = getattr(df, "_perchlink_mult_ids", None)
    lookup = getattr(df, "_perchlink_mult_lookup", None)
    if not ids or lookup is None or i >= len(ids) or (i < len(df.msg_mults) and df.msg_mults[i] is not None):
        return None
    m = lookup.get(ids[i])
    return m if m not in (None, 0, 1, 0.0, 1.0) else None


def _mode_names():
    from pymavlink import mavutil

    return mavutil


_VEHICLE_WORDS = (("Rover", "MAV_TYPE_GROUND_ROVER"), ("Plane", "MAV_TYPE_FIXED_WING"),
                  ("Copter", "MAV_TYPE_QUADROTOR"), ("ArduSub", "MAV_TYPE_SUBMARINE"),
                  ("Blimp", "MAV_TYPE_AIRSHIP"))
_BUILD_TYPES = {1: "MAV_TYPE_GROUND_ROVER", 2: "MAV_TYPE_QUADROTOR", 3: "MAV_TYPE_FIXED_WING",
                4: "MAV_TYPE_ANTENNA_TRACKER", 7: "MAV_TYPE_SUBMARINE", 13: "MAV_TYPE_HELICOPTER",
                12: "MAV_TYPE_AIRSHIP"}


class _Importer:
    """Everything after decoding: topics, time, events, parameters, identity, the MCAP sink."""

    def __init__(self, sink: McapSink, stats: DataflashStats):
        self.sink = sink
        self.stats = stats
        self.seqs: dict[str, int] = {}
        self.t = 0.0
        self.ev_seq = 0
        self.params: dict[str, Any] = {}  #: first value of every parameter
        self.current: dict[str, Any] = {}  #: the value now (after in-flight changes)
        self.param_changes = 0
        self.firmware: str | None = None
        self.vehicle_msg: str | None = None
        mavutil = _mode_names()
        self.mavutil = mavutil
        self.mav_type = mavutil.mavlink.MAV_TYPE_FIXED_WING  # DFReader's default
        self.ver: dict | None = None
        self.files: dict[str, dict[int, bytes]] = {}
        self.modes: list[tuple[float, str]] = []
        self.clock: str | None = None

    def event(self, t: float, kind: str, text: str, **fields: Any) -> None:
        p = {"kind": kind, "text": text}
        p.update(fields)
        p["_seq"] = self.ev_seq
        self.ev_seq += 1
        self.sink.write(S.EVENT_TOPIC, t, p, S.SCHEMA_EVENT)

    def topic(self, ty: _Type, vals: list) -> str:
        key = vals[ty.inst] if ty.inst is not None else None
        tp = ty.topics.get(key)
        if tp is None:
            tp = TOPIC_PREFIX + ty.name if key is None else f"{TOPIC_PREFIX}{ty.name}/{key}"
            tp = ty.topics[key] = tp
            if not ty.registered:
                S.register(ty.schema_name, ty.schema())
                ty.registered = True
        return tp

    def write(self, ty: _Type, vals: list, t: float) -> None:
        tp = ty.topics.get(vals[ty.inst]) if ty.inst is not None else ty.topics.get(None)
        if tp is None:
            tp = self.topic(ty, vals)
        d = dict(zip(ty.columns, vals))
        n = self.seqs.get(tp, 0)
        self.seqs[tp] = n + 1
        d["_seq"] = n
        self.sink.write(tp, t, d, ty.schema_name)
        name = ty.name
        if name in _SPECIAL:
            self.special(name, d, t)

    def special(self, name: str, d: dict, t: float) -> None:
        if name == "PARM":
            pname, value = d.get("Name"), d.get("Value")
            if pname is None:
                return
            old = self.current.get(pname, _MISSING)
            if old is _MISSING:
                self.params[pname] = self.current[pname] = value
            elif not _same(old, value):
                self.current[pname] = value
                self.param_changes += 1
                self.event(t, "parameter", f"{pname} = {value:g} (was {old:g})" if isinstance(value, float)
                           and isinstance(old, float) else f"{pname} = {value} (was {old})",
                           name=pname, value=value, old_value=old)
        elif name == "MSG":
            text = d.get("Message")
            if not isinstance(text, str):
                return
            for word, mt in _VEHICLE_WORDS:
                if word in text:
                    self.mav_type = getattr(self.mavutil.mavlink, mt)
                    if self.firmware is None:
                        self.firmware = text
                        self.vehicle_msg = word
                    break
            else:
                if text.startswith("Antenna"):
                    self.mav_type = self.mavutil.mavlink.MAV_TYPE_ANTENNA_TRACKER
            self.event(t, "message", text)
        elif name == "VER":
            self.ver = {k: v for k, v in d.items() if k != "_seq"}
            mt = _BUILD_TYPES.get(d.get("BU"))
            if mt is not None:
                self.mav_type = getattr(self.mavutil.mavlink, mt)
            if d.get("FWS"):
                self.firmware = d["FWS"]
        elif name == "MODE":
            mode = d.get("Mode")
            num = d.get("ModeNum", mode)
            if isinstance(mode, str):
                label = mode.upper()
            elif "ModeNum" in d:
                mapping = self.mavutil.mode_mapping_bynumber(self.mav_type)
                label = mapping.get(num, "UNKNOWN") if mapping else "UNKNOWN"
            else:
                label = self.mavutil.mode_string_acm(mode)
            fields = {"mode": label, "mode_number": num}
            if "Rsn" in d:
                fields["reason"] = d["Rsn"]
            self.modes.append((t, label))
            self.event(t, "mode", f"mode {label} ({num})", **fields)
        elif name == "FILE":
            fname, off, n, data = d.get("FileName"), d.get("Offset"), d.get("Length"), d.get("Data")
            if isinstance(fname, str) and isinstance(off, int) and isinstance(n, int) and isinstance(data, str):
                self.files.setdefault(fname, {})[off] = base64.b64decode(data)[:n]

    def vehicle(self) -> str:
        """'ArduPlane (FIXED_WING)': the firmware's name and the MAV_TYPE DFReader would assume."""
        e = self.mavutil.mavlink.enums["MAV_TYPE"].get(self.mav_type)
        mt = e.name[len("MAV_TYPE_"):] if e is not None else str(self.mav_type)
        fw = (self.firmware or "").split(" ", 1)[0]
        return f"{fw} ({mt})" if fw else mt

    def attachments(self) -> None:
        for name, parts in self.files.items():
            blob = bytearray()
            for off in sorted(parts):
                if off > len(blob):
                    blob.extend(b"\0" * (off - len(blob)))
                blob[off:off + len(parts[off])] = parts[off]
            self.sink.add_attachment(f"dataflash/{name}", bytes(blob))


_SPECIAL = frozenset(("PARM", "MSG", "VER", "MODE", "FILE"))
_MISSING = object()


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for blk in iter(lambda: f.read(1 << 20), b""):
            h.update(blk)
    return h.hexdigest()


# ---------------------------------------------------------------- binary


def _new_format(DF: Any, body: bytes, fmt_st: struct.Struct, old: Any) -> Any:
    e = fmt_st.unpack(body)
    return DF.DFFormat(e[0], DF.null_term(e[2]), e[1], DF.null_term(e[3]), DF.null_term(e[4]), oldfmt=old)


def scan_binary(data: Any, stats: DataflashStats) -> tuple[tuple[array.array, array.array], dict[int, _Type], dict]:
    """Frame a DataFlash binary log: the type ids and offsets of every record in file order (two
    compact arrays: 9 bytes per record, for logs of millions of records), the message
    types (with FMTU units, multipliers and instance fields applied, as DFReader does), and the UNIT
    and MULT tables. Damage is counted in ``stats``."""
    DF = _df()
    n = len(data)
    fmt0 = DF.DFFormat(FMT_TYPE, "FMT", 89, "BBnNZ", "Type,Length,Name,Format,Columns")
    fmt_st = struct.Struct(fmt0.msg_struct)
    dfs: dict[int, Any] = {FMT_TYPE: fmt0}
    lengths = {FMT_TYPE: 89}
    rec_type, rec_ofs = array.array("B"), array.array("q")
    add_type, add_ofs = rec_type.append, rec_ofs.append
    fmtu: list[tuple[int, str, str]] = []
    units: dict[str, str] = {}
    mults: dict[str, float] = {}
    special: dict[int, str] = {FMT_TYPE: "FMT"}
    ofs = 0
    skip_start = None
    last_end = 0
    while ofs + 3 <= n:
        if data[ofs] == HEAD1 and data[ofs + 1] == HEAD2:
            mtype = data[ofs + 2]
            ln = lengths.get(mtype)
            if ln is not None:
                if skip_start is not None:
                    stats.skipped_bytes += ofs - skip_start
                    stats.skipped_regions.append([skip_start, ofs - skip_start])
                    skip_start = None
                end = ofs + ln
                if end > n:
                    stats.truncated_tail = n - ofs
                    stats.stopped_at = {"offset": ofs, "reason": f"file ends inside a "
                                        f"{dfs[mtype].name} record ({n - ofs} of {ln} bytes)"}
                    break
                kind = special.get(mtype)
                if kind is not None:
                    body = bytes(data[ofs + 3:end])
                    try:
                        if kind == "FMT":
                            e = fmt_st.unpack(body)
                            f = _new_format(DF, body, fmt_st, dfs.get(e[0]))
                            if f.len < 3:
                                raise ValueError("record length < 3")
                            struct.Struct(f.msg_struct)
                            dfs[f.type] = f
                            lengths[f.type] = f.len
                            if f.type != FMT_TYPE:
                                special.pop(f.type, None)
                            if f.name in ("FMTU", "UNIT", "MULT"):
                                special[f.type] = f.name
                        else:
                            f = dfs[mtype]
                            e = struct.unpack(f.msg_struct, body)
                            cols = f.columns
                            if kind == "UNIT":
                                units[chr(e[cols.index("Id")])] = DF.null_term(e[cols.index("Label")])
                            elif kind == "MULT":
                                mults[chr(e[cols.index("Id")])] = float("%.7g" % e[cols.index("Mult")])
                            elif kind == "FMTU":
                                fmtu.append((int(e[cols.index("FmtType")]), DF.null_term(e[cols.index("UnitIds")]),
                                             DF.null_term(e[cols.index("MultIds")]) if "MultIds" in cols else ""))
                    except Exception:  # noqa: BLE001 - a damaged definition: skip it, as DFReader does
                        stats.bad_records += 1
                        ofs += 1
                        if skip_start is None:
                            skip_start = ofs - 1
                        continue
                add_type(mtype)
                add_ofs(ofs)
                ofs = end
                last_end = end
                continue
            stats.unknown_types[mtype] = stats.unknown_types.get(mtype, 0) + 1
        if skip_start is None:
            skip_start = ofs
        ofs += 1
    if stats.stopped_at is None:
        if skip_start is None and ofs < n:
            skip_start = ofs
        if skip_start is not None:
            stats.skipped_bytes += n - skip_start
            stats.skipped_regions.append([skip_start, n - skip_start])
    # FMTU after every FMT: units, multipliers, instance fields, as DFReader's indexer does
    for ftype, unit_ids, mult_ids in fmtu:
        f = dfs.get(ftype)
        if f is None:
            continue
        try:
            f.set_unit_ids(unit_ids, units)
            if mult_ids:
                f.set_mult_ids(mult_ids, mults)
            f._perchlink_mult_ids = mult_ids
            f._perchlink_mult_lookup = mults
        except Exception:  # noqa: BLE001 - a FMTU that does not fit its FMT: units unknown
            stats.bad_records += 1
    types = {t: _Type(f) for t, f in dfs.items()}
    stats.types = len(types)
    stats.bytes_read = last_end
    return (rec_type, rec_ofs), types, {"units": units, "mults": mults}


def _clock(types: dict[int, _Type]) -> str | None:
    if any(ty.time == "us" or "TimeUS" in ty.columns for ty in types.values()):
        return "us"
    if any(ty.time == "ms" for ty in types.values()):
        return "ms"
    return None


def _first_time(items, clock) -> float:
    """The log clock at the start (given to the records before the first timed one); ``items``
    yields (type, values) in file order and is read only until the first timed record."""
    for ty, vals in items:
        if vals is None:
            continue
        if clock == "us" and "TimeUS" in ty.columns:
            return vals[ty.columns.index("TimeUS")] / 1e6
        if clock == "ms" and "TimeMS" in ty.columns and not ty.is_gps:
            return vals[ty.columns.index("TimeMS")] / 1e3
        if clock == "ms" and ty.is_gps and "T" in ty.columns:
            return vals[ty.columns.index("T")] / 1e3
    return 0.0


def _write_all(items, clock: str | None, t: float, imp: _Importer, stats: DataflashStats) -> None:
    """Stamp every (type, values) with the log clock (DFReader's rules, see the module docstring)
    and write it. ``t`` = the time of the records before the first timed one."""
    imp.clock = clock
    first = None
    write = imp.write
    for ty, vals in items:
        if vals is None:
            continue
        tm = ty.time
        if clock == "us":
            if tm == "us":
                nt = vals[0] / 1e6
                if nt < t:
                    stats.time_went_back += 1
                t = nt
            elif tm == "ms" and not ty.name.startswith(("ACC", "GYR")) and vals[0] / 1e3 >= t:
                t = vals[0] / 1e3
        elif clock == "ms":
            if tm == "ms":
                nt = vals[0] / 1e3
                if nt < t:
                    stats.time_went_back += 1
                t = nt
            elif ty.is_gps and "T" in ty.columns:
                t = vals[ty.columns.index("T")] / 1e3
        if first is None:
            first = t
        write(ty, vals, t if t >= 0 else 0.0)
        stats.messages += 1
    stats.first_time = first
    stats.last_time = t
    if stats.stopped_at is not None:
        stats.stopped_at["time"] = t


def import_dataflash_bin(src: str | os.PathLike, dst: str | os.PathLike, *, on_close=()) -> dict:
    """Convert a DataFlash binary log to MCAP; returns the statistics (also in the metadata)."""
    import mmap

    src, dst = Path(src), Path(dst)
    _check_paths(src, dst)
    stats = DataflashStats(bytes=src.stat().st_size)
    if not stats.bytes:
        raise InputError("empty file (0 bytes), not a DataFlash log", file=src)
    with open(src, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        recs, types, tables = scan_binary(data, stats)
        if not recs[0]:
            raise InputError("no DataFlash records found (0xA3 0x95 header + FMT definitions)", file=src)
        sink = McapSink(dst, metadata=_meta(src, "dataflash_bin"), flush_interval_s=None, flush_thread=False,
                        on_close=on_close)
        imp = _Importer(sink, stats)

        def items(count: bool = True):
            for mtype, ofs in zip(*recs):
                ty = types[mtype]
                try:
                    yield ty, ty.values(ty.st.unpack_from(data, ofs + 3))
                except Exception:  # noqa: BLE001 - bad body (e.g. a string field that is not a string)
                    if count:
                        stats.bad_records += 1
                    yield ty, None

        try:
            clock = _clock(types)
            _write_all(items(), clock, _first_time(items(False), clock), imp, stats)
            return _finish(src, dst, "dataflash_bin", imp, stats, types, tables)
        finally:
            sink.close()


# ---------------------------------------------------------------- text


_TEXT_INT = set("bBhHiIqQ")
_TEXT_FLOAT = set("fdgcCeEL")


def _text_int_or_str(v: str):
    try:
        return int(v)
    except ValueError:
        return v


def _text_array(v: str):
    parts = v.strip().strip("[]()").replace(",", " ").split()
    try:
        return [int(x) for x in parts]
    except ValueError:
        return v


def _text_str(v: str) -> str:
    i = v.find("\0")
    return v if i < 0 else v[:i]


def _text_converters(df: Any) -> tuple:
    out = []
    for c in df.format[: len(df.columns)]:
        if c in _TEXT_INT:
            out.append(int)
        elif c in _TEXT_FLOAT:
            out.append(float)
        elif c == "M":
            out.append(_text_int_or_str)
        elif c == "a":
            out.append(_text_array)
        else:
            out.append(_text_str)
    return tuple(out)


def _text_fmt(DF: Any, e: list[str], delim: str) -> Any:
    """A DFFormat from the fields of a text FMT line (Type, Length, Name, Format, Columns), as
    DFReader_text builds it."""
    cols = ",".join(e[4:]) if delim == "," else e[4]
    if e[2] == "FMT" and cols == "Type,Length,Name,Format":
        cols = "Type,Length,Name,Format,Columns"
    return DF.DFFormat(int(e[0]), e[2], int(e[1]), e[3], cols)


def import_dataflash_text(src: str | os.PathLike, dst: str | os.PathLike, *, on_close=()) -> dict:
    """Convert a DataFlash text log (``FMT, ...`` lines: Mission Planner, pymavlink's text form) to
    MCAP. The lines are parsed as pymavlink's ``DFReader_text`` parses them (delimiter ``", "``, or
    ``","`` when the first FMT line has no space; a line with fewer values than its format is
    skipped; values are not scaled: the text holds them scaled), checked against DFReader_text in the
    tests; then as a binary log: same topics, schemas, clock, events. Differences from DFReader_text:
    a mode field (format ``M``) given as a number becomes an integer, as in a binary log; the whole
    UNIT/MULT tables are known before the FMTU lines are applied (as DFReader_binary does); an
    unfinished last line (no newline: the file was cut) is not imported but reported."""
    import io
    import re

    src, dst = Path(src), Path(dst)
    _check_paths(src, dst)
    DF = _df()
    raw = src.read_bytes()
    stats = DataflashStats(bytes=len(raw))
    text = raw.decode("utf-8", "replace")
    start = text.find("FMT, ")
    delim = ", "
    if start < 0:
        start = text.find("FMT,")
        delim = ","
    if start < 0:
        raise InputError("no 'FMT,' line: not a DataFlash text log", file=src)
    body = text[start:]
    end = len(body)
    if not body.endswith("\n"):
        cut = body.rfind("\n") + 1
        stats.truncated_tail = len(body[cut:].encode())
        stats.stopped_at = {"offset": len(raw) - stats.truncated_tail,
                            "reason": f"file ends inside a line ({stats.truncated_tail} bytes without a newline)"}
        end = cut
    # definitions first (DFReader_text's indexer also reads every FMT and FMTU before the messages)
    formats: dict[str, Any] = {"FMT": DF.DFFormat(0x80, "FMT", 89, "BBnNZ", "Type,Length,Name,Format,Columns")}
    id_to_name = {0x80: "FMT"}
    units: dict[str, str] = {}
    mults: dict[str, float] = {}
    fmtu: list[list[str]] = []
    pat = re.compile(r"^(FMT|UNIT|MULT|FMTU)" + re.escape(delim) + r"([^\r\n]*)", re.M)
    for m in pat.finditer(body, 0, end):
        name, e = m.group(1), m.group(2).rstrip().split(delim)
        try:
            if name == "FMT":
                f = _text_fmt(DF, e, delim)
                formats[f.name] = f
                id_to_name[f.type] = f.name
            elif name == "UNIT" and "UNIT" in formats:
                c = formats["UNIT"].colhash
                units[chr(int(e[c["Id"]]))] = e[c["Label"]].strip() if len(e) > c["Label"] else ""
            elif name == "MULT" and "MULT" in formats:
                c = formats["MULT"].colhash
                mults[chr(int(e[c["Id"]]))] = float("%.7g" % float(e[c["Mult"]]))
            elif name == "FMTU":
                fmtu.append(e)
        except (ValueError, IndexError, KeyError):
            stats.bad_records += 1
    if "FMTU" in formats:
        c = formats["FMTU"].colhash
        for e in fmtu:
            try:
                f = formats.get(id_to_name.get(int(e[c["FmtType"]]), ""))
                if f is None:
                    continue
                f.set_unit_ids(e[c["UnitIds"]].strip(), units)
                if "MultIds" in c and len(e) > c["MultIds"]:
                    f.set_mult_ids(e[c["MultIds"]].strip(), mults)
                    f._perchlink_mult_ids = e[c["MultIds"]].strip()
                    f._perchlink_mult_lookup = mults
            except (ValueError, IndexError, KeyError):
                stats.bad_records += 1
    types = {name: _Type(f) for name, f in formats.items()}
    conv = {name: (_text_converters(f), len(f.format)) for name, f in formats.items()}
    unknown: dict[str, int] = {}
    short = [0]

    def items(count: bool = True):
        """(type, values) of every line, in file order (a generator: read twice, nothing kept)."""
        for line in io.StringIO(body[:end]):
            line = line.rstrip()
            if not line:
                continue
            e = line.split(delim)
            if len(e) < 2:
                continue
            name = e[0]
            cv = conv.get(name)
            if cv is None:
                if count:
                    unknown[name] = unknown.get(name, 0) + 1
                continue
            convs, nfmt = cv
            if len(e) < nfmt + 1:
                if count:
                    short[0] += 1
                continue
            if name == "FMT" and delim == ",":
                e = e[:5] + [",".join(e[5:])]
            try:
                vals = [c(x) for c, x in zip(convs, e[1:])]
            except ValueError:
                vals = []
                for c, x in zip(convs, e[1:]):
                    try:
                        vals.append(c(x))
                    except ValueError:
                        vals.append(None)
                if count:
                    stats.bad_records += 1
            yield types[name], vals

    by_id = dict(enumerate(types.values()))
    sink = McapSink(dst, metadata=_meta(src, "dataflash_text"), flush_interval_s=None, flush_thread=False,
                    on_close=on_close)
    imp = _Importer(sink, stats)
    try:
        clock = _clock(by_id)
        _write_all(items(), clock, _first_time(items(False), clock), imp, stats)
        if unknown:
            stats.unknown_types = {k: unknown[k] for k in sorted(unknown)}
        stats.bad_records += short[0]
        stats.types = len(types)
        stats.bytes_read = len(raw) - stats.truncated_tail
        return _finish(src, dst, "dataflash_text", imp, stats, by_id, {"units": units, "mults": mults})
    finally:
        sink.close()


# ---------------------------------------------------------------- shared


def _check_paths(src: Path, dst: Path) -> None:
    if not src.is_file():
        raise InputError("log not found", file=src)
    if dst.exists() and src.resolve() == dst.resolve():
        raise InputError("the output would overwrite the input", file=dst)


def _meta(src: Path, fmt: str) -> dict:
    return {"perchlink": {"source": f"{fmt} import", "source_file": src.name}}


def _finish(src: Path, dst: Path, fmt: str, imp: _Importer, stats: DataflashStats, types: dict, tables: dict) -> dict:
    sink = imp.sink
    imp.attachments()
    sink.add_metadata("perchlink.parameters", {k: repr(v) if isinstance(v, float) else str(v)
                                               for k, v in imp.params.items()})
    st = stats.as_dict()
    counts = sink.counts()
    per_type: dict[str, int] = {}
    for ty in types.values():
        for tp in ty.topics.values():
            per_type[ty.name] = per_type.get(ty.name, 0) + counts.get(tp, 0)
    info = {
        "source_format": fmt, "source_file": src.name, "sha256": sha256_file(src),
        "vehicle": imp.vehicle(), "firmware": imp.firmware or "",
        "clock": {"us": "TimeUS (us since boot)", "ms": "TimeMS (ms since boot)"}.get(imp.clock, str(imp.clock)),
        "log_time": "the log's own clock (s since the autopilot booted), as pymavlink DFReader "
                    "with zero_time_base",
        "parameters": str(len(imp.params)), "parameter_changes": str(imp.param_changes),
        "modes": json.dumps([[round(t, 6), m] for t, m in imp.modes]),
        "message_types": json.dumps(dict(sorted(per_type.items()))),
        "units": json.dumps(tables.get("units", {})), "multipliers": json.dumps(tables.get("mults", {})),
        "imported_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if imp.ver:
        info["ver"] = json.dumps(imp.ver, default=str)
    info["stats"] = json.dumps(st)
    sink.add_metadata("perchlink.import", info)
    res = dict(st)
    res.update(source=str(src), output=str(dst), source_format=fmt, vehicle=info["vehicle"],
               firmware=info["firmware"], topics=len(counts), message_types=per_type,
               parameters=len(imp.params), parameter_changes=imp.param_changes, modes=imp.modes,
               events=imp.ev_seq, attachments=sorted(f"dataflash/{k}" for k in imp.files))
    return res
