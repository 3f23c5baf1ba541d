"""A lean MCAP writer: standard MCAP (spec version 0) written record by record with ``struct``.

:class:`ChunkWriter` has the part of ``mcap.writer.Writer``'s interface that perchlink uses
(``start``, ``register_schema``, ``register_channel``, ``add_message``, ``add_metadata``,
``add_attachment``, ``flush``, ``finish``) plus :meth:`ChunkWriter.add_messages`, which writes many
already-encoded messages at once: their record headers are packed with numpy, the chunk is one
``bytes.join`` and one compression call. The mcap library spends ~5 us per message in
``add_message``; a bulk import of a flight log (tens of thousands of small JSON messages) would
spend more time there than reading the log.

What it writes: the magic and Header; Schema and Channel records in the data section when they are
registered (before any chunk that uses them, so a file cut short still reads); Metadata and
Attachment records; Chunks (zstd, lz4 or uncompressed, with the CRC of the uncompressed records),
each followed by its MessageIndex records; at :meth:`finish` DataEnd, the summary (Schemas,
Channels, Statistics, ChunkIndex, AttachmentIndex and MetadataIndex groups, SummaryOffsets), the
Footer (with the summary CRC) and the closing magic. :meth:`flush` closes the current chunk and
flushes the stream, so that a process killed afterwards leaves a readable file.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import IO

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MSG_DTYPE = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"),
                       ("pt", "<u8")])
_MSG_VOID = np.dtype("V31")  # a message record header as one item (its ``tolist`` gives bytes)
_IDX_DTYPE = np.dtype([("lt", "<u8"), ("off", "<u8")])
_MSG_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, entries' byte length
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
COMPRESSIONS = ("zstd", "lz4", "none")


def _s(text: str) -> bytes:
    b = text.encode()
    return _U32.pack(len(b)) + b


def _map(d: dict[str, str]) -> bytes:
    enc = [str(x).encode() for kv in d.items() for x in kv]
    n = len(enc)
    lens = struct.pack(f"<{n}I", *map(len, enc))  # (one pack for all: maps of a thousand parameters)
    parts: list = [None] * (2 * n)
    parts[0::2] = [lens[i:i + 4] for i in range(0, 4 * n, 4)]
    parts[1::2] = enc
    body = b"".join(parts)
    return _U32.pack(len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


def _index_entries(chs: np.ndarray, lts: np.ndarray, offs: np.ndarray, in_order: bool
                   ) -> list[tuple[int, bytes, int]]:
    """A chunk's message index entries per channel: [(channel id, (log time, offset) entries as
    ``_IDX_DTYPE`` bytes in log-time order, count)], by channel id; ``in_order``: the messages are
    in log-time order already."""
    by = np.argsort(chs, kind="stable") if in_order else np.lexsort((lts, chs))
    sc = chs[by]
    e = np.empty(len(by), _IDX_DTYPE)
    e["lt"] = lts[by]
    e["off"] = offs[by]
    eb = e.tobytes()
    cuts = [0, *(np.flatnonzero(sc[1:] != sc[:-1]) + 1).tolist(), len(by)]
    w = _IDX_DTYPE.itemsize
    return [(int(sc[a]), eb[w * a:w * b], b - a) for a, b in zip(cuts[:-1], cuts[1:])]


class ChunkWriter:
    """Writes one MCAP file to ``stream`` (opened ``wb``; not closed by :meth:`finish`).

    ``chunk_size``: uncompressed bytes of messages after which a chunk is closed.
    ``compression``: ``zstd``, ``lz4`` or ``none``; ``level``: the zstd level (None: zstandard's
    default, 3, as the mcap library writes).
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1 << 20, compression: str = "zstd",
                 level: int | None = None):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        self._f = stream
        self._chunk_size = int(chunk_size)
        self._comp_name = "" if compression == "none" else compression
        if compression == "zstd":
            import zstandard

            lv = 3 if level is None else int(level)
            # a compressor per chunk: a ZstdCompressor must not be used by two threads at once
            self._compress = lambda data: zstandard.ZstdCompressor(level=lv).compress(data)
        elif compression == "lz4":
            import lz4.frame

            self._compress = lz4.frame.compress
        else:
            self._compress = None
        self._pos = 0
        self._schemas: list[bytes] = []  # record bytes, for the summary
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._attachment_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._n_chunks = 0
        self._t0: int | None = None
        self._t1 = 0
        # the open chunk: record pieces, its size, its message index entries per channel, its times
        self._parts: list[bytes] = []
        self._size = 0
        self._index: dict[int, list[tuple[int, int]]] = {}
        self._c0: int | None = None
        self._c1 = 0
        # chunks add_messages(wait=False) left compressing, and the threads compressing them
        self._pending: list = []
        self._pool: ThreadPoolExecutor | None = None

    # ------------------------------------------------------------ low level

    def _write(self, data: bytes) -> None:
        self._f.write(data)
        self._pos += len(data)

    def start(self, profile: str = "", library: str = "perchlink") -> None:
        self._write(MAGIC + _record(OP_HEADER, _s(profile) + _s(library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        rec = _record(OP_SCHEMA, _U16.pack(sid) + _s(name) + _s(encoding) + _U32.pack(len(data)) + bytes(data))
        self._schemas.append(rec)
        self._write(rec)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        cid = len(self._channels) + 1
        rec = _record(OP_CHANNEL, _U16.pack(cid) + _U16.pack(schema_id) + _s(topic) + _s(message_encoding)
                      + _map(metadata or {}))
        self._channels.append(rec)
        self._counts[cid] = 0
        self._write(rec)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = _record(OP_METADATA, _s(name) + _map(data))
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, _U64.pack(self._pos) + _U64.pack(len(rec))
                                              + _s(name)))
        self._write(rec)

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        body = (_U64.pack(log_time) + _U64.pack(create_time) + _s(name) + _s(media_type)
                + _U64.pack(len(data)) + bytes(data))
        rec = _record(OP_ATTACHMENT, body + _U32.pack(zlib.crc32(body)))
        self._attachment_indexes.append(_record(
            OP_ATTACHMENT_INDEX, _U64.pack(self._pos) + _U64.pack(len(rec)) + _U64.pack(log_time)
            + _U64.pack(create_time) + _U64.pack(len(data)) + _s(name) + _s(media_type)))
        self._write(rec)

    # ------------------------------------------------------------ messages

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """One message into the open chunk (closed when it reaches ``chunk_size``)."""
        ix = self._index.get(channel_id)
        if ix is None:
            ix = self._index[channel_id] = []
        ix.append((log_time, self._size))
        head = _MSG.pack(OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        self._parts.append(head)
        self._parts.append(data)
        self._size += 31 + len(data)
        self._counts[channel_id] += 1
        self._n_messages += 1
        if self._c0 is None or log_time < self._c0:
            self._c0 = log_time
        if log_time > self._c1:
            self._c1 = log_time
        if self._size >= self._chunk_size:
            self._close_chunk()

    def add_messages(self, channel_ids: np.ndarray, sequences: np.ndarray, log_times: np.ndarray,
                     publish_times: np.ndarray, datas: Sequence[bytes], *, wait: bool = True) -> None:
        """Many messages, in the order given (for readers that read in file order, that should be log
        time order): arrays of channel ids, sequence numbers, log times and publish times (ns), and
        the encoded messages. Closes the open chunk first; writes chunks of about ``chunk_size``.
        ``wait=False``: return while the chunks are still being compressed on worker threads; they are
        written (in order, before any later chunk) by the next call that writes a chunk, by
        :meth:`flush` or :meth:`finish` (records written meanwhile, such as metadata, land before them)."""
        n = len(datas)
        if not n:
            return
        self._close_chunk()
        self._drain()
        lens = np.fromiter(map(len, datas), np.int64, n)
        heads = np.empty(n, _MSG_DTYPE)
        heads["op"] = OP_MESSAGE
        heads["len"] = lens + 22
        heads["ch"] = channel_ids
        heads["seq"] = sequences
        heads["lt"] = log_times
        heads["pt"] = publish_times
        hl = heads.view(_MSG_VOID).tolist()  # every record header as bytes, at once
        ends = np.cumsum(lens + 31)
        # chunk boundaries: a chunk closes at the first message that takes it to chunk_size
        cuts = [0]
        while cuts[-1] < n:
            base = ends[cuts[-1] - 1] if cuts[-1] else 0
            cuts.append(min(int(np.searchsorted(ends, base + self._chunk_size, "left")) + 1, n))
        ch = np.asarray(channel_ids)
        lt = np.asarray(log_times, dtype=np.uint64)
        # in log-time order (the usual case) every channel's entries are too: no sort per channel
        in_order = bool(np.all(lt[1:] >= lt[:-1]))
        # chunks are compressed (and their CRCs computed) on worker threads while the next chunk is
        # put together (and, with wait=False, while the caller goes on): zstandard, lz4 and zlib release
        # the GIL
        pool = None
        if (len(cuts) > 2 or not wait) and (os.cpu_count() or 1) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(2, thread_name_prefix="perchlink-mcap-chunk")
            pool = self._pool
        pending = self._pending
        for a, b in zip(cuts[:-1], cuts[1:]):
            parts: list = [None] * (2 * (b - a))
            parts[0::2] = hl[a:b]
            parts[1::2] = datas[a:b]
            base = ends[a - 1] if a else 0
            offs = (ends[a:b] - (lens[a:b] + 31) - base).astype(np.uint64)
            chs = ch[a:b]
            lts = lt[a:b]
            index = _index_entries(chs, lts, offs, in_order)
            for c, _e, k in index:
                self._counts[c] += k
            self._n_messages += b - a
            data = b"".join(parts)
            packed = pool.submit(self._pack, data) if pool is not None else None
            pending.append((data, int(lts.min()), int(lts.max()), index, packed))
        if wait:
            self._drain()

    def _drain(self) -> None:
        """Write the chunks :meth:`add_messages` left compressing, in order."""
        pending, self._pending = self._pending, []
        for data, t0, t1, index, packed in pending:
            self._write_chunk(data, t0, t1, index, None if packed is None else packed.result())

    def _close_chunk(self) -> None:
        if not self._parts:
            return
        self._drain()
        index = []
        for c in sorted(self._index):
            e = np.array(self._index[c], _IDX_DTYPE)
            if len(e) > 1 and np.any(np.diff(e["lt"].astype(np.int64)) < 0):
                e = e[np.argsort(e["lt"], kind="stable")]
            index.append((c, e.tobytes(), len(e)))
        data = b"".join(self._parts)
        c0, c1 = self._c0, self._c1
        self._parts, self._size, self._index, self._c0, self._c1 = [], 0, {}, None, 0
        self._write_chunk(data, c0, c1, index)

    def _pack(self, data: bytes) -> tuple[bytes, int]:
        return (self._compress(data) if self._compress is not None else data), zlib.crc32(data)

    def _write_chunk(self, data: bytes, t0: int, t1: int, index: list[tuple[int, bytes, int]],
                     packed: tuple[bytes, int] | None = None) -> None:
        """One chunk and its message indexes: ``index`` = [(channel id, its (log time, offset)
        entries as ``_IDX_DTYPE`` bytes, in log-time order, count)], by channel id."""
        comp, crc = self._pack(data) if packed is None else packed
        head = struct.pack("<QQQI", t0, t1, len(data), crc) + _s(self._comp_name) + _U64.pack(len(comp))
        start = self._pos
        self._write(_REC.pack(OP_CHUNK, len(head) + len(comp)) + head)
        self._write(comp)
        chunk_len = self._pos - start
        offsets = {}
        idx_parts = []
        p = self._pos
        for c, eb, _k in index:
            rec = _MSG_INDEX_HEAD.pack(OP_MESSAGE_INDEX, 6 + len(eb), c, len(eb)) + eb
            offsets[c] = p
            p += len(rec)
            idx_parts.append(rec)
        mi = b"".join(idx_parts)
        self._write(mi)
        omap = b"".join(_U16.pack(c) + _U64.pack(o) for c, o in offsets.items())
        self._chunk_indexes.append(_record(
            OP_CHUNK_INDEX, struct.pack("<QQQQ", t0, t1, start, chunk_len) + _U32.pack(len(omap)) + omap
            + _U64.pack(len(mi)) + _s(self._comp_name) + _U64.pack(len(comp)) + _U64.pack(len(data))))
        self._n_chunks += 1
        if self._t0 is None or t0 < self._t0:
            self._t0 = t0
        self._t1 = max(self._t1, t1)

    def flush(self) -> None:
        """Close the open chunk and flush the stream (a file cut after this reads to here)."""
        self._close_chunk()
        self._drain()
        self._f.flush()

    def finish(self) -> None:
        """Close the open chunk; write DataEnd, the summary, the Footer and the closing magic."""
        self._close_chunk()
        self._drain()
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        self._write(_record(OP_DATA_END, _U32.pack(0)))
        summary_start = self._pos
        groups: list[tuple[int, list[bytes]]] = [
            (OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
            (OP_STATISTICS, [self._statistics()]), (OP_CHUNK_INDEX, self._chunk_indexes),
            (OP_ATTACHMENT_INDEX, self._attachment_indexes), (OP_METADATA_INDEX, self._metadata_indexes)]
        parts, offsets, p = [], [], summary_start
        for op, recs in groups:
            if not recs:
                continue
            blob = b"".join(recs)
            offsets.append(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, p, len(blob))))
            parts.append(blob)
            p += len(blob)
        offset_start = p
        summary = b"".join(parts) + b"".join(offsets)
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(summary + footer_head + _U32.pack(crc) + MAGIC)
        self._f.flush()

    def _statistics(self) -> bytes:
        cm = b"".join(_U16.pack(c) + _U64.pack(n) for c, n in self._counts.items())
        return _record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", self._n_messages, len(self._schemas), len(self._channels),
            len(self._attachment_indexes), len(self._metadata_indexes), self._n_chunks,
            self._t0 or 0, self._t1) + _U32.pack(len(cm)) + cm)
