"""Reading MCAP recordings into numpy arrays (pyulog style).

``read_log(path)`` scans the file once, record by record, without trusting its summary: a
complete file, a file whose writer was killed (no summary, last chunk cut short) and a file with a
damaged chunk in the middle all read the same way. What could not be read is reported in
``Log.warnings``; ``Log.truncated`` says whether the file ended before its footer. Files that are not
MCAP at all, or empty, raise :class:`LogError`.

The scan keeps, per channel, the sequence numbers and log times (for counts, gaps and duration);
message data is decoded only when asked for (:meth:`Log.arrays`, :meth:`Log.iter_messages`).
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import PerchlinkError
from . import schemas as S

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x09, 0x0C, 0x0F

_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed crc
_REC_HEAD = struct.Struct("<BQ")


class LogError(PerchlinkError):
    """A recording that cannot be read (not MCAP, empty, unreadable); the message names the file."""

    def __init__(self, reason: str, *, file: object = None):
        self.file = str(file) if file is not None else None
        self.reason = reason
        super().__init__(f"{self.file}: {reason}" if self.file else reason)


@dataclass
class Channel:
    id: int
    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict[str, str]


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class _Segment:
    """A place in the file holding messages: a chunk (offset of its compressed records) or messages
    stored outside chunks (kept in memory)."""

    start: int = 0
    end: int = 0
    compression: str = ""
    size: int = 0
    crc: int = 0
    channels: set[int] = field(default_factory=set)
    inline: list[tuple[int, int, int, int, bytes]] | None = None


def _str(buf: Any, p: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, p)
    p += 4
    return bytes(buf[p:p + n]).decode("utf-8", "replace"), p + n


def _map(buf: Any, p: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, p)
    p += 4
    end = p + n
    out = {}
    while p < end:
        k, p = _str(buf, p)
        v, p = _str(buf, p)
        out[k] = v
    return out, end


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unsupported chunk compression '{compression}'")


class Log:
    """A recording read by :func:`read_log`.

    Attributes: ``topics`` (topic -> message count), ``metadata`` (name -> dict), ``attachments``
    (name -> bytes), ``gaps`` (topic -> [(first, last), ...] missing sequence numbers, inclusive),
    ``duration`` (s, first to last log time), ``t_start``/``t_end`` (s), ``truncated``, ``warnings``,
    ``channels``, ``schemas``, ``library`` (the writer's library string).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.warnings: list[str] = []
        self.truncated = False
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.attachment_media_types: dict[str, str] = {}
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        self.library = ""
        self.bytes_read = 0
        self.file_size = 0
        self._segments: list[_Segment] = []
        self._seq: dict[int, array] = {}
        self._time: dict[int, array] = {}
        self._scan()

    # ------------------------------------------------------------ scanning

    def _warn(self, text: str) -> None:
        self.warnings.append(text)

    def _scan(self) -> None:
        p = self.path
        try:
            size = p.stat().st_size
            f = open(p, "rb")
        except FileNotFoundError:
            raise LogError("file not found", file=p) from None
        except IsADirectoryError:
            raise LogError("is a directory, not an MCAP file", file=p) from None
        except OSError as e:
            raise LogError(f"cannot open: {e.strerror or e}", file=p) from None
        self.file_size = size
        with f:
            if size == 0:
                raise LogError("empty file (0 bytes), not an MCAP recording", file=p)
            head = f.read(8)
            if head != MAGIC[: len(head)] or (len(head) < 8 and size >= 8):
                raise LogError(f"not an MCAP file (starts with {head[:8]!r}, expected {MAGIC!r})", file=p)
            if size < 8:
                raise LogError(f"file is {size} bytes long: an MCAP file cut off inside its magic", file=p)
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                view = memoryview(mm)
                try:
                    self._scan_buffer(view, size)
                finally:
                    view.release()
        lost = [cid for cid in self._seq if cid not in self.channels]
        if lost:
            n = sum(len(self._seq[c]) for c in lost)
            self._warn(f"{n} messages on channel ids {sorted(lost)} cannot be read: their channel "
                       "record was lost")

    def _scan_buffer(self, buf: memoryview, size: int) -> None:
        pos = 8
        footer = False
        try:
            while pos < size:
                if pos + 9 > size:
                    self._cut(pos, size, "inside a record header")
                    break
                op, length = _REC_HEAD.unpack_from(buf, pos)
                body, end = pos + 9, pos + 9 + length
                if end > size:
                    nxt = self._resync(buf, pos + 1, size)
                    if nxt is None:
                        self._cut(pos, size, f"inside a record (opcode 0x{op:02x}, {length} bytes declared)")
                        break
                    self._warn(f"damaged record at byte {pos} (opcode 0x{op:02x}, declared length {length}"
                               f" runs past the end); skipped {nxt - pos} bytes to the next chunk at {nxt}")
                    pos = nxt
                    continue
                try:
                    self._record(op, buf, body, end)
                except Exception as e:  # noqa: BLE001 - one bad record must not lose the others
                    self._warn(f"unreadable record at byte {pos} (opcode 0x{op:02x}): {e}")
                pos = end
                if op == OP_FOOTER:
                    footer = True
                    break
        finally:
            self.bytes_read = pos
        if footer:
            if bytes(buf[pos:pos + 8]) != MAGIC:
                self.truncated = True
                self._warn("the footer is not followed by the closing MCAP magic")
        elif not self.truncated:
            self.truncated = True
            self._warn(f"file ends at byte {size} without a footer: the writer did not finish "
                       "(crash or still recording); read everything before that point")

    def _cut(self, pos: int, size: int, where: str) -> None:
        self.truncated = True
        self._warn(f"file is truncated: it ends at byte {size} {where} that starts at byte {pos}; "
                   "everything before it was read")

    def _resync(self, buf: memoryview, start: int, size: int) -> int | None:
        """Find the next plausible chunk record after damaged bytes."""
        p = start
        raw = buf.obj if isinstance(buf.obj, mmap.mmap) else bytes(buf)
        while True:
            p = raw.find(b"\x06", p, size)
            if p < 0 or p + 9 + 32 > size:
                return None
            (length,) = _U64.unpack_from(buf, p + 1)
            if p + 9 + length <= size and length >= 36:
                (n,) = _U32.unpack_from(buf, p + 9 + 28)
                q = p + 9 + 32 + n
                if n in (0, 3, 4) and bytes(buf[q - n:q]) in (b"", b"zstd", b"lz4") and q + 8 <= size:
                    (rlen,) = _U64.unpack_from(buf, q)
                    if 32 + n + 8 + rlen == length:
                        return p
            p += 1

    def _record(self, op: int, buf: memoryview, b: int, end: int) -> None:
        if op == OP_CHUNK:
            _start, _end, usize, ucrc = _CHUNK_HEAD.unpack_from(buf, b)
            comp, p = _str(buf, b + 28)
            (rlen,) = _U64.unpack_from(buf, p)
            p += 8
            if p + rlen > end:
                raise ValueError("chunk records run past the chunk")
            seg = _Segment(start=p, end=p + rlen, compression=comp, size=usize, crc=ucrc)
            data = self._chunk_bytes(buf[p:p + rlen], seg)
            if data is None:
                return
            self._segments.append(seg)
            self._inner(data, seg)
        elif op == OP_MESSAGE:
            cid, seq, lt, pt = _MSG_HEAD.unpack_from(buf, b)
            segs = self._segments
            if not segs or segs[-1].inline is None:
                segs.append(_Segment(inline=[]))
            segs[-1].inline.append((cid, seq, lt, pt, bytes(buf[b + 22:end])))
            segs[-1].channels.add(cid)
            self._note(cid, seq, lt)
        elif op == OP_SCHEMA:
            self._schema(buf, b, end)
        elif op == OP_CHANNEL:
            self._channel(buf, b)
        elif op == OP_METADATA:
            name, p = _str(buf, b)
            data, _ = _map(buf, p)
            self.metadata[name] = data
        elif op == OP_ATTACHMENT:
            p = b + 16
            name, p = _str(buf, p)
            media, p = _str(buf, p)
            (n,) = _U64.unpack_from(buf, p)
            p += 8
            if p + n > end:
                raise ValueError(f"attachment '{name}' runs past its record")
            self.attachments[name] = bytes(buf[p:p + n])
            self.attachment_media_types[name] = media
        elif op == OP_HEADER:
            _profile, p = _str(buf, b)
            self.library, _ = _str(buf, p)

    def _schema(self, buf: Any, b: int, end: int) -> None:
        (sid,) = _U16.unpack_from(buf, b)
        name, p = _str(buf, b + 2)
        enc, p = _str(buf, p)
        (n,) = _U32.unpack_from(buf, p)
        self.schemas.setdefault(sid, Schema(sid, name, enc, bytes(buf[p + 4:p + 4 + n])))

    def _channel(self, buf: Any, b: int) -> None:
        cid, sid = struct.unpack_from("<HH", buf, b)
        topic, p = _str(buf, b + 4)
        enc, p = _str(buf, p)
        md, _ = _map(buf, p)
        self.channels.setdefault(cid, Channel(cid, topic, enc, sid, md))

    def _chunk_bytes(self, comp: Any, seg: _Segment) -> bytes | None:
        try:
            data = _decompress(comp, seg.compression, seg.size)
        except Exception as e:  # noqa: BLE001
            self._warn(f"damaged chunk at byte {seg.start} skipped: cannot decompress ({e})")
            return None
        if seg.crc and zlib.crc32(data) != seg.crc:
            self._warn(f"damaged chunk at byte {seg.start} skipped: CRC mismatch")
            return None
        return data

    def _note(self, cid: int, seq: int, lt: int) -> None:
        s = self._seq.get(cid)
        if s is None:
            s = self._seq[cid] = array("q")
            self._time[cid] = array("q")
        s.append(seq)
        self._time[cid].append(lt)

    def _inner(self, data: bytes, seg: _Segment) -> None:
        p, n = 0, len(data)
        unpack = _REC_HEAD.unpack_from
        head = _MSG_HEAD.unpack_from
        seqs, times = self._seq, self._time
        chans = seg.channels
        while p + 9 <= n:
            op, length = unpack(data, p)
            b = p + 9
            p = b + length
            if p > n:
                self._warn(f"chunk at byte {seg.start}: a record runs past the end of the chunk; "
                           "the rest of the chunk was skipped")
                return
            if op == OP_MESSAGE:
                cid, seq, lt, _pt = head(data, b)
                s = seqs.get(cid)
                if s is None:
                    self._note(cid, seq, lt)
                else:
                    s.append(seq)
                    times[cid].append(lt)
                chans.add(cid)
            elif op == OP_SCHEMA:
                self._schema(data, b, p)
            elif op == OP_CHANNEL:
                self._channel(data, b)

    # ------------------------------------------------------------ summary numbers

    def _cids(self, topics: Iterable[str] | str | None) -> set[int] | None:
        if topics is None:
            return None
        if isinstance(topics, str):
            topics = [topics]
        want = set(topics)
        known = {c.topic for c in self.channels.values()}
        missing = want - known
        if missing:
            have = ", ".join(sorted(known)) or "none"
            raise LogError(f"no topic {', '.join(sorted(missing))} (topics: {have})", file=self.path)
        return {cid for cid, c in self.channels.items() if c.topic in want}

    @cached_property
    def topics(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for cid, s in self._seq.items():
            ch = self.channels.get(cid)
            if ch is None:
                continue
            out[ch.topic] = out.get(ch.topic, 0) + len(s)
        return dict(sorted(out.items()))

    def topic_times(self, topic: str) -> np.ndarray:
        """Log times (s) of every message on ``topic``, in file order, without decoding them."""
        parts = [np.frombuffer(self._time[c], dtype=np.int64) for c in self._cids(topic) if c in self._time]
        return (np.concatenate(parts) if parts else np.zeros(0, np.int64)) / 1e9

    @cached_property
    def _range(self) -> tuple[float, float]:
        lo, hi = None, None
        for t in self._time.values():
            if len(t):
                a, b = min(t), max(t)
                lo = a if lo is None else min(lo, a)
                hi = b if hi is None else max(hi, b)
        return ((lo or 0) / 1e9, (hi or 0) / 1e9)

    @property
    def t_start(self) -> float:
        return self._range[0]

    @property
    def t_end(self) -> float:
        return self._range[1]

    @property
    def duration(self) -> float:
        return self._range[1] - self._range[0]

    @property
    def message_count(self) -> int:
        return sum(self.topics.values())

    @cached_property
    def gaps(self) -> dict[str, list[tuple[int, int]]]:
        """Missing sequence numbers per topic, as inclusive (first, last) ranges; only topics that
        have gaps. Sequences start at 0 in perchlink recordings; channels whose sequence numbers are
        all 0 (a writer that does not number messages) are not checked."""
        from_zero = self.library.startswith("perchlink")
        out: dict[str, list[tuple[int, int]]] = {}
        for cid, s in self._seq.items():
            ch = self.channels.get(cid)
            if ch is None or not len(s):
                continue
            a = np.unique(np.frombuffer(s, dtype=np.int64))
            if len(a) > 1 and a[-1] == 0:
                continue
            if len(a) == 1 and a[0] == 0:
                continue
            first = 0 if from_zero else int(a[0])
            a = np.concatenate([[first - 1], a]) if a[0] > first else a
            d = np.diff(a)
            idx = np.nonzero(d > 1)[0]
            if len(idx):
                out.setdefault(ch.topic, []).extend((int(a[i] + 1), int(a[i + 1] - 1)) for i in idx)
        return out

    def missing(self, topic: str) -> int:
        """How many messages of ``topic`` the sequence numbers say were lost."""
        return sum(b - a + 1 for a, b in self.gaps.get(topic, []))

    @cached_property
    def summary(self) -> dict[str, Any] | None:
        """The ``perchlink.summary`` record written at close (None for an unfinished file)."""
        rec = self.metadata.get("perchlink.summary")
        if rec is None:
            return None
        out: dict[str, Any] = dict(rec)
        for k in ("message_counts", "events"):
            try:
                out[k] = S.loads(rec.get(k, "null"))
            except ValueError:
                pass
        return out

    @cached_property
    def events(self) -> list[dict]:
        """Events (t, kind, text, fields...) from ``/sim/event``, or from the summary record."""
        if any(c.topic == S.EVENT_TOPIC for c in self.channels.values()):
            out = []
            for _topic, t, p in self.iter_messages([S.EVENT_TOPIC]):
                ev = {"t": t}
                ev.update(p)
                ev.pop("_seq", None)
                out.append(ev)
            return out
        s = self.summary
        return list(s.get("events") or []) if s else []

    # ------------------------------------------------------------ message data

    def _segment_data(self, f: Any, seg: _Segment) -> bytes:
        f.seek(seg.start)
        return _decompress(f.read(seg.end - seg.start), seg.compression, seg.size)

    def iter_records(
        self, topics: Iterable[str] | str | None = None
    ) -> Iterator[tuple[int, int, int, int, bytes]]:
        """(channel id, sequence, log time ns, publish time ns, data) of every readable message, in
        file order."""
        cids = self._cids(topics)
        with open(self.path, "rb") as f:
            for seg in self._segments:
                if cids is not None and not (seg.channels & cids):
                    continue
                if seg.inline is not None:
                    for rec in seg.inline:
                        if cids is None or rec[0] in cids:
                            yield rec
                    continue
                data = self._segment_data(f, seg)
                p, n = 0, len(data)
                while p + 9 <= n:
                    op, length = _REC_HEAD.unpack_from(data, p)
                    b = p + 9
                    p = b + length
                    if p > n:
                        break
                    if op == OP_MESSAGE:
                        cid, seq, lt, pt = _MSG_HEAD.unpack_from(data, b)
                        if cids is None or cid in cids:
                            yield cid, seq, lt, pt, data[b + 22:p]

    def _decoder(self, cid: int):
        ch = self.channels[cid]
        if ch.message_encoding == "json":
            return S.loads
        return lambda d: {"data": bytes(d)}

    def iter_messages(self, topics: Iterable[str] | str | None = None) -> Iterator[tuple[str, float, dict]]:
        """(topic, log time s, payload dict) for every readable message, in file order. JSON messages
        are decoded; other encodings give ``{"data": bytes}``."""
        dec: dict[int, Any] = {}
        for cid, _seq, lt, _pt, data in self.iter_records(topics):
            ch = self.channels.get(cid)
            if ch is None:
                continue
            d = dec.get(cid)
            if d is None:
                d = dec[cid] = self._decoder(cid)
            yield ch.topic, lt / 1e9, d(data)

    def iter_raw(self, direction: str | None = None) -> Iterator[tuple[float, int, str, bytes]]:
        """The raw MAVLink frames, in file order: (log time s, publish time ns, direction, frame)."""
        cids = {cid for cid, c in self.channels.items() if c.message_encoding == S.RAW_ENCODING
                and (direction is None or c.metadata.get("direction") == direction)}
        if not cids:
            return
        dirs = {cid: self.channels[cid].metadata.get("direction", "") for cid in cids}
        topics = sorted({self.channels[c].topic for c in cids})
        for cid, _seq, lt, pt, data in self.iter_records(topics):
            if cid in cids:
                yield lt / 1e9, pt, dirs[cid], bytes(data)

    def arrays(self, topic: str) -> dict[str, np.ndarray]:
        """Columns of a JSON topic: ``t`` (log time, s) then one array per field, in log-time order.

        Numbers (and booleans) are float arrays with NaN where a value is missing or null; strings
        and mixed values are object arrays; fixed-length numeric lists are 2-D float arrays. A payload
        field called ``t`` is returned as ``t_payload`` (``t`` is always the log time)."""
        cids = self._cids(topic)
        for c in cids:
            if self.channels[c].message_encoding != "json":
                raise LogError(f"topic {topic} is not JSON ({self.channels[c].message_encoding}); "
                               "use iter_raw()/iter_records()", file=self.path)
        times: list[int] = []
        datas: list[bytes] = []
        ta, da = times.append, datas.append
        for _cid, _seq, lt, _pt, data in self.iter_records(topic):
            ta(lt)
            da(data)
        rows = list(map(S.loads, datas))
        t = np.array(times, dtype=np.int64)
        if len(t) > 1 and np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t = t[order]
            rows = [rows[i] for i in order]
        return _columns(rows, t)

    def table(self, topic: str):
        """The topic as a ``pyarrow.Table`` (same columns as :meth:`arrays`); needs pyarrow."""
        try:
            import pyarrow as pa
        except ImportError:
            raise LogError("table() needs pyarrow, which is not installed (pip install pyarrow)") from None
        cols = self.arrays(topic)
        out = {}
        for k, v in cols.items():
            if v.dtype == object:
                out[k] = pa.array(list(v), from_pandas=True)
            elif v.ndim == 2:
                out[k] = pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), v.shape[1])
            else:
                out[k] = pa.array(v)
        return pa.table(out)

    def __repr__(self) -> str:
        return (f"Log({str(self.path)!r}, {len(self.topics)} topics, {self.message_count} messages, "
                f"{self.duration:.3f} s{', truncated' if self.truncated else ''})")


def _column(vals: list, n: int) -> np.ndarray:
    first = next((v for v in vals if v is not None), None)
    if first is None:
        return np.full(n, np.nan)
    if isinstance(first, (int, float)):  # bool is an int
        try:
            return np.array(vals, dtype=float)
        except (TypeError, ValueError):
            pass
    elif isinstance(first, list) and first and not isinstance(first[0], (list, dict, str)):
        m = len(first)
        try:
            if all(v is not None and len(v) == m for v in vals):
                return np.array(vals, dtype=float)
        except (TypeError, ValueError):
            pass
    out = np.empty(n, dtype=object)
    for i, v in enumerate(vals):
        out[i] = v
    return out


def _columns(rows: list[dict], t_ns: np.ndarray) -> dict[str, np.ndarray]:
    n = len(rows)
    cols: dict[str, np.ndarray] = {"t": t_ns / 1e9}
    if not n:
        return cols
    keys = dict.fromkeys(rows[0])
    k0 = rows[0].keys()
    for r in rows:
        if r.keys() != k0:
            keys.update(dict.fromkeys(r))
    for k in keys:
        try:
            vals = [r[k] for r in rows]
        except KeyError:
            vals = [r.get(k) for r in rows]
        cols["t_payload" if k == "t" else k] = _column(vals, n)
    return cols


def read_log(path: str | os.PathLike) -> Log:
    """Read an MCAP recording (complete, unfinished or damaged). Raises :class:`LogError` for a file
    that is missing, empty or not MCAP; anything else is read as far as possible, with warnings."""
    return Log(path)
